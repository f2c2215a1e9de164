"""Moved to :mod:`missions.strict_json` (every package may import it); the old name stays."""

from missions.strict_json import NonFiniteError, dumps

__all__ = ["NonFiniteError", "dumps"]
