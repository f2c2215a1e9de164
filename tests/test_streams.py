"""Per-drone random streams: a drone's numbers do not depend on who else draws."""

import numpy as np
import pytest

from missions.streams import DroneStreams, SharedStream, as_random_source

pytestmark = pytest.mark.unit


def test_each_row_reads_its_own_generator_whatever_the_batching():
    seeds = np.random.SeedSequence(42).spawn(5)
    own = [np.random.Generator(np.random.PCG64(s)).random(400) for s in seeds]
    streams = DroneStreams(np.random.SeedSequence(42).spawn(5), block=8)
    rng = np.random.default_rng(0)
    taken = [[] for _ in range(5)]
    for _ in range(200):
        rows = np.flatnonzero(rng.random(5) < 0.5)
        if rows.size == 0:
            continue
        for row, value in zip(rows, streams.random(rows)):
            taken[row].append(value)
    for row in range(5):
        n = len(taken[row])
        assert n > 20  # several blocks were refilled
        np.testing.assert_array_equal(taken[row], own[row][:n])


def test_shared_stream_draws_in_row_order():
    a = SharedStream(np.random.default_rng(3))
    np.testing.assert_array_equal(a.random(np.array([4, 1, 2])), np.random.default_rng(3).random(3))
    assert isinstance(as_random_source(np.random.default_rng(1)), SharedStream)
    streams = DroneStreams(np.random.SeedSequence(1).spawn(2))
    assert as_random_source(streams) is streams and len(streams) == 2
