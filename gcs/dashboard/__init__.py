"""The operator's web dashboard (``locus fly --dashboard``, ``locus replay --dashboard``).

See :mod:`gcs.dashboard.server` (the server, its WebSocket and its security),
:mod:`gcs.dashboard.live` (a live flight) and :mod:`gcs.dashboard.replay_source` (a replay).
"""
