"""sim_link: a scripted, physics-based MAVLink fake vehicle (autopilot + quadrotor)."""
