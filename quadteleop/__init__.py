"""quadteleop: composes master, slave, channel and web UI (co-simulation, launcher, CLI)."""
