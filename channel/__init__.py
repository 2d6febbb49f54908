"""Channel: messages, impairment models and the zenoh transport; knows no master, slave or UI."""
