"""Command authority without DDS-Security (docs/authority.md).

The launcher writes a random key for the run (``command.key`` in the run directory, mode 0600) and
hands its path to the base and to the run's commanders (the planner, the sonar node's rotations,
the teleop tool). A commander signs each command with HMAC-SHA256 over a domain-separated message:
``"mobi-authority/1" | kind | commander | counter | payload`` (payload = the command's fields, :func:`canonical`).
The base checks the tag and that the counter exceeds the last one it accepted from that commander
(replays and reordered stale commands are refused). A foreign node without the key cannot make a
command the base accepts.

Pure: no rclpy. The payload of a message is :func:`canonical` (its field values, type-tagged),
not its CDR, whose padding bytes are not defined.
"""
from __future__ import annotations

import hmac
import os
import secrets
import struct
import time
from dataclasses import dataclass, field
from hashlib import sha256
from pathlib import Path

KEY_BYTES = 32
MAC_BYTES = 32
_DOMAIN = b"mobi-authority/1"


@dataclass(frozen=True)
class AuthoritySettings:
    """``authority.*`` parameters of the base (enabled, key_file) and of commanders (key_file)."""
    enabled: bool = field(default=False, metadata={
        "description": "base: move only on commands signed with the run's key (cmd_vel/authorized, signed "
                       "follow_path goals); plain cmd_vel and unsigned goals are refused and counted"})
    key_file: str = field(default="", metadata={
        "description": "the run's command key (hex; written by the launcher as <run-dir>/command.key); "
                       "a commander with a key file signs its commands"})


class CommandKeyError(ValueError):
    """A key file that cannot be used; the message names the file and the problem."""


def write_key(path: str | os.PathLike) -> Path:
    """A fresh random key as hex in ``path`` (created with mode 0600)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")
    return p


def load_key(path: str | os.PathLike) -> bytes:
    p = Path(path)
    try:
        text = p.read_text().strip()
    except OSError as e:
        raise CommandKeyError(f"{p}: cannot read the command key: {e.strerror or e}") from None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise CommandKeyError(f"{p}: the command key is not hex") from None
    if len(key) < 16:
        raise CommandKeyError(f"{p}: the command key has {len(key)} bytes, at least 16 needed")
    return key


def mac(key: bytes, kind: str, commander: str, counter: int, payload: bytes) -> bytes:
    c = commander.encode()
    msg = b"\0".join([_DOMAIN, kind.encode(), struct.pack(">I", len(c)) + c]) + struct.pack(">Q", counter) + payload
    return hmac.new(key, msg, sha256).digest()


class Signer:
    """Signs a commander's commands; counters start at the wall clock's ns so a restarted commander
    keeps counting upwards."""

    def __init__(self, key: bytes, commander: str):
        self.key, self.commander = key, commander
        self._last = 0

    def next_counter(self) -> int:
        self._last = max(self._last + 1, time.time_ns())
        return self._last

    def sign(self, kind: str, payload_fn) -> tuple[int, bytes]:
        """``payload_fn(counter)`` gives the bytes to sign (they may contain the counter)."""
        n = self.next_counter()
        return n, mac(self.key, kind, self.commander, n, payload_fn(n))


class Verifier:
    """Checks tags and counters. ``check`` returns '' when authorised, else the reason."""

    def __init__(self, key: bytes):
        self.key = key
        self._last: dict[str, int] = {}

    def check(self, kind: str, commander: str, counter: int, payload: bytes, tag) -> str:
        tag = bytes(tag)
        if not commander:
            return "no commander"
        if len(tag) != MAC_BYTES:
            return f"no valid tag ({len(tag)} bytes)"
        if not hmac.compare_digest(tag, mac(self.key, kind, commander, int(counter), payload)):
            return f"tag does not verify (commander '{commander}')"
        last = self._last.get(commander, 0)
        if counter <= last:
            return f"stale or replayed counter {counter} <= {last} (commander '{commander}')"
        self._last[commander] = int(counter)
        return ""


# ---- message helpers --------------------------------------------------------------------------
# The tag covers a canonical encoding of the message's fields, not its CDR: Fast CDR leaves its
# alignment padding uninitialised, so the same message serialises to different bytes in two processes.
def canonical(msg, skip: tuple[str, ...] = ()) -> bytes:
    """Type-tagged, length-prefixed big-endian encoding of a ROS message's field values (recursive)."""
    out = bytearray()
    _canon(msg, out, skip)
    return bytes(out)


def _canon(v, out: bytearray, skip=()) -> None:
    if hasattr(v, "get_fields_and_field_types"):
        out += b"M"
        for name in v.get_fields_and_field_types():
            if name not in skip:
                _canon(getattr(v, name), out)
    elif isinstance(v, bool):
        out += b"T" if v else b"F"
    elif isinstance(v, int) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iu" and not hasattr(v, "__len__")):
        out += b"I" + int(v).to_bytes(9, "big", signed=True)
    elif isinstance(v, float) or (hasattr(v, "dtype") and getattr(v.dtype, "kind", "") == "f" and not hasattr(v, "__len__")):
        out += b"D" + struct.pack(">d", float(v))
    elif isinstance(v, str):
        b = v.encode()
        out += b"S" + struct.pack(">I", len(b)) + b
    elif isinstance(v, (bytes, bytearray)):
        out += b"B" + struct.pack(">I", len(v)) + bytes(v)
    else:                                   # list, tuple, array.array, numpy array
        items = list(v)
        out += b"L" + struct.pack(">I", len(items))
        for x in items:
            _canon(x, out)


def goal_payload(goal) -> bytes:
    """What the tag of a FollowPath goal covers: every field but ``mac``."""
    return canonical(goal, skip=("mac",))


def sign_goal(signer: Signer, goal):
    """Fill ``goal.commander``, ``counter`` and ``mac``; returns the goal."""
    goal.commander = signer.commander

    def payload(n):
        goal.counter = n
        return goal_payload(goal)
    n, tag = signer.sign("goal", payload)
    goal.counter, goal.mac = n, list(tag)
    return goal


def check_goal(verifier: Verifier, goal) -> str:
    return verifier.check("goal", goal.commander, int(goal.counter), goal_payload(goal), goal.mac)


def authorized_twist(signer: Signer, twist_stamped):
    """A mobi_interfaces/AuthorizedTwist carrying ``twist_stamped``, signed."""
    from mobi_interfaces.msg import AuthorizedTwist
    n, tag = signer.sign("twist", lambda n: canonical(twist_stamped))
    return AuthorizedTwist(twist=twist_stamped, commander=signer.commander, counter=n, mac=list(tag))


def check_twist(verifier: Verifier, msg) -> str:
    return verifier.check("twist", msg.commander, int(msg.counter), canonical(msg.twist), msg.mac)


def signer_from_file(path: str, commander: str) -> Signer | None:
    """A signer for ``commander`` when ``path`` is set (CommandKeyError when it cannot be read)."""
    return Signer(load_key(path), commander) if path else None
