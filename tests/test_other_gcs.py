"""Another ground station on a vehicle's link (gcs/fleet.py): warned once per vehicle, saying
what it means for the vehicle's GCS failsafe. Real sockets, real MAVLink 2 frames.

ArduCopter holds its GCS failsafe off on any heartbeat from the system id in SYSID_MYGCS
(MAV_GCS_SYSID from 4.7), 255 by default, the ground station's own id: another GCS with that
id keeps a vehicle from its failsafe when we are gone; one with another id does not."""

from __future__ import annotations

import pytest
from support.fakes import FakeVehicle, M, fleet_on, run, until
from support.loopback import free_udp_port

pytestmark = pytest.mark.integration


def test_another_gcs_on_a_vehicles_link_is_warned_once_with_what_it_means():
    async def main():
        port = free_udp_port()
        async with fleet_on([f"udpin:127.0.0.1:{port}"], streams={}) as fleet:
            seen = []
            fleet.on_other_gcs.append(lambda v, text: seen.append((v.sysid, text)))
            vehicle = await FakeVehicle(3, port).start()
            await until(lambda: 3 in fleet.vehicles, 5, "vehicle 3")
            same = await FakeVehicle(255, port, component=190, mav_type=M.MAV_TYPE_GCS,
                                     autopilot=M.MAV_AUTOPILOT_INVALID).start()
            await until(lambda: len(seen) >= 1, 5, "the warning about the GCS with our id")
            other = await FakeVehicle(250, port, component=190, mav_type=M.MAV_TYPE_GCS,
                                      autopilot=M.MAV_AUTOPILOT_INVALID).start()
            await until(lambda: len(seen) >= 2, 5, "the warning about the GCS with another id")
            link = fleet.links[0]
            # both go on beating (every 50 ms): many more heartbeats, no more warnings
            n = link.stats.frames_in
            await until(lambda: link.stats.frames_in >= n + 60, 5, "more heartbeats of both")
            assert set(fleet.vehicles) == {3}  # a ground station is never a vehicle
            by_id = {text.split("sysid ")[1].split(" ")[0]: (sid, text) for sid, text in seen}
            assert len(seen) == 2 and set(by_id) == {"255", "250"}
            sid, text = by_id["255"]
            host, gport = link.peers[255]
            assert sid == 3 and text == (
                f"vehicle 3: another ground station (sysid 255 at {host}:{gport}) is on its link; its "
                "heartbeats also keep the vehicle's GCS failsafe from firing if we are lost")
            sid, text = by_id["250"]
            assert sid == 3 and "do not hold off the GCS failsafe" in text
            assert len(fleet.other_gcs) == 2
            for f in (vehicle, same, other):
                f.close()

    run(main())
