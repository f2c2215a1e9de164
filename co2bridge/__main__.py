"""``python -m co2bridge``: the bridge without the ground station's command line."""

import sys

from co2bridge.cli import main

sys.exit(main())
