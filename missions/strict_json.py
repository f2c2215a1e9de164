"""The one JSON writer of every file and document LoCUS writes: strict JSON (RFC 8259), so
strict GeoJSON (RFC 7946) too.

Python's ``json`` writes ``NaN``, ``Infinity`` and ``-Infinity`` by default; no strict reader
(QGroundControl, JavaScript's ``JSON.parse``, jq, GIS tools) accepts them. :func:`dumps`
never does: a non-finite number is either refused, naming where it sits in the document
(values from the user are checked before they get this far, so this is a bug's message),
or, for data where a reading may be missing (telemetry logs), written as ``null``.

It lives in ``missions`` because it is pure (text in, text out: no files) and every package
may import ``missions``: the ground station's outputs and the simulator's experiment store
both write JSON, and neither may import the other (docs/design.md, "Protocol package and
import contracts").
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

__all__ = ["NonFiniteError", "dumps"]


class NonFiniteError(ValueError):
    """A document holds NaN or an infinity, which strict JSON cannot carry."""


def dumps(obj: Any, *, indent: int | None = None, compact: bool = False,
          nonfinite: str = "raise", default: Callable[[Any], Any] | None = None) -> str:
    """``obj`` as strict JSON text (no trailing newline).

    Args:
        obj: plain JSON data (dicts, lists, str, int, float, bool, None).
        indent: as :func:`json.dumps`.
        compact: no spaces after separators (for large documents).
        nonfinite: ``"raise"`` (default): :class:`NonFiniteError` naming the first
            non-finite number's place, e.g. ``$.vehicles[0].times_s.sampling``; ``"null"``:
            write it as ``null``.
        default: as :func:`json.dumps`, for objects that are not plain JSON data.

    Raises:
        NonFiniteError: a non-finite number with ``nonfinite="raise"``.
    """
    if nonfinite not in ("raise", "null"):
        raise ValueError(f"nonfinite must be 'raise' or 'null', got {nonfinite!r}")
    separators = (",", ":") if compact else None
    try:
        return json.dumps(obj, indent=indent, separators=separators, allow_nan=False,
                          default=default)
    except ValueError:
        found = _first_nonfinite(obj, "$")
        if found is None:
            raise
        if nonfinite == "raise":
            raise NonFiniteError(f"{found[0]} is {found[1]!r}: not strict JSON") from None
    return json.dumps(_nulled(obj), indent=indent, separators=separators, allow_nan=False,
                      default=default)


def _is_nonfinite(x: Any) -> bool:
    return isinstance(x, float) and not math.isfinite(x)


def _first_nonfinite(obj: Any, path: str) -> tuple[str, float] | None:
    """Where the first non-finite number sits (``$.a[2].b``) and what it is."""
    if _is_nonfinite(obj):
        return path, obj
    items = (((f"{path}.{k}", v) for k, v in obj.items()) if isinstance(obj, dict)
             else ((f"{path}[{i}]", v) for i, v in enumerate(obj))
             if isinstance(obj, (list, tuple)) else ())
    for where, v in items:
        found = _first_nonfinite(v, where)
        if found:
            return found
    return None


def _nulled(obj: Any) -> Any:
    if _is_nonfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nulled(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nulled(v) for v in obj]
    return obj
