"""Channel: wire, messages, transport, security, relay and echo; knows no master, slave or UI."""
