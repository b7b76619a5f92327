"""A small Foxglove WebSocket client (subprotocol ``foxglove.sdk.v1``), as Foxglove itself talks
to the viewer: read ``serverInfo`` and ``advertise``, ``subscribe`` to channels by topic, and
decode the binary ``messageData`` frames: JSON channels with ``json``, protobuf channels with the
FileDescriptorSet the server advertised (the ``protobuf`` package's descriptor pool: decoded
protobuf messages are message objects, JSON ones dicts). For tests,
benchmarks and a look from the command line:

    python -m mobi_viewer.fgclient ws://127.0.0.1:8765 [--seconds 5]
"""
from __future__ import annotations

import base64
import json
import struct
import sys
import time
from typing import Any, Callable, Iterable

SUBPROTOCOL = "foxglove.sdk.v1"
OP_MESSAGE_DATA = 0x01
OP_TIME = 0x02


class FoxgloveClient:
    def __init__(self, url: str, timeout: float = 10.0):
        from websockets.sync.client import connect
        self.ws = connect(url, legacy=True, subprotocols=[SUBPROTOCOL], open_timeout=timeout, max_size=None)
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}          # id -> advertised channel
        self.by_topic: dict[str, dict] = {}
        self._decoders: dict[int, Callable[[bytes], Any]] = {}
        self._subs: dict[int, int] = {}              # subscription id -> channel id
        self._next_sub = 1
        self.server_time_ns = 0

    def close(self) -> None:
        self.ws.close()

    def __enter__(self) -> "FoxgloveClient":
        return self

    def __exit__(self, *a) -> None:
        self.close()

    # ------------------------------------------------------------------ receiving
    def _handle_text(self, text: str) -> dict:
        msg = json.loads(text)
        op = msg.get("op")
        if op == "serverInfo":
            self.server_info = msg
        elif op == "advertise":
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                self.by_topic[ch["topic"]] = ch
        elif op == "unadvertise":
            for cid in msg["channelIds"]:
                ch = self.channels.pop(cid, None)
                if ch is not None:
                    self.by_topic.pop(ch["topic"], None)
        return msg

    def recv(self, timeout: float):
        """One frame: ('text', dict) or ('message', topic, log_time_ns, decoded) or ('time', ns)
        or ('binary', bytes) for an opcode this client does not know; None on timeout."""
        try:
            data = self.ws.recv(timeout=max(0.0, timeout))
        except TimeoutError:
            return None
        if isinstance(data, str):
            return ("text", self._handle_text(data))
        op = data[0]
        if op == OP_MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", data, 1)
            cid = self._subs.get(sub_id)
            ch = self.channels.get(cid)
            if ch is None:
                return ("binary", data)
            return ("message", ch["topic"], log_time, self.decode(cid, data[13:]))
        if op == OP_TIME:
            (self.server_time_ns,) = struct.unpack_from("<Q", data, 1)
            return ("time", self.server_time_ns)
        return ("binary", data)

    def wait_channels(self, topics: Iterable[str], timeout: float) -> dict:
        """Read frames until every topic of ``topics`` was advertised; returns by_topic."""
        want = set(topics)
        deadline = time.monotonic() + timeout
        while not want <= set(self.by_topic):
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"channels not advertised within {timeout:g} s: {sorted(want - set(self.by_topic))}")
            self.recv(left)
        return self.by_topic

    # ------------------------------------------------------------------ subscribing and decoding
    def subscribe(self, topics: Iterable[str]) -> None:
        subs = []
        for t in topics:
            ch = self.by_topic[t]
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = ch["id"]
            subs.append({"id": sid, "channelId": ch["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, channel_id: int, payload: bytes):
        dec = self._decoders.get(channel_id)
        if dec is None:
            dec = self._decoders[channel_id] = _decoder(self.channels[channel_id])
        return dec(payload)

    def collect(self, predicate: Callable[[dict], bool], timeout: float) -> dict:
        """Read messages into ``{topic: [decoded, ...]}`` until ``predicate(that dict)``."""
        got: dict[str, list] = {}
        deadline = time.monotonic() + timeout
        while not predicate(got):
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"within {timeout:g} s got only {sorted((k, len(v)) for k, v in got.items())}")
            fr = self.recv(left)
            if fr and fr[0] == "message":
                got.setdefault(fr[1], []).append(fr[3])
        return got


def _decoder(ch: dict) -> Callable[[bytes], Any]:
    enc = ch["encoding"]
    if enc == "json":
        return lambda b: json.loads(b.decode("utf-8"))
    if enc == "protobuf":
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
        fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(ch["schema"]))
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        return message_factory.GetMessageClass(pool.FindMessageTypeByName(ch["schemaName"])).FromString
    raise ValueError(f"channel {ch['topic']}: encoding {enc!r} is not decoded here")


def main(argv=None) -> int:
    import argparse
    ap = argparse.ArgumentParser(prog="python -m mobi_viewer.fgclient", description=__doc__.splitlines()[0])
    ap.add_argument("url", nargs="?", default="ws://127.0.0.1:8765")
    ap.add_argument("--seconds", type=float, default=3.0, help="how long to count messages")
    a = ap.parse_args(argv)
    try:
        c = FoxgloveClient(a.url)
    except OSError as e:
        print(f"cannot connect to {a.url}: {e}", file=sys.stderr)
        return 1
    with c:
        c.wait_channels([], 0)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            c.recv(end - time.monotonic())
        print(f"server {c.server_info.get('name')!r}: {len(c.by_topic)} channels")
        c.subscribe(sorted(c.by_topic))
        counts: dict[str, int] = {}
        end = time.monotonic() + a.seconds
        while time.monotonic() < end:
            fr = c.recv(end - time.monotonic())
            if fr and fr[0] == "message":
                counts[fr[1]] = counts.get(fr[1], 0) + 1
        for t in sorted(c.by_topic):
            ch = c.by_topic[t]
            print(f"  {t:28s} {ch['schemaName'] or ch['encoding']:24s} {counts.get(t, 0) / a.seconds:6.1f} msg/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
