"""The built-in emulator wired into ``locus fly --sim``: its set-up, start, clock and end.

This is the one place where the ground station's flight (:mod:`gcs.session`) meets the
emulator (``mavlink_sim``): :func:`gcs.session.run_flight` takes a :class:`SimSetup` as its
``sim`` and calls only what it declares (the plume's truth for the outputs, and
:meth:`SimSetup.emulator`, which gives an :class:`Emulator`: a clock that follows the
emulator's published time, the URL to listen on, :meth:`Emulator.start` and
:meth:`Emulator.stop`). ``gcs`` outside ``gcs.cli`` never imports ``mavlink_sim``
(an import contract in pyproject.toml).

The emulator runs as a child process (``locus sim``: its own interpreter, so neither side's
load stalls the other's heartbeats) that sends to a fresh loopback UDP port the ground
station listens on. It says it is ready through a pipe (:class:`EmulatorWatch`; machine
time, real seconds), publishes its simulated time through a shared clock file
(:mod:`mavlink_sim.clockshare`), and takes faults on its standard input
(:class:`EmulatorControl`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import os
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gcs.clock import FollowingClock
from gcs.session import FlightError

__all__ = ["Emulator", "EmulatorControl", "EmulatorWatch", "SimSetup", "free_udp_port", "stop_emulator"]

log = logging.getLogger("gcs.session")

EMULATOR_LOG = "emulator.log"

EMULATOR_START_TIMEOUT_S = 120.0
"""Real seconds the emulator child may take to open its links and say it is ready (it
starts a Python interpreter and imports numpy and scipy: seconds on a busy laptop)."""

FLY_SIM_EKF_READY_S = 42.0
"""Simulated seconds after boot until the emulated vehicles of ``locus fly --sim`` can arm
(their EKF uses GPS), as ArduCopter SITL (``locus sim``'s default): the ground station waits
for each vehicle's pre-arm checks (gcs.readiness) as it must for real ArduCopter."""

EMULATOR_CLOCK_LEAD_S = 0.5
"""How far (simulated seconds) the ground station's clock may run ahead of the last time
the emulator published: the emulator's own catch-up allowance at speed-up 10."""


@dataclass
class SimSetup:
    """The built-in emulator for ``locus fly --sim``.

    Attributes:
        vehicles: how many.
        speedup: simulated seconds per wall second (the ground station runs on the same
            scale).
        seed: emulator seed (sensor noise, link impairments).
        faults: ``locus sim`` fault options, e.g. ``["--fail", "3@120"]``.
        source_m: plume source east, north of the home, metres.
        wind_from_deg: meteorological wind direction.
        peak_ppm, background_ppm: the plume's scale.
        plume: "smooth" or "perturbed".
        home: the swarm's origin.
        loss_pct: random frame loss on every vehicle's link (both ways).
        params: ``NAME=VALUE`` parameters for every vehicle.
        ekf_ready_s: ``locus sim --ekf-ready-s`` (see FLY_SIM_EKF_READY_S).
        dynamics: ``locus sim --dynamics`` ("trapezoid" or the slower, ArduCopter-like
            "arducopter").
    """

    vehicles: int = 10
    speedup: float = 10.0
    seed: int = 0
    faults: list[str] = field(default_factory=list)
    source_m: tuple[float, float] = (40.0, 30.0)
    wind_from_deg: float = 270.0
    peak_ppm: float = 200.0
    background_ppm: float = 420.0
    plume: str = "smooth"
    home: tuple[float, float, float] = (35.195006, -106.596133, 1528.0)
    loss_pct: float = 0.0
    params: list[str] = field(default_factory=list)
    ekf_ready_s: float = FLY_SIM_EKF_READY_S
    dynamics: str = "trapezoid"

    def _plume(self):
        from gcs.cli.sim import wind_towards_rad
        from mavlink_sim.plume import NormalisedPlume

        return NormalisedPlume(source_xy_m=self.source_m, wind_dir_rad=wind_towards_rad(self.wind_from_deg),
                               perturbed=self.plume == "perturbed")

    def true_max_xy_m(self) -> tuple[float, float]:
        return self._plume().max_location_m

    def plume_outline_m(self, level: float = 0.1, extent_m: float = 400.0, cells: int = 240) -> list[list]:
        """Outlines of the plume where it is ``level`` of its peak (emulator frame, metres)."""
        import contourpy

        plume = self._plume()
        cx, cy = plume.max_location_m
        x = np.linspace(cx - extent_m, cx + extent_m, cells)
        y = np.linspace(cy - extent_m, cy + extent_m, cells)
        xx, yy = np.meshgrid(x, y)
        field = np.asarray(plume.value(xx, yy), dtype=float)
        lines = contourpy.contour_generator(xx, yy, field / np.nanmax(field)).lines(level)
        return [np.round(line, 1).tolist() for line in lines if len(line) > 2]

    def validate(self) -> None:
        """Raise ValueError naming the option for a value the emulator would refuse."""
        if not 1 <= self.vehicles <= 254:
            raise ValueError(f"--sim {self.vehicles}: between 1 and 254 vehicles")
        if not (math.isfinite(self.speedup) and 0 < self.speedup <= 100):
            raise ValueError(f"--speedup must be within (0, 100], got {self.speedup:g}")
        if not all(math.isfinite(x) for x in self.source_m):
            raise ValueError(f"--source {self.source_m[0]:g},{self.source_m[1]:g}: expected finite E,N in metres")
        if max(abs(x) for x in self.source_m) > 10_000:
            raise ValueError(f"--source {self.source_m[0]:g},{self.source_m[1]:g}: at most 10 km from home "
                             "(the emulated swarm flies within a few km)")
        if not math.isfinite(self.wind_from_deg):
            raise ValueError(f"--wind-from {self.wind_from_deg:g}: expected degrees from north")
        if not 0 <= self.loss_pct < 100:
            raise ValueError(f"--loss must be within 0..100, got {self.loss_pct:g}")
        for name in ("peak_ppm", "background_ppm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v:g}")
        lat, lon, alt = self.home
        if not (math.isfinite(alt) and -90 <= lat <= 90 and -180 <= lon <= 180):
            raise ValueError(f"home {lat:g},{lon:g},{alt:g}: latitude -90..90, longitude -180..180")

    def command(self, port: int, signing_key: str | None, duration_s: float) -> list[str]:
        lat, lon, alt = self.home
        cmd = [sys.executable, "-m", "gcs.cli", "sim", "--vehicles", str(self.vehicles),
               "--speedup", repr(self.speedup), "--gcs", f"udpout:127.0.0.1:{port}", "--seed", str(self.seed),
               "--source", f"{self.source_m[0]!r},{self.source_m[1]!r}", "--wind-from", repr(self.wind_from_deg),
               "--peak-ppm", repr(self.peak_ppm), "--background-ppm", repr(self.background_ppm),
               "--plume", self.plume, "--home", f"{lat!r},{lon!r},{alt!r}", "--quiet",
               "--duration", repr(duration_s), "--ekf-ready-s", repr(self.ekf_ready_s),
               "--dynamics", self.dynamics]
        if self.loss_pct:
            for k in range(self.vehicles):
                cmd += ["--impair", f"{k + 1}:drop={self.loss_pct!r}"]
        for p in self.params:
            cmd += ["--param", p]
        if signing_key:
            cmd += ["--signing-key", signing_key]
        return cmd + list(self.faults)

    def emulator(self) -> Emulator:
        """The emulator child for one flight, not started yet (its clock works already)."""
        return Emulator(self)




def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]




def stop_emulator(emulator: subprocess.Popen) -> None:
    """SIGTERM the emulator child, wait up to 10 s, then kill it."""
    if emulator.poll() is None:
        emulator.send_signal(signal.SIGTERM)
    try:
        emulator.wait(timeout=10)
    except subprocess.TimeoutExpired:
        emulator.kill()
        emulator.wait()


def last_line(path: Path) -> str:
    """The last non-empty line of a log file ("" if none)."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


class EmulatorWatch:
    """The readiness handshake with the emulator child, and its end.

    The child inherits the write end of a pipe (``locus sim --ready-fd``), writes ``ready``
    once its links are open, and holds it until it exits: end of file on the read end means
    the child is gone, whenever that happens. All waits are real seconds (machine time)."""

    def __init__(self, process: subprocess.Popen, ready_fd: int, log_path: Path):
        self.process = process
        self.log_path = log_path
        self._fd = ready_fd
        self._buf = b""
        self._eof = asyncio.Event()
        self._ready = asyncio.Event()
        os.set_blocking(ready_fd, False)
        asyncio.get_running_loop().add_reader(ready_fd, self._on_readable)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._fd, 256)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            asyncio.get_running_loop().remove_reader(self._fd)
            self._eof.set()
            return
        self._buf += data
        if b"ready\n" in self._buf:
            self._ready.set()

    def exit_line(self) -> str:
        try:
            status = self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            status = None
        said = last_line(self.log_path)
        head = f"the emulator exited (status {status})" if status is not None else "the emulator closed its pipe"
        return f"{head}: {said}" if said else f"{head}; see {self.log_path}"

    async def wait_ready(self, timeout_s: float) -> None:
        """Until the child says it is ready; FlightError with its own last line if it dies
        first, or after ``timeout_s`` real seconds."""
        ready = asyncio.ensure_future(self._ready.wait())
        gone = asyncio.ensure_future(self._eof.wait())
        try:
            await asyncio.wait({ready, gone}, timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED)
        finally:
            ready.cancel()
            gone.cancel()
        if self._ready.is_set():
            return
        if self._eof.is_set():
            raise FlightError(self.exit_line())
        raise FlightError(f"the emulator did not report ready in {timeout_s:g} s of real time; "
                          f"see {self.log_path}")

    async def wait_exit(self) -> str:
        """Until the child exits; returns the line that says so."""
        await self._eof.wait()
        return self.exit_line()

    def close(self) -> None:
        if not self._eof.is_set():
            try:
                asyncio.get_running_loop().remove_reader(self._fd)
            except RuntimeError:
                pass
        try:
            os.close(self._fd)
        except OSError:
            pass


class EmulatorControl:
    """Faults for the running emulator, applied now: ``send("kill 3")``, ``send("kill 5,6")``
    (same tick), ``send("cut 2 30")`` (see ``locus sim --faults-from-stdin``)."""

    def __init__(self, process: subprocess.Popen):
        self._process = process

    def send(self, line: str) -> None:
        if self._process.stdin is not None and self._process.poll() is None:
            try:
                self._process.stdin.write(line.strip() + "\n")
                self._process.stdin.flush()
            except (BrokenPipeError, OSError):
                log.warning("emulator gone: fault %r not sent", line)


class Emulator:
    """One flight's emulator child: the clock that follows it, its start and its end.

    Made (not started) before the links open, so the ground station's clock is ready;
    :meth:`start` once the ground station listens on :attr:`gcs_url`; :meth:`stop` always
    (idempotent), whatever happened.
    """

    def __init__(self, setup: SimSetup):
        from mavlink_sim.clockshare import ClockReader, new_clock_file

        self.setup = setup
        self._clock_fd = new_clock_file()
        self._clock_reader = ClockReader(self._clock_fd)
        self.clock = FollowingClock(setup.speedup, self._clock_reader, max_lead_s=EMULATOR_CLOCK_LEAD_S)
        self.port = free_udp_port()
        self.gcs_url = f"udpin:127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None
        self.watch: EmulatorWatch | None = None
        self._log = None
        self._log_path: Path | None = None
        self._stopped = False

    async def start(self, out_dir: Path, key_file: str | None, duration_s: float
                    ) -> tuple[EmulatorWatch, EmulatorControl]:
        """Start the child (its log in ``out_dir``) and wait until it says it is ready.

        Raises:
            FlightError: it died first, or was not ready in time (its own last line).
        """
        ready_r, ready_w = os.pipe()
        cmd = self.setup.command(self.port, key_file, duration_s) + [
            "--faults-from-stdin", "--ready-fd", str(ready_w), "--clock-fd", str(self._clock_fd),
            "--parent-pid", str(os.getpid())]
        self._log_path = out_dir / EMULATOR_LOG
        self._log = open(self._log_path, "x")  # noqa: SIM115 - closed in stop()
        try:
            self.process = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=self._log,
                                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                                            pass_fds=(ready_w, self._clock_fd))
        finally:
            os.close(ready_w)
        self.watch = EmulatorWatch(self.process, ready_r, self._log_path)
        control = EmulatorControl(self.process)
        await self.watch.wait_ready(EMULATOR_START_TIMEOUT_S)
        return self.watch, control

    def stop(self) -> None:
        """Stop the child (if it started) and release the clock file."""
        if self._stopped:
            return
        self._stopped = True
        if self.process is not None:
            stop_emulator(self.process)
            if self.watch is not None:
                self.watch.close()
            if self.process.returncode not in (0, -signal.SIGTERM):
                log.warning("emulator exited with status %s; see %s", self.process.returncode,
                            self._log_path)
        if self._log is not None:
            self._log.close()
        self._clock_reader.close()
        os.close(self._clock_fd)
