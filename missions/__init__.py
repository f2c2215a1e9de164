"""Pure mission logic for LoCUS swarms: no sockets, clocks, threads or global random.

The same objects run live (``gcs``), in replay and in the batch simulator
(``mavlink_sim``); randomness, where any is needed, comes from a ``numpy.random.Generator``
passed in by the caller.
"""
