"""``locus co2-bridge``: the CO2 sensor on the drone's companion computer, into MAVLink.

Runs on the companion computer (a Raspberry Pi beside the ArduCopter autopilot): reads a
PP Systems SBA-5 over a serial port (or a virtual sensor over a plume model, for
rehearsals on ArduPilot SITL) and sends each reading as ``NAMED_VALUE_FLOAT "CO2"`` stamped
with the autopilot's ``time_boot_ms``, with the sensor's state as ``NAMED_VALUE_INT
"CO2_STATE"`` (:mod:`locus_mavlink.co2`), as the vehicle's own system id and component 191.

Its imports are kept light for the Pi: :mod:`locus_mavlink` (pymavlink), pyserial and the
standard library; the virtual sensor loads :mod:`mavlink_sim.plume` (numpy) when it starts.
It never imports :mod:`gcs` (checked by an import-linter contract).

Modules: :mod:`co2bridge.sba5` (the SBA-5's records and state, sans-IO),
:mod:`co2bridge.clock` (the autopilot's clock, sans-IO), :mod:`co2bridge.core` (what the
bridge hears and sends, sans-IO), :mod:`co2bridge.sensors` and :mod:`co2bridge.links`
(the I/O), :mod:`co2bridge.app` (the task group).
"""

from co2bridge.app import run_bridge
from co2bridge.core import COMPONENT, BridgeCore, state_text
from co2bridge.sensors import PlumeSpec, Sba5Reader, VirtualSensor

__all__ = ["COMPONENT", "BridgeCore", "PlumeSpec", "Sba5Reader", "VirtualSensor", "run_bridge", "state_text"]
