"""Two hosts on one machine: two Linux network namespaces joined by a veth pair as the radio link
(docs/two_hosts.md).

``mobi netns up NAME`` makes namespaces ``NAME-robot`` and ``NAME-offboard``, a veth pair between
them (``10.77.0.1`` robot, ``10.77.0.2`` offboard: the addresses live inside the namespaces, so
every link can use the same ones), loopback up in each, and an nftables table ``mobi_link`` in the
robot namespace that drops every multicast packet on the link (multicast is not assumed: discovery
is unicast to the other side's address) and, with ``loss PCT``, drops PCT % of the packets in each
direction (``numgen random mod 100 < PCT``). It writes a Fast DDS profile per side into the link's
directory (``/tmp/mobi-netns/NAME/`` unless ``--dir``): UDPv4 only (no shared memory: the two
namespaces share /dev/shm, and Fast DDS would carry the data there and bypass the link), unicast
initial peers ``127.0.0.1`` (the own side's processes) and the other side's address.

``mobi netns run NAME robot|offboard -- CMD...`` runs a command in a side's namespace with that
profile and a ROS environment that does not override it (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET,
no ROS_LOCALHOST_ONLY, no ROS_STATIC_PEERS). ``cut`` takes the veth down (both ends), ``restore``
brings it up, ``loss 0`` removes the drop, ``down`` deletes the namespaces (and so the veth).

Everything here runs ``ip`` and ``nft`` as root; nftables cannot delay, reorder, duplicate into
the flow, or correlate losses (docs/two_hosts.md).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

SIDES = ("robot", "offboard")
ADDR = {"robot": "10.77.0.1", "offboard": "10.77.0.2"}
PREFIX = 30
DEFAULT_DIR = Path("/tmp/mobi-netns")
TABLE = "mobi_link"
#: Fast DDS tries this many participant ids per initial peer (default 4): a side runs up to a
#: dozen processes (nodes, the recorder, the demo's probe, restarts)
PEERS_RANGE = 40
#: largest UDP datagram Fast DDS sends [bytes]: below the veth's 1500-byte MTU, so that a large
#: message (a camera image) goes as RTPS fragments, each repaired on its own, and never as IP
#: fragments (a 64 kB datagram is 45 of them: at 30 % loss one survives with p = 0.7^45)
MAX_DATAGRAM = 1400


class NetnsError(Exception):
    """A command of the link failed; the message names it and what it printed."""


def _run(cmd: List[str], check: bool = True, input: Optional[str] = None) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, capture_output=True, text=True, input=input)
    if check and p.returncode != 0:
        raise NetnsError(f"{' '.join(cmd)}: exit {p.returncode}: {(p.stderr or p.stdout).strip()}")
    return p


def available() -> Optional[str]:
    """None when namespaces and nftables can be used here, else the reason they cannot."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "'ip' (iproute2) is not installed"
    if shutil.which("nft") is None:
        return "'nft' (nftables) is not installed: scripts/setup installs it"
    return None


@dataclasses.dataclass(frozen=True)
class Link:
    """One radio link: its namespaces, veth ends and profile files."""
    name: str
    dir: Path

    def ns(self, side: str) -> str:
        return f"{self.name}-{side}"

    def veth(self, side: str) -> str:
        # interface names are at most 15 characters
        return ("vr-" if side == "robot" else "vo-") + self.name[-12:]

    def peer(self, side: str) -> str:
        return "offboard" if side == "robot" else "robot"

    def profile(self, side: str) -> Path:
        return self.dir / f"fastdds_{side}.xml"

    # ------------------------------------------------------------------ state
    def exists(self) -> bool:
        out = _run(["ip", "netns", "list"], check=False).stdout
        names = {ln.split()[0] for ln in out.splitlines() if ln.strip()}
        return self.ns("robot") in names or self.ns("offboard") in names

    def ip(self, side: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        return _run(["ip", "-n", self.ns(side), *args], check=check)

    def nft(self, script: str) -> None:
        _run(["ip", "netns", "exec", self.ns("robot"), "nft", "-f", "-"], input=script)

    # ------------------------------------------------------------------ up / down
    def up(self) -> None:
        why = available()
        if why:
            raise NetnsError(why)
        if self.exists():
            raise NetnsError(f"link {self.name}: its namespaces exist already ('mobi netns down {self.name}')")
        try:
            for side in SIDES:
                _run(["ip", "netns", "add", self.ns(side)])
                self.ip(side, "link", "set", "lo", "up")
            _run(["ip", "link", "add", self.veth("robot"), "netns", self.ns("robot"), "type", "veth",
                  "peer", "name", self.veth("offboard"), "netns", self.ns("offboard")])
            for side in SIDES:
                self.ip(side, "addr", "add", f"{ADDR[side]}/{PREFIX}", "dev", self.veth(side))
                self.ip(side, "link", "set", self.veth(side), "up")
            self.set_loss(0)
            self.wait_carrier()
            self.dir.mkdir(parents=True, exist_ok=True)
            for side in SIDES:
                self.profile(side).write_text(fastdds_profile(ADDR[self.peer(side)]))
            (self.dir / "link.json").write_text(json.dumps(self.describe(), indent=2))
        except Exception:
            self.down()
            raise

    def down(self) -> None:
        """Delete both namespaces (the veth goes with them) and the profile directory; no error
        when they are gone already."""
        for side in SIDES:
            _run(["ip", "netns", "del", self.ns(side)], check=False)
        shutil.rmtree(self.dir, ignore_errors=True)

    def describe(self) -> dict:
        return {"name": self.name, "namespaces": {s: self.ns(s) for s in SIDES},
                "veth": {s: self.veth(s) for s in SIDES}, "addresses": dict(ADDR),
                "fastdds_profiles": {s: str(self.profile(s)) for s in SIDES}}

    # ------------------------------------------------------------------ faults
    def set_loss(self, pct: float) -> None:
        """Random drop of ``pct`` % of the packets in each direction of the link (robot side's
        output to and input from the veth), multicast always dropped."""
        pct = int(round(float(pct)))
        if not 0 <= pct <= 100:
            raise NetnsError(f"loss must be 0..100 %, got {pct}")
        v = self.veth("robot")
        drop = (f"    oifname \"{v}\" numgen random mod 100 < {pct} counter drop\n" if pct else "")
        drop_in = (f"    iifname \"{v}\" numgen random mod 100 < {pct} counter drop\n" if pct else "")
        # 'add table' + 'delete table' makes the script idempotent (a missing table is created first)
        self.nft(f"add table inet {TABLE}\ndelete table inet {TABLE}\n"
                 f"table inet {TABLE} {{\n"
                 f"  chain out {{\n    type filter hook output priority 0; policy accept;\n"
                 f"    oifname \"{v}\" ip daddr 224.0.0.0/4 counter drop\n{drop}  }}\n"
                 f"  chain in {{\n    type filter hook input priority 0; policy accept;\n"
                 f"    iifname \"{v}\" ip daddr 224.0.0.0/4 counter drop\n{drop_in}  }}\n"
                 f"}}\n")

    def cut(self) -> None:
        """The radio link fails: both veth ends go down."""
        for side in SIDES:
            self.ip(side, "link", "set", self.veth(side), "down")

    def restore(self) -> None:
        for side in SIDES:
            self.ip(side, "link", "set", self.veth(side), "up")
        self.wait_carrier()

    def operstate(self, side: str) -> str:
        return json.loads(self.ip(side, "-j", "link", "show", self.veth(side)).stdout)[0].get("operstate", "?")

    def wait_carrier(self, timeout: float = 5.0) -> None:
        """Until both veth ends are operationally up. The kernel reports a new carrier up to a
        second late (linkwatch); a Fast DDS participant created before that leaves the veth's
        address out of the locators it announces, and the other side can never reach it."""
        end = time.monotonic() + timeout
        while True:
            states = {side: self.operstate(side) for side in SIDES}
            if all(v == "UP" for v in states.values()):
                return
            if time.monotonic() > end:
                raise NetnsError(f"link {self.name}: veth not up after {timeout:g} s: {states}")
            time.sleep(0.02)                   # kernel state, polled: no event to wait on here

    def counters(self) -> Dict[str, int]:
        """Packets dropped so far by the table's rules: multicast_out/in, loss_out/in."""
        p = _run(["ip", "netns", "exec", self.ns("robot"), "nft", "-j", "list", "table", "inet", TABLE],
                 check=False)
        out: Dict[str, int] = {}
        if p.returncode != 0:
            return out
        for item in json.loads(p.stdout).get("nftables", []):
            rule = item.get("rule")
            if not rule:
                continue
            kind = "multicast" if "224.0.0.0" in json.dumps(rule["expr"]) else "loss"
            pk = next((e["counter"]["packets"] for e in rule["expr"] if "counter" in e), 0)
            key = f"{kind}_{rule['chain']}"
            out[key] = out.get(key, 0) + int(pk)
        return out

    def veth_stats(self, side: str = "robot") -> Dict[str, int]:
        """Kernel counters of one veth end: packets and bytes sent and received."""
        d = json.loads(self.ip(side, "-s", "-j", "link", "show", self.veth(side)).stdout)[0]["stats64"]
        return {"rx_packets": d["rx"]["packets"], "tx_packets": d["tx"]["packets"],
                "rx_bytes": d["rx"]["bytes"], "tx_bytes": d["tx"]["bytes"]}

    # ------------------------------------------------------------------ processes
    def env(self, side: str, domain: int, base: Optional[dict] = None) -> dict:
        return ros_env(self.profile(side), domain, base)

    def command(self, side: str, argv: List[str]) -> List[str]:
        return ["ip", "netns", "exec", self.ns(side), *argv]

    def popen(self, side: str, argv: List[str], domain: int, **kw) -> subprocess.Popen:
        """Start ``argv`` in a side's namespace with its ROS environment (own session, so that a
        signal to its process group reaches everything it starts)."""
        kw.setdefault("start_new_session", True)
        return subprocess.Popen(self.command(side, argv), env=self.env(side, domain), **kw)


def ros_env(profile: Path, domain: int, base: Optional[dict] = None) -> dict:
    """Environment of a process on one side: the side's Fast DDS profile, nothing that overrides
    its peers (no localhost-only range, no static peers)."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(int(domain))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    for k in ("ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "FASTDDS_BUILTIN_TRANSPORTS"):
        env.pop(k, None)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    if not env.get("AMENT_PREFIX_PATH"):
        env["AMENT_PREFIX_PATH"] = os.environ.get("VIRTUAL_ENV") or sys.prefix
    env["PYTHONUNBUFFERED"] = "1"
    return env


def fastdds_profile(peer: str, heartbeat_ms: int = 10) -> str:
    """The Fast DDS XML of one side: UDPv4 only, unicast discovery to 127.0.0.1 and ``peer``."""
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- Written by mobi_launch.netns for one side of a two-host link (docs/two_hosts.md).
     UDPv4 only: the shared-memory transport is off, because both namespaces see the same /dev/shm
     and Fast DDS would otherwise carry the data there, bypassing the link. Discovery is unicast to
     this side's own processes (127.0.0.1) and to the other side ({peer}); multicast is neither
     listened to nor sent (the link drops it). Datagrams of at most {MAX_DATAGRAM} bytes (no IP
     fragments: a large message goes as RTPS fragments, each repaired alone). Fast discovery as in
     mobi_common/config/fastdds_fast_discovery.xml; a {heartbeat_ms} ms reliable heartbeat and 1 ms
     response delays: a sample the link lost is repaired within a few tens of milliseconds. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>mobi_link_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>{PEERS_RANGE}</maxInitialPeersRange>
        <maxMessageSize>{MAX_DATAGRAM}</maxMessageSize>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="mobi_two_hosts" is_default_profile="true">
      <rtps>
        <userTransports><transport_id>mobi_link_udp</transport_id></userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <discovery_config>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>100000000</nanosec></period>
            </initialAnnouncements>
            <leaseDuration><sec>10</sec></leaseDuration>
            <leaseAnnouncement><sec>1</sec></leaseAnnouncement>
          </discovery_config>
          <metatrafficUnicastLocatorList>
            <locator><udpv4><address>0.0.0.0</address></udpv4></locator>
          </metatrafficUnicastLocatorList>
          <initialPeersList>
            <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
            <locator><udpv4><address>{peer}</address></udpv4></locator>
          </initialPeersList>
        </builtin>
        <defaultUnicastLocatorList>
          <locator><udpv4><address>0.0.0.0</address></udpv4></locator>
        </defaultUnicastLocatorList>
      </rtps>
    </participant>
    <data_writer profile_name="mobi_reliable_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>{heartbeat_ms * 1000000}</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>1000000</nanosec></nackResponseDelay>
      </times>
    </data_writer>
    <data_reader profile_name="mobi_reliable_reader" is_default_profile="true">
      <times>
        <heartbeatResponseDelay><sec>0</sec><nanosec>1000000</nanosec></heartbeatResponseDelay>
      </times>
    </data_reader>
  </profiles>
</dds>
"""


def link(name: str, dir: Optional[str] = None) -> Link:
    if not name or len(name) > 24 or not all(c.isalnum() or c in "-_" for c in name):
        raise NetnsError(f"link name {name!r}: 1-24 letters, digits, '-' or '_'")
    return Link(name=name, dir=Path(dir) if dir else DEFAULT_DIR / name)


# ------------------------------------------------------------------------------ command line
def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="mobi netns", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", default=None, help="directory of the link's profiles (default /tmp/mobi-netns/NAME)")
    sub = ap.add_subparsers(dest="verb", required=True)
    for verb, text in (("up", "make the two namespaces, the veth and the Fast DDS profiles"),
                       ("down", "delete the namespaces and the profiles"),
                       ("cut", "take the veth down (the link fails)"),
                       ("restore", "bring the veth up again"),
                       ("status", "the link's namespaces, addresses, drop counters (JSON)")):
        p = sub.add_parser(verb, help=text)
        p.add_argument("name", nargs="?", default="mobi", help="link name (default mobi)")
    p = sub.add_parser("loss", help="drop PCT %% of the packets in each direction (0 = none)")
    p.add_argument("name", nargs="?", default="mobi")
    p.add_argument("pct", type=float)
    p = sub.add_parser("run", help="run a command on one side: run NAME robot|offboard [--domain N] -- CMD ...")
    p.add_argument("name")
    p.add_argument("side", choices=SIDES)
    p.add_argument("--domain", type=int, default=int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    return ap


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    cmd: List[str] = []
    if "--" in argv:                              # run NAME SIDE [--domain N] -- CMD ...
        i = argv.index("--")
        argv, cmd = argv[:i], argv[i + 1:]
    args = parser().parse_args(argv)
    try:
        lk = link(args.name, args.dir)
        if args.verb == "up":
            lk.up()
            print(f"[netns] link {lk.name}: {lk.ns('robot')} ({ADDR['robot']}) <-> {lk.ns('offboard')} "
                  f"({ADDR['offboard']}); Fast DDS profiles {lk.profile('robot')}, {lk.profile('offboard')}")
            print(f"[netns] start a side with: scripts/mobi netns run {lk.name} robot -- scripts/mobi launch onboard --authority-key KEY")
        elif args.verb == "down":
            lk.down()
            print(f"[netns] link {lk.name}: removed")
        elif args.verb == "cut":
            lk.cut()
            print(f"[netns] link {lk.name}: cut (veth down)")
        elif args.verb == "restore":
            lk.restore()
            print(f"[netns] link {lk.name}: restored (veth up)")
        elif args.verb == "loss":
            lk.set_loss(args.pct)
            print(f"[netns] link {lk.name}: {args.pct:g} % random drop each way")
        elif args.verb == "status":
            if not lk.exists():
                print(f"[netns] link {lk.name}: no such link", file=sys.stderr)
                return 1
            print(json.dumps({**lk.describe(), "dropped": lk.counters(), "veth_robot": lk.veth_stats()}, indent=2))
        elif args.verb == "run":
            if not cmd:
                print("mobi netns run: no command given (run NAME SIDE -- CMD ...)", file=sys.stderr)
                return 2
            if not lk.profile(args.side).is_file():
                print(f"mobi netns run: {lk.profile(args.side)}: no such file ('mobi netns up {lk.name}' first)",
                      file=sys.stderr)
                return 2
            os.execvpe("ip", lk.command(args.side, cmd), lk.env(args.side, args.domain))
    except NetnsError as e:
        print(f"mobi netns: error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
