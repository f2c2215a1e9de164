"""Random streams for strategies that draw per drone.

A vectorised strategy (MoBS) draws for whichever drones need a number in a call. With one
shared generator, a drone's numbers depend on which other drones share the strategy and in
what order they draw: fine for a live flight, wrong for a batch simulator that packs many
trials into one strategy yet must reproduce every trial from its own seed. Hence two
sources with the same small interface, ``random(rows) -> one U[0, 1) per row``:

* :class:`SharedStream` wraps one ``numpy.random.Generator``: draws go in row order.
* :class:`DroneStreams` keeps an independent generator per drone (row), seeded from its
  own :class:`numpy.random.SeedSequence`, and serves draws from a per-drone block refilled
  as needed, so a drone's k-th number is the same whatever the batching.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from missions._numpy import count_nonzero

__all__ = ["DroneStreams", "RandomSource", "SharedStream", "as_random_source"]


class RandomSource(Protocol):
    def random(self, rows: np.ndarray) -> np.ndarray:
        """One uniform number in ``[0, 1)`` for each (distinct) row, in row order."""
        ...


class SharedStream:
    """All rows draw from one generator, in the order asked."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def random(self, rows: np.ndarray) -> np.ndarray:
        return self._rng.random(len(rows))


class DroneStreams:
    """One independent stream per row.

    Args:
        seeds: one seed sequence per row.
        block: numbers generated per row at a time.
    """

    def __init__(self, seeds: Sequence[np.random.SeedSequence], block: int = 32) -> None:
        self._generators = [np.random.Generator(np.random.PCG64(s)) for s in seeds]
        self._block = block
        self._pool = np.empty((len(self._generators), block))
        for row, gen in enumerate(self._generators):
            self._pool[row] = gen.random(block)
        self._cursor = np.zeros(len(self._generators), dtype=np.int64)

    def __len__(self) -> int:
        return len(self._generators)

    def random_one(self, row: int) -> float:
        """``random([row])[0]``, as a Python float (the same number, the same advance)."""
        cursor = int(self._cursor[row])
        if cursor >= self._block:
            self._pool[row] = self._generators[row].random(self._block)
            cursor = 0
        self._cursor[row] = cursor + 1
        return float(self._pool[row, cursor])

    @property
    def pool(self) -> np.ndarray:
        """The rows' blocks, shape ``(rows, block)``: row ``r``'s next number is
        ``pool[r, cursor[r]]`` while ``cursor[r] < block`` (for compiled callers, which
        take the number and advance the cursor themselves after :meth:`refill`)."""
        return self._pool

    @property
    def cursor(self) -> np.ndarray:
        """Each row's next position in its block (see :attr:`pool`)."""
        return self._cursor

    def refill(self, rows: np.ndarray) -> None:
        """Give the ``rows``, whose blocks are spent, their next blocks (what
        :meth:`random` does before drawing for such a row)."""
        for row in np.asarray(rows, dtype=np.int64).tolist():
            self._pool[row] = self._generators[row].random(self._block)
            self._cursor[row] = 0

    def top_up(self, rows: np.ndarray, need: int) -> None:
        """Make sure each of ``rows`` has at least ``need`` (at most ``block``) numbers
        left in its block: the numbers left move to its front and the generator fills the
        rest. Each row's sequence of numbers is unchanged (a generator's numbers do not
        depend on how many are asked for at a time)."""
        block = self._block
        for row in np.asarray(rows, dtype=np.int64).tolist():
            cursor = int(self._cursor[row])
            left = block - cursor
            if left < need:
                self._pool[row, :left] = self._pool[row, cursor:]
                self._pool[row, left:] = self._generators[row].random(block - left)
                self._cursor[row] = 0

    def random(self, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        cursor = self._cursor[rows]
        spent = cursor >= self._block
        if count_nonzero(spent):  # rare: a block lasts `block` draws
            for row in rows[spent]:
                self._pool[row] = self._generators[row].random(self._block)
                self._cursor[row] = 0
            cursor = self._cursor[rows]
        out = self._pool[rows, cursor]
        self._cursor[rows] = cursor + 1
        return out


def as_random_source(rng: np.random.Generator | RandomSource) -> RandomSource:
    """A generator is wrapped as a :class:`SharedStream`; a source is returned as is."""
    return SharedStream(rng) if isinstance(rng, np.random.Generator) else rng
