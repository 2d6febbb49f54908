"""The link model: impairment models (delay, loss, outages), channel profiles, traces."""
