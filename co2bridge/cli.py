"""The bridge's command line, shared by ``locus co2-bridge`` and ``python -m co2bridge``.

``python -m co2bridge`` is the same program without the ground station's command line
(whose import pulls in the planner's libraries): the lighter start for a systemd unit on
the Pi. Both report bad input as one line and exit 2.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import sys

from locus_mavlink.urls import canonical_url, parse_connection

__all__ = ["BridgeUsageError", "add_arguments", "run"]

log = logging.getLogger("co2bridge")


class BridgeUsageError(Exception):
    """Bad input from the user (one line, exit status 2)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The bridge's options, on ``p``."""
    p.add_argument("--sensor", required=True, metavar="SOURCE",
                   help="sba5:DEVICE (the SBA-5 on a serial port, 19200 8N1, e.g. sba5:/dev/ttyUSB1) "
                        "or virtual (a plume model at the autopilot's position, for rehearsals)")
    p.add_argument("--connect", metavar="URL",
                   help="the autopilot: serial:DEVICE:BAUD (its TELEM port), udpin:HOST:PORT, "
                        "udpout:HOST:PORT (with --sysid), tcp:HOST:PORT (mavlink-router, MAVProxy, SITL) "
                        "or tcpin:HOST:PORT")
    p.add_argument("--sysid", type=int, metavar="N",
                   help="the vehicle's system id (default: learned from the autopilot's heartbeat)")
    p.add_argument("--status", action="store_true",
                   help="print what the sensor reads (and the autopilot's clock, with --connect); send no "
                        "heartbeat, reading or state (only requests for the streams it needs)")
    v = p.add_argument_group("virtual sensor (Dragonfly's Gaussian plume, ppm above background)")
    v.add_argument("--plume-source", metavar="LAT,LON",
                   help="source position, degrees (default: --plume-offset from the first position heard)")
    v.add_argument("--plume-offset", default="40,30", metavar="E,N",
                   help="source east,north of the first position heard, m (default 40,30; "
                        "a negative east is written --plume-offset=-20,0)")
    v.add_argument("--wind-from", type=float, default=270.0, metavar="DEG",
                   help="direction the wind blows from, degrees clockwise from north (default 270)")
    v.add_argument("--wind-speed", type=float, default=1.0, metavar="M/S", help="wind speed u (default 1)")
    v.add_argument("--plume-q", type=float, default=5000.0, metavar="Q", help="source strength q (default 5000)")
    v.add_argument("--plume-k", type=float, default=2.0, metavar="K", help="diffusivity k (default 2)")
    v.add_argument("--background-ppm", type=float, default=420.0, metavar="PPM", help="ambient CO2 (default 420)")
    v.add_argument("--rate", type=float, default=2.0, metavar="HZ", help="readings a second (default 2)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: run until stopped)")


def _pair(text: str, option: str, form: str) -> tuple[float, float]:
    parts = text.split(",")
    try:
        a, b = (float(x) for x in parts)
    except ValueError:
        raise BridgeUsageError(f"{option} {text!r}: expected {form}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise BridgeUsageError(f"{option} {text!r}: expected finite numbers ({form})")
    return a, b


def build(args: argparse.Namespace):
    """The sensor and the checked options from parsed arguments.

    Raises:
        BridgeUsageError: bad input (one line).
    """
    from co2bridge.sensors import PlumeSpec, Sba5Reader, VirtualSensor

    if args.connect is not None:  # every form `locus fly --connect` takes, in one spelling
        try:
            kind = parse_connection(args.connect).kind
            args.connect = canonical_url(args.connect)
        except ValueError as exc:
            raise BridgeUsageError(f"--connect {exc}") from None
        if kind == "udpbcast":
            raise BridgeUsageError("--connect udpbcast: the bridge talks to one autopilot: give its "
                                   "address (udpout:HOST:PORT) or listen (udpin:HOST:PORT)")
    if args.sysid is not None and not 1 <= args.sysid <= 254:
        raise BridgeUsageError(f"--sysid {args.sysid}: expected 1..254 (a vehicle's MAVLink system id)")
    if args.connect is not None and args.connect.startswith("udpout:") and args.sysid is None:
        # the other end (mavlink-router's UDP server endpoint, MAVProxy's udpin) sends nothing
        # to an address it has not heard from, and the bridge speaks only as a known system id
        raise BridgeUsageError("--connect udpout: needs --sysid N (on udpout the bridge must speak first, "
                               "as the vehicle's system id)")
    for name in ("wind_from", "wind_speed", "plume_q", "plume_k", "background_ppm", "rate"):
        value = getattr(args, name)
        if not math.isfinite(value):
            raise BridgeUsageError(f"--{name.replace('_', '-')} {value}: expected a finite number")
    for name in ("wind_speed", "plume_k", "rate"):
        if getattr(args, name) <= 0:
            raise BridgeUsageError(f"--{name.replace('_', '-')} {getattr(args, name):g}: must be > 0")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise BridgeUsageError(f"--duration {args.duration}: must be > 0 seconds")
    spec = args.sensor
    if spec.startswith("sba5:"):
        device = spec[len("sba5:"):]
        if not device.startswith("/") or device.endswith("/") or any(c.isspace() for c in device):
            raise BridgeUsageError(f"--sensor {spec!r}: expected sba5:DEVICE with a device path, "
                                   "e.g. sba5:/dev/ttyUSB1")
        if args.connect is None and not args.status:
            raise BridgeUsageError("--connect URL is needed to send the readings (or --status to only print them)")
        return Sba5Reader(device)
    if spec == "virtual":
        if args.connect is None:
            raise BridgeUsageError("--sensor virtual needs --connect URL (it reads the autopilot's position)")
        source = None
        if args.plume_source is not None:
            source = _pair(args.plume_source, "--plume-source", "LAT,LON in degrees")
            if not (-90 <= source[0] <= 90 and -180 <= source[1] <= 180):
                raise BridgeUsageError(f"--plume-source {args.plume_source!r}: latitude or longitude out of range")
        offset = _pair(args.plume_offset, "--plume-offset", "E,N in metres")
        return VirtualSensor(PlumeSpec(source_latlon=source, source_en_m=offset, wind_from_deg=args.wind_from,
                                       q=args.plume_q, k=args.plume_k, u_m_s=args.wind_speed,
                                       background_ppm=args.background_ppm), rate_hz=args.rate)
    raise BridgeUsageError(f"--sensor {spec!r}: expected sba5:DEVICE (e.g. sba5:/dev/ttyUSB1) or virtual")


def run(args: argparse.Namespace) -> int:
    """Run the bridge from parsed arguments; returns the exit status.

    Raises:
        BridgeUsageError: bad input (one line).
    """
    from co2bridge.app import run_bridge

    sensor = build(args)
    failed: OSError | None = None
    try:
        asyncio.run(run_bridge(sensor, args.connect, sysid=args.sysid, status=args.status,
                               duration_s=args.duration))
    except* OSError as group:  # the link's address cannot be used (port taken, unknown host)
        failed = group.exceptions[0]  # type: ignore[assignment]
    if failed is not None:
        raise BridgeUsageError(f"--connect {args.connect}: {failed.strerror or failed}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m co2bridge``."""
    p = argparse.ArgumentParser(prog="co2bridge", description=DESCRIPTION)
    p.error = lambda message: p.exit(2, f"{p.prog}: error: {message}\n")  # type: ignore[method-assign]
    p.add_argument("--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(levelname)s %(name)s: %(message)s")
    try:
        return run(args)
    except BridgeUsageError as exc:
        print(f"{p.prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


DESCRIPTION = ("Read the CO2 sensor on the drone's companion computer and send it into the vehicle's "
               "MAVLink as NAMED_VALUE_FLOAT 'CO2' (ppm) stamped with the autopilot's time_boot_ms, "
               "with the sensor's state as NAMED_VALUE_INT 'CO2_STATE', from component 191.")
