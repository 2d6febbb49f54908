"""Sessions: operator recordings (CSV) and session recordings (MCAP), read back, and the
latency analysis."""
