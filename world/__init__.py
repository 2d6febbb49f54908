"""The world and the experiment: the scenario record, its TOML format, the packaged scenarios."""
