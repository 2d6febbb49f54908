"""The `quadteleop` commands, one module each: its parser (`add_parser`) and its run function.

`COMMANDS` is the registry `quadteleop.cli` builds its parser from, in the order `--help`
lists them; a new command is its module plus one line here.
"""

from __future__ import annotations

COMMANDS = (
    "sim",
    "replay",
    "sweep",
    "run",
    "record",
    "report",
    "master",
    "slave",
    "channel",
    "certs",
    "probe",
    "import_trace",
    "credentials",
    "webui",
)
