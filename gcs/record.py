"""What a flight leaves behind, in memory: samples, tracks, formation snapshots, events.

The mission runner fills a :class:`FlightRecord` as it flies. It is what only the live
ground station knows: the readings the survey took (with their waypoint), the formation it
commanded, its losses, heals, estimate and outcome. The run folder's tables are read from
the flight's tlog, as a replay reads them, with the record joined on
(:func:`gcs.flightdata.from_log`, :func:`gcs.outputs.write_run_folder`). Units are in the
names; local positions are ENU metres around the survey's start point; ``t_s`` is clock
seconds since the mission started.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

__all__ = ["Co2Sample", "FlightRecord", "FormationSnapshot", "HealEpisode", "Outcome", "TrackPoint",
           "judge", "live_at_end"]

# The strategy's own convergence rule (LoCUS ``stall_waypoints``); nothing else finds a maximum.
CONVERGED = "converged"
KILLED = "killed"


class Outcome(StrEnum):
    """What a survey came to (the ``outcome`` of ``summary.json``)."""

    FOUND = "found"  # ended by its convergence rule with a live swarm (>= 2 vehicles)
    NOT_FOUND = "not found"  # ended any other way: time limit, all lost, abort, lone survivor
    KILLED = "killed"  # the operator disarmed the vehicles in the air


@dataclass(frozen=True, slots=True)
class Co2Sample:
    """One CO2 reading taken by the survey, with where it was taken."""

    t_s: float
    sysid: int
    lat_deg: float
    lon_deg: float
    alt_rel_m: float
    x_m: float
    y_m: float
    co2_ppm: float
    time_boot_ms: int
    waypoint: int


@dataclass(frozen=True, slots=True)
class TrackPoint:
    t_s: float
    sysid: int
    x_m: float
    y_m: float
    z_m: float


@dataclass(frozen=True, slots=True)
class FormationSnapshot:
    """The formation at one waypoint: each tree drone's target slot position."""

    t_s: float
    waypoint: int
    phase: str
    sysids: tuple[int, ...]
    xy_m: tuple[tuple[float, float], ...]


@dataclass(slots=True)
class HealEpisode:
    """One healing episode: the swarm held from ``start_s`` to ``end_s``."""

    start_s: float
    end_s: float | None = None
    lost: tuple[int, ...] = ()

    @property
    def duration_s(self) -> float | None:
        return None if self.end_s is None else self.end_s - self.start_s


@dataclass
class FlightRecord:
    """Everything the outputs need about one survey flight.

    Attributes:
        origin: (lat deg, lon deg, alt AMSL m) of the local frame's origin (start point).
        algorithm: "locus" or "mobs".
        sysids: the vehicles flown.
        samples, tracks, snapshots: as the flight went.
        losses: (t_s, sysid) for every vehicle declared LOST.
        returns: (t_s, sysid) for every lost vehicle whose link came back.
        heals: the healing episodes.
        end_reason: why the survey ended: ``"converged"`` (the strategy's convergence rule),
            ``"all lost"``, ``"no active drones"``, ``"time limit"``, ``"aborted by
            operator"``, ``"killed"``.
        outcome, outcome_reason: :class:`Outcome` and one human sentence saying why (set
            by the runner with :func:`judge`; derived the same way when left None).
        live_at_end: the vehicles still in the survey when it ended (None: unknown).
        estimate: where the maximum is: dict with x_m (east), y_m (north), lat_deg,
            lon_deg, co2_ppm, t_s, sysid (who read it); the strategy's estimate when it
            converged, else the best reading; None when no reading was taken. The outputs
            call it the estimate of the maximum only when the outcome is "found".
        kill: after an operator kill: {"t_s", "disarmed": [sysids that acknowledged],
            "not_acknowledged": {sysid: result}}; None when there was no kill.
        preflight_params: what pre-flight set on every vehicle and why, by parameter name
            (e.g. ``{"FS_GCS_TIMEOUT": {"value_s": 7, "configured_s": 5, "why": ...}}``).
        first_contact_s: time of the first reading at or above the contact threshold.
        true_max_xy_m: the plume maximum when it is known (emulated flights), else None.
        preflight: per vehicle, the checks and their outcome (name -> "ok" or a reason).
        started_unix_s: wall-clock start (Unix seconds) of the mission.
        duration_s: mission length on the clock.
        extra: anything else worth keeping (configuration, counters).
    """

    origin: tuple[float, float, float]
    algorithm: str = "locus"
    sysids: list[int] = field(default_factory=list)
    samples: list[Co2Sample] = field(default_factory=list)
    tracks: list[TrackPoint] = field(default_factory=list)
    snapshots: list[FormationSnapshot] = field(default_factory=list)
    losses: list[tuple[float, int]] = field(default_factory=list)
    returns: list[tuple[float, int]] = field(default_factory=list)
    heals: list[HealEpisode] = field(default_factory=list)
    end_reason: str | None = None
    outcome: str | None = None
    outcome_reason: str | None = None
    live_at_end: list[int] | None = None
    estimate: dict | None = None
    first_contact_s: float | None = None
    true_max_xy_m: tuple[float, float] | None = None
    preflight: dict[int, dict[str, str]] = field(default_factory=dict)
    preflight_params: dict[str, dict] = field(default_factory=dict)
    kill: dict | None = None
    started_unix_s: float = 0.0
    duration_s: float = 0.0
    extra: dict = field(default_factory=dict)


_NOT_FOUND_WHY = {
    "all lost": "every vehicle was lost before the survey converged",
    "no active drones": "no vehicle was left in the formation",
    "time limit": "the survey reached mission.max_duration_s before its convergence rule held",
    "aborted by operator": "the operator aborted the survey before it converged",
}


def live_at_end(record: FlightRecord) -> list[int]:
    """The vehicles in the survey at its end: ``record.live_at_end``, else the vehicles whose
    last loss (if any) was followed by a return."""
    if record.live_at_end is not None:
        return list(record.live_at_end)
    last_loss: dict[int, float] = {}
    for t, s in record.losses:
        last_loss[int(s)] = max(t, last_loss.get(int(s), float("-inf")))
    back: dict[int, float] = {}
    for t, s in record.returns:
        back[int(s)] = max(t, back.get(int(s), float("-inf")))
    return [int(s) for s in record.sysids
            if int(s) not in last_loss or back.get(int(s), float("-inf")) >= last_loss[int(s)]]


def judge(record: FlightRecord) -> tuple[str, str]:
    """(outcome, why) of a flight: "found" only when the survey ended by its convergence rule
    with at least two live vehicles, plume contact and a reading; anything else says why not.

    A lone survivor cannot converge on a maximum: LoCUS fits a plane through the readings of
    one waypoint (three or more are needed), so one vehicle only spirals and its stall rule
    then merely says that it stopped finding higher readings.
    """
    if record.kill is not None:
        return Outcome.KILLED, "killed by the operator: vehicles disarmed in the air"
    reason = record.end_reason or "unknown"
    if reason != CONVERGED:
        return Outcome.NOT_FOUND, f"{reason}: " + _NOT_FOUND_WHY.get(reason, "the survey did not converge")
    live = live_at_end(record)
    if len(live) < 2:
        who = f"vehicle {live[0]} alone" if live else "no vehicle"
        return Outcome.NOT_FOUND, (f"lone survivor: converged with {who}; one vehicle cannot "
                                   "follow a gradient, so its best reading is not a maximum")
    if record.estimate is None:
        return Outcome.NOT_FOUND, "converged without a single reading"
    if record.first_contact_s is None:
        return Outcome.NOT_FOUND, "converged without plume contact"
    return Outcome.FOUND, f"converged with {len(live)} vehicles live"
