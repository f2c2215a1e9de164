"""``python -m gcs.cli``: the same as the ``locus`` script."""

import sys

from gcs.cli import main

sys.exit(main())
