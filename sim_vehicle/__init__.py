"""sim_vehicle: the simulated world and a SITL-style multi-vehicle MAVLink simulator."""
