"""The simulated world (plume, point-mass drones, failures) and the MAVLink vehicle emulator."""
