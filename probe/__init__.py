"""The link probe, a tool of its own: `quadteleop probe` measures a real zenoh link into a
trace channel profile (the prober and the analysis; the echo is the network's, channel.echo)."""
