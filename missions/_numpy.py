"""numpy helpers for hot loops over small arrays.

:data:`count_nonzero` is ``numpy.count_nonzero(a)`` (a Python int-like count of the
true elements) without the Python layer numpy wraps its C function in, which costs more
than counting a few dozen booleans; on a numpy laid out otherwise it is the public one.
"""

from __future__ import annotations

import numpy as np

try:
    from numpy._core.multiarray import count_nonzero
except ImportError:  # pragma: no cover - numpy 1.x or another layout
    count_nonzero = np.count_nonzero

__all__ = ["count_nonzero"]
