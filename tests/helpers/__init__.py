"""Shared test helpers (sim_link processes, MAVLink peers)."""
