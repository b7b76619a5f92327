"""Message definitions for bags: a rosbags typestore that learns missing types from ``.msg`` files.

Pure module (no rclpy). rosbags ships the common ROS 2 Jazzy types; anything else (the project's
``mobi_interfaces``, or any other installed interface package) is read from
``<prefix>/share/<pkg>/msg/<Name>.msg`` for each prefix on ``AMENT_PREFIX_PATH`` (then the venv),
registered with :func:`rosbags.typesys.get_types_from_msg`, recursively with its dependencies.

The embedded definition is rosbag2's concatenated ``ros2msg`` text (the type, then each dependency
after a ``====`` line and ``MSG: pkg/msg/Name``), and the hash is REP-2011 ``RIHS01_<sha256>``, the
same that rosidl computes, so Foxglove, mcap_ros2 and rosbag2 decode the bag without this workspace.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype


class UnknownTypeError(LookupError):
    """A message type whose definition cannot be found or parsed."""


def share_dirs() -> list[Path]:
    """``share/`` directories to search: each ``AMENT_PREFIX_PATH`` entry, then ``sys.prefix``."""
    dirs: list[Path] = []
    for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if p:
            dirs.append(Path(p) / "share")
    dirs.append(Path(sys.prefix) / "share")
    seen, out = set(), []
    for d in dirs:
        if d not in seen:
            seen.add(d)
            out.append(d)
    return out


def normalize_type(msgtype: str) -> str:
    """``pkg/Name`` -> ``pkg/msg/Name``; ``pkg/msg/Name`` unchanged."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    if len(parts) == 3 and all(parts):
        return msgtype
    raise UnknownTypeError(f"not a ROS 2 message type name: {msgtype!r} (expected pkg/msg/Name)")


def _referenced(fielddefs) -> set[str]:
    """Type names referenced by a rosbags field list (nested arrays/sequences included)."""
    out: set[str] = set()

    def walk(desc):
        kind, rest = desc
        if kind == Nodetype.NAME:
            out.add(rest)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            walk(rest[0])

    for _name, desc in fielddefs[1]:
        walk(desc)
    return out


class TypeRegistry:
    """A Jazzy typestore that registers unknown types from ``.msg`` files on demand.

    ``definition(msgtype) -> (msgdef_text, rihs01)``; raises :class:`UnknownTypeError` naming the type
    and the places searched when no definition exists.
    """

    def __init__(self, share: list[Path] | None = None):
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.share = share if share is not None else share_dirs()
        self._defs: dict[str, tuple[str, str]] = {}

    def ensure(self, msgtype: str) -> str:
        msgtype = normalize_type(msgtype)
        todo = [msgtype]
        while todo:
            name = todo.pop()
            if name in self.store.fielddefs:
                continue
            text, path = self._find_msg(name)
            try:
                types = get_types_from_msg(text, name)
            except Exception as e:  # noqa: BLE001 - rosbags raises its own parse errors
                raise UnknownTypeError(f"{path}: cannot parse message definition: {e}") from None
            self.store.register(types)
            for fd in types.values():
                todo.extend(t for t in _referenced(fd) if t not in self.store.fielddefs)
        return msgtype

    def register_msgdef(self, msgtype: str, msgdef: str) -> None:
        """Register a type from rosbag2's concatenated definition text (as embedded in a bag)."""
        msgtype = normalize_type(msgtype)
        if msgtype in self.store.fielddefs:
            return
        try:
            self.store.register(get_types_from_msg(msgdef, msgtype))
        except Exception as e:  # noqa: BLE001
            raise UnknownTypeError(f"cannot parse embedded definition of {msgtype}: {e}") from None

    def _find_msg(self, msgtype: str) -> tuple[str, Path]:
        pkg, sub, name = msgtype.split("/")
        for d in self.share:
            p = d / pkg / sub / f"{name}.msg"
            if p.is_file():
                return p.read_text(encoding="utf-8"), p
        where = ", ".join(str(d) for d in self.share)
        raise UnknownTypeError(f"no definition for {msgtype}: {pkg}/{sub}/{name}.msg not found under {where}")

    def definition(self, msgtype: str) -> tuple[str, str]:
        msgtype = self.ensure(msgtype)
        if msgtype not in self._defs:
            msgdef, _ = self.store.generate_msgdef(msgtype, ros_version=2)
            self._defs[msgtype] = (msgdef, self.store.hash_rihs01(msgtype))
        return self._defs[msgtype]
