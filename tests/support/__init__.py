"""Helpers shared by the test modules; test modules import from here, never from each other.

Imported as ``support.<module>`` (pytest puts ``tests/`` on ``sys.path``). By tier
(see ``tests/conftest.py``):

* ``vtime``: an event loop in virtual time and a fake fleet, for the runner (``unit``).
* ``vgcs``: a ground station in virtual time for the emulator: real frames, no sockets (``unit``).
* ``trials``: deterministic fake trial functions for the experiment runner (``unit``; worker
  processes and ``locus experiment`` load them as ``support.trials:fake_trials``).
* ``loopback``: free ports on 127.0.0.1, the emulator serving them from a thread, polling
  (``integration`` and ``interop``).
* ``fakes``: a scripted UDP vehicle and a running fleet over real links (``integration``).
* ``processes``: ``locus`` as a child process, a short recorded flight, MAVProxy's script
  (``integration`` and ``interop``).
"""
