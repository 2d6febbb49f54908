"""Channel: messages, network impairment models and the zenoh transport. Knows nothing of master, slave or UI."""
