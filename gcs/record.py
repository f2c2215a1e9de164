"""What a flight leaves behind, in memory: samples, tracks, formation snapshots, events.

The mission runner fills a :class:`FlightRecord` as it flies; :mod:`gcs.outputs` writes it
to the run folder (CSV, GeoJSON, summary JSON, PNG map). Units are in the names; local
positions are ENU metres around the survey's start point; ``t_s`` is clock seconds since
the mission started.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["Co2Sample", "FlightRecord", "FormationSnapshot", "HealEpisode", "TrackPoint"]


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
        end_reason: why the survey ended ("converged", "all lost", "aborted", ...).
        estimate: the strategy's estimate of the maximum: dict with x_m, y_m, lat_deg,
            lon_deg, co2_ppm, t_s; None when no reading was taken.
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
    estimate: dict | None = None
    first_contact_s: float | None = None
    true_max_xy_m: tuple[float, float] | None = None
    preflight: dict[int, dict[str, str]] = field(default_factory=dict)
    started_unix_s: float = 0.0
    duration_s: float = 0.0
    extra: dict = field(default_factory=dict)
