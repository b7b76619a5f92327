"""The ``bumpers`` node: BumperState -> ``bumpers/contacts`` (part of the paper's Lisp machine).

Subscribes ``bumpers`` (mobi_interfaces/BumperState, best effort). Publishes ``bumpers/contacts``
(mobi_interfaces/ContactArray, reliable; header = the BumperState's header) for every accepted
BumperState with a switch pressed, and once for the first one with none pressed after a contact
(an empty array: released). Nothing is published while the ring stays free. The interpretation
is :func:`mobi_bumpers.contacts.interpret` (docs/bumpers.md).

Rejected with a counted diagnostic on /diagnostics (status ``bumpers: bumper inputs``), logged
(throttled), never fatal: a frame other than ``base_frame`` (``wrong_frame``), a zero stamp
(``zero_stamp``), a stamp older than the last accepted one (``stamp_backwards``; an equal stamp is
accepted: the sim publishes a change and its periodic state in one tick). The status also carries
``states``, ``contacts_published`` and ``pressed`` (the last accepted set).
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import sys
from dataclasses import dataclass, field

from rclpy.node import Node

from mobi_common.description import load_robot
from mobi_common.node_util import Diagnostics, declare_settings, run_node
from mobi_common.participant import StampClock
from mobi_interfaces.msg import BumperState, Contact, ContactArray, Gaussian2

from . import topics
from .contacts import BumperGeometry, Interpretation, interpret


@dataclass(frozen=True)
class BumpersNodeSettings:
    base_frame: str = field(default="base_link", metadata={"description": "frame of BumperState in and of ContactArray out"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})

    def __post_init__(self):
        if not isinstance(self.base_frame, str) or not self.base_frame:
            raise ValueError("base_frame must be a non-empty string")


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def to_msg(it: Interpretation, header) -> ContactArray:
    """ContactArray with ``header`` from an Interpretation (base_link, m, rad)."""
    out = ContactArray()
    out.header = header
    for c in it.contacts:
        m = Contact()
        m.kind = int(c.kind)
        m.point = Gaussian2(x=float(c.mean[0]), y=float(c.mean[1]),
                            covariance=[float(v) for v in c.cov.reshape(-1)])
        m.normal, m.normal_sigma = float(c.normal), float(c.normal_sigma)
        m.bumpers = [int(k) for k in c.bumpers]
        out.contacts.append(m)
    out.ambiguous_bumpers = [int(k) for k in it.ambiguous]
    return out


class BumpersNode(Node):
    def __init__(self, **kwargs):
        super().__init__("bumpers", **kwargs)
        self.s = declare_settings(self, BumpersNodeSettings)
        self.geom = BumperGeometry.from_robot(load_robot(self.s.robot_description or None))
        if self.geom.count != 12:
            raise ValueError(f"robot description has {self.geom.count} bumpers; BumperState carries 12")
        self.diag = Diagnostics(self, title="bumper inputs")
        self._stamp_clock = StampClock(self)        # on sim time: the newest state's stamp, not /clock
        self.pub = self.create_publisher(ContactArray, topics.CONTACTS, topics.CONTACTS_QOS)
        self.create_subscription(BumperState, topics.BUMPERS, self._on_state, topics.BUMPERS_QOS)
        self._last_ns = -1
        self._in_contact = False
        self.states = 0
        self.published = 0

    def _accept(self, msg: BumperState) -> bool:
        """The header checks of the module docstring; a rejection is counted and logged."""
        if msg.header.frame_id != self.s.base_frame:
            self.diag.reject("wrong_frame", f"frame_id {msg.header.frame_id!r}, expected {self.s.base_frame!r}")
            return False
        if len(msg.pressed) != self.geom.count:    # bool[12] on the wire; a Python caller can hand any list
            self.diag.reject("wrong_count", f"{len(msg.pressed)} bumpers, the ring has {self.geom.count}")
            return False
        t = _ns(msg.header.stamp)
        if t == 0:
            self.diag.reject("zero_stamp", "BumperState with a zero stamp")
            return False
        if t < self._last_ns:
            self.diag.reject("stamp_backwards", f"stamp {t} ns before the last accepted {self._last_ns} ns")
            return False
        self._last_ns = t
        self._stamp_clock.advance(msg.header.stamp)
        return True

    def _on_state(self, msg: BumperState) -> None:
        if not self._accept(msg):
            return
        self.states += 1
        pressed = list(msg.pressed)
        self.diag.set_value("states", self.states)
        self.diag.set_value("pressed", ",".join(str(k) for k, p in enumerate(pressed) if p) or "-")
        if not any(pressed) and not self._in_contact:
            return
        self._in_contact = any(pressed)
        self.pub.publish(to_msg(interpret(pressed, self.geom), msg.header))
        self.published += 1
        self.diag.set_value("contacts_published", self.published)


def main(args=None) -> None:
    sys.exit(run_node(BumpersNode, args=args))


if __name__ == "__main__":
    main()
