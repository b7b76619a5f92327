"""``bag info``: what a bag holds, and where a damaged one stops being readable. Pure module.

Per topic: type, message count, mean frequency ``(count - 1) / (last - first)`` [Hz], bytes.
For a damaged file it reports each problem (file, byte offset, what) and the readable part:
up to which offset and which bag time the intact chunks reach.
"""
from __future__ import annotations

from datetime import datetime, timezone

from .recorder import human_bytes
from .storage import NS, Bag


def _fmt_time(t: int | None) -> str:
    if t is None:
        return "-"
    iso = datetime.fromtimestamp(t / NS, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")
    return f"{iso[:-3]} UTC ({t / NS:.9f} s)"


def bag_summary(bag: Bag) -> dict:
    """Plain-data summary (also ``bag info --json``)."""
    start, end = bag.start, bag.end
    files = []
    for f in bag.files:
        last_chunk = max((c.stop for c in f.chunks if c.counts), default=None)
        files.append({"path": str(f.path), "size": f.size, "chunks": len(f.chunks),
                      "complete": f.complete, "readable_end": f.readable_end,
                      "readable_until": last_chunk,
                      "problems": [{"offset": p.offset, "kind": p.kind, "what": p.what} for p in f.problems]})
    return {
        "path": str(bag.path),
        "messages": bag.message_count,
        "start": start, "end": end,
        "duration": 0 if start is None else end - start,
        "compression": bag.compression,
        "metadata": bag.metadata is not None,
        "damaged": bag.damaged,
        "notes": list(bag.notes),
        "files": files,
        "topics": [{"name": t.name, "type": t.type, "count": t.count, "frequency": t.frequency,
                    "bytes": t.nbytes, "first": t.first, "last": t.last,
                    "qos": [q.reliability.name.lower() + "/" + q.durability.name.lower()
                            for q in t.offered_qos]}
                   for t in sorted(bag.topics.values(), key=lambda t: t.name)],
    }


def format_info(bag: Bag) -> str:
    s = bag_summary(bag)
    size = sum(f["size"] for f in s["files"])
    lines = [
        f"Bag:          {s['path']}",
        f"Files:        {len(s['files'])} ({human_bytes(size)}), storage mcap, compression {s['compression']}",
        f"Duration:     {s['duration'] / NS:.3f} s",
        f"Start:        {_fmt_time(s['start'])}",
        f"End:          {_fmt_time(s['end'])}",
        f"Messages:     {s['messages']}",
        "Topics:",
    ]
    rows = [("name", "type", "count", "freq [Hz]", "size")]
    for t in s["topics"]:
        rows.append((t["name"], t["type"], str(t["count"]), f"{t['frequency']:.2f}", human_bytes(t["bytes"])))
    widths = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        lines.append("  " + "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    for n in s["notes"]:
        lines.append(f"Note: {n}")
    if s["damaged"]:
        lines.append("DAMAGED:")
        for f in s["files"]:
            for p in f["problems"]:
                lines.append(f"  {f['path']}: offset {p['offset']}: {p['what']} [{p['kind']}]")
            if f["problems"]:
                until = _fmt_time(f["readable_until"]) if f["readable_until"] is not None else "no message"
                lines.append(f"  {f['path']}: readable part ends at offset {f['readable_end']} of "
                             f"{f['size']} bytes ({f['chunks']} intact chunks, last message {until})")
    return "\n".join(lines)


if __name__ == "__main__":  # python -m mobi_bag.info DIR
    import sys

    from .cli import main
    sys.exit(main(["info", *sys.argv[1:]]))
