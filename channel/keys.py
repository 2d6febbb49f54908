"""Every zenoh key expression of the application, in one place: `Keys`, under one prefix.

The keys, their message kinds and their senders: docs/design.md, "Keys and wire format".
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from core.modes import MAX_VEHICLES

DEFAULT_PREFIX = "quadteleop/default"

# One chunk of a key expression without wildcards or zenoh's reserved characters.
_CHUNK = re.compile(r"[A-Za-z0-9_.\-]+")


def check_prefix(prefix: str) -> str:
    """`prefix` if it is a plain key expression (chunks of [A-Za-z0-9_.-] joined by '/').

    Wildcards ('*', '**'), '$', '?', '#', empty chunks and leading or trailing '/' are
    refused with a one-line ValueError: a prefix that matched other setups' keys would mix
    their streams.
    """
    if not isinstance(prefix, str) or not prefix:
        raise ValueError(f"key prefix must be a non-empty string, got {prefix!r}")
    for chunk in prefix.split("/"):
        if not _CHUNK.fullmatch(chunk):
            raise ValueError(
                f"bad key prefix {prefix!r}: chunks separated by '/' must be non-empty and "
                "use only letters, digits, '_', '-', '.' (no wildcards)"
            )
    return prefix


def session_prefix(session: str) -> str:
    """The prefix of a named session: ``quadteleop/<session>``."""
    return check_prefix(f"quadteleop/{session}")


def vehicle_state_key(k: int) -> str:
    """The key (relative to the prefix) of a group's vehicles[k] state, k >= 1."""
    return f"slave/vehicles/{k}/state"


# A group's other vehicles' states (vehicles[0]'s is slave/state), relative to the prefix.
VEHICLE_STATE_KEYS = tuple(vehicle_state_key(k) for k in range(1, MAX_VEHICLES))


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one setup, all under `prefix`."""

    prefix: str = DEFAULT_PREFIX  # e.g. "quadteleop/lab2"

    def __post_init__(self) -> None:
        check_prefix(self.prefix)

    def _key(self, suffix: str) -> str:
        return f"{self.prefix}/{suffix}"

    @property
    def master_q(self) -> str:
        """q(k) as the master publishes it."""
        return self._key("master/q")

    @property
    def slave_y(self) -> str:
        """y(k) as the slave publishes it."""
        return self._key("slave/y")

    @property
    def relay_q(self) -> str:
        """q(k) as the channel relay forwards it to the slave."""
        return self._key("relay/q")

    @property
    def relay_y(self) -> str:
        """y(k) as the channel relay forwards it to the master."""
        return self._key("relay/y")

    @property
    def slave_state(self) -> str:
        """Vehicle state for the web UI."""
        return self._key("slave/state")

    def vehicle_state(self, k: int) -> str:
        """A group's vehicles[k] state for the web UI (k >= 1; vehicles[0]'s is slave_state)."""
        if not 1 <= k < MAX_VEHICLES:
            raise ValueError(f"vehicle index {k} is outside [1, {MAX_VEHICLES})")
        return self._key(vehicle_state_key(k))

    @property
    def master_hand(self) -> str:
        """Hand target from the web UI to the master."""
        return self._key("master/hand")

    @property
    def master_status(self) -> str:
        """Master's status (JSON)."""
        return self._key("master/status")

    @property
    def slave_status(self) -> str:
        """Slave's status (JSON)."""
        return self._key("slave/status")

    @property
    def channel_profile(self) -> str:
        """Reconfiguration of the relay's impairment (JSON, a ChannelProfile.to_dict())."""
        return self._key("channel/profile")

    @property
    def channel_stats(self) -> str:
        """The relay's statistics (JSON)."""
        return self._key("channel/stats")

    @property
    def master_state(self) -> str:
        """Master's fast state for the UI: q, felt force, ybar, E (JSON, ~60 Hz)."""
        return self._key("master/state")

    @property
    def master_control(self) -> str:
        """Commands to the master (JSON)."""
        return self._key("master/control")

    @property
    def slave_control(self) -> str:
        """Commands to the slave (JSON)."""
        return self._key("slave/control")

    @property
    def slave_echo(self) -> str:
        """The slave's echo of each q(k) it takes (round-trip measurement)."""
        return self._key("slave/echo")

    @property
    def probe_ping(self) -> str:
        """A link probe's pings (`quadteleop probe`)."""
        return self._key("probe/ping")

    @property
    def probe_pong(self) -> str:
        """The answers of `quadteleop probe --serve`."""
        return self._key("probe/pong")

    @property
    def relay_pong(self) -> str:
        """The relay's answers to a probe's pings."""
        return self._key("relay/pong")

    @property
    def everything(self) -> str:
        """A key expression matching every key of this setup (for recorders and tools)."""
        return self._key("**")

    def slave_q_in(self, via_relay: bool) -> str:
        """Where the slave reads q(k): the relay's output, or the master's key directly."""
        return self.relay_q if via_relay else self.master_q

    def master_y_in(self, via_relay: bool) -> str:
        """Where the master reads y(k): the relay's output, or the slave's key directly."""
        return self.relay_y if via_relay else self.slave_y
