"""The ground station's link-state policy: when a silent vehicle is STALE, and when LOST.

Vehicle time (the flight's clock): simulated seconds at speed-up, wall seconds with real
vehicles. LOST starts LoCUS heir recovery, so a vehicle's own GCS failsafe
(``FS_GCS_TIMEOUT``) must not fire before the ground station would declare it LOST
(``gcs.runner.fs_gcs_timeout``). Both are configurable (``[links] stale_s``, ``lost_s``);
these are the defaults. Policy of the ground station, not of the protocol: they live in
``gcs``, not in ``locus_mavlink``.
"""

__all__ = ["LOST_AFTER_S", "STALE_AFTER_S"]

STALE_AFTER_S = 2.5
"""A vehicle is STALE after this long without a heartbeat (vehicle time, seconds)."""
LOST_AFTER_S = 5.0
"""A vehicle is LOST after this long without a heartbeat; LOST starts heir recovery."""
