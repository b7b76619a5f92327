"""Bag files without ROS graph: round trip, two independent readers, splits, damage handling."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from mobi_bag import cli
from mobi_bag.mcap_io import scan_mcap
from mobi_bag.storage import BagError, BagWriter, open_bag
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

T0 = 1_700_000_000_000_000_000
DT = 10_000_000

INF = QosTime(9223372036, 854775807)
RELIABLE_TL = Qos(QosHistory.UNKNOWN, 0, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  INF, INF, QosLiveliness.AUTOMATIC, INF, False)
BEST_EFFORT = Qos(QosHistory.UNKNOWN, 0, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
                  INF, INF, QosLiveliness.AUTOMATIC, INF, False)


def write_bag(path: Path, msgs, **kw) -> Path:
    with BagWriter(path, **kw) as w:
        handles = {}
        for topic, typ, t, _m, data in msgs:
            if topic not in handles:
                qos = [BEST_EFFORT] if "image" in topic else [RELIABLE_TL]
                handles[topic] = w.add_topic(topic, typ, qos)
            w.write(handles[topic], t, data)
    return path


def test_core_modules_do_not_import_rclpy():
    code = ("import sys; import mobi_bag.storage, mobi_bag.mcap_io, mobi_bag.recorder, mobi_bag.player, "
            "mobi_bag.info, mobi_bag.types; assert 'rclpy' not in sys.modules, 'rclpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("compression", ["none", "zstd"])
@pytest.mark.parametrize("max_bytes", [0, 40_000])
def test_round_trip_byte_identical_in_order(tmp_path, msgs, compression, max_bytes):
    bag_dir = write_bag(tmp_path / "bag", msgs, compression=compression, max_bytes=max_bytes,
                        chunk_size=8_000)
    bag = open_bag(bag_dir)
    assert not bag.problems and not bag.notes
    got = list(bag.messages())
    assert [(t, ts, d) for t, ts, d in got] == [(m[0], m[2], m[4]) for m in msgs]
    files = sorted(bag_dir.glob("*.mcap"))
    assert (len(files) > 1) == (max_bytes > 0)
    assert bag.compression == ("zstd" if compression == "zstd" else "none")
    meta = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    assert meta["message_count"] == len(msgs)
    assert meta["starting_time"]["nanoseconds_since_epoch"] == T0
    assert meta["duration"]["nanoseconds"] == (len(msgs) - 1) * DT
    assert sum(f["message_count"] for f in meta["files"]) == len(msgs)
    by_name = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert by_name["/stereo/left/image_raw"]["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "best_effort"
    assert by_name["/odom"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert all(t["message_count"] == 15 for t in by_name.values())
    # time window: [start, stop)
    window = list(bag.messages(start=T0 + 10 * DT, stop=T0 + 20 * DT))
    assert [d for _, _, d in window] == [m[4] for m in msgs[10:20]]
    only = list(bag.messages(topics=["/chatter"]))
    assert [d for _, _, d in only] == [m[4] for m in msgs if m[0] == "/chatter"]


def _check_decoded(topic, ref, dec):
    """Field values of a decoded message (rosbags or mcap_ros2 object) equal the original."""
    if topic == "/stereo/left/image_raw":
        assert bytes(dec.data) == bytes(ref.data)
        assert (dec.height, dec.width, dec.encoding) == (ref.height, ref.width, ref.encoding)
        assert (dec.header.stamp.sec, dec.header.stamp.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
    elif topic == "/chatter":
        assert dec.data == ref.data
    elif topic == "/sonar/scan":
        assert len(dec.readings) == 12
        for a, b in zip(dec.readings, ref.readings):
            assert a.sensor == b.sensor
            assert a.range == b.range or (math.isinf(a.range) and math.isinf(b.range))
            assert a.robot_pose.x == b.robot_pose.x and a.bearing == b.bearing
        assert dec.field_of_view == ref.field_of_view
    else:
        assert np.array_equal(np.asarray(dec.pose.covariance, float), np.asarray(ref.pose.covariance, float))
        assert dec.pose.pose.position.x == ref.pose.pose.position.x
        assert dec.child_frame_id == ref.child_frame_id


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_two_independent_readers_agree(tmp_path, msgs, compression):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    bag_dir = write_bag(tmp_path / "bag", msgs, compression=compression, max_bytes=40_000, chunk_size=8_000)
    expected_counts = {}
    for m in msgs:
        expected_counts[m[0]] = expected_counts.get(m[0], 0) + 1

    # reader 1: rosbags AnyReader (uses metadata.yaml + its own MCAP parser + its typestore from the bag)
    seen = []
    with AnyReader([bag_dir]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == expected_counts
        types = {c.topic: c.msgtype for c in r.connections}
        assert types["/sonar/scan"] == "mobi_interfaces/msg/SonarScan"
        for conn, t, raw in r.messages():
            seen.append((conn.topic, t, bytes(raw), r.deserialize(raw, conn.msgtype)))
    assert [(a, b, c) for a, b, c, _ in seen] == [(m[0], m[2], m[4]) for m in msgs]
    for (topic, _t, _raw, dec), ref in zip(seen, msgs):
        _check_decoded(topic, ref[3], dec)

    # reader 2: mcap + mcap_ros2 (decodes from the embedded schema text only)
    seen2 = []
    for f in sorted(bag_dir.glob("*.mcap"), key=lambda p: int(p.stem.rsplit("_", 1)[1])):
        with f.open("rb") as fh:
            reader = make_reader(fh, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                seen2.append((channel.topic, message.log_time, message.data, decoded, schema.name))
    assert [(a, b, c) for a, b, c, _, _ in seen2] == [(m[0], m[2], m[4]) for m in msgs]
    for (topic, _t, _raw, dec, schema_name), ref in zip(seen2, msgs):
        assert schema_name == ref[1]
        _check_decoded(topic, ref[3], dec)


def test_embedded_hash_matches_rosidl(tmp_path, msgs):
    """The REP-2011 hashes the bag carries equal the ones rosidl generated for the installed types."""
    from mobi_bag.types import TypeRegistry

    reg = TypeRegistry()
    for name in ("mobi_interfaces/msg/SonarScan", "mobi_interfaces/msg/BumperState",
                 "sensor_msgs/msg/Image", "nav_msgs/msg/Odometry"):
        assert reg.definition(name)[1] == _rosidl_hash(name), name


def _rosidl_hash(msgtype: str) -> str:
    """RIHS01 string that rosidl_generator_type_description wrote into the installed package."""
    import json
    import os
    pkg, sub, name = msgtype.split("/")
    for prefix in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep):
        p = Path(prefix) / "share" / pkg / sub / f"{name}.json"
        if p.is_file():
            doc = json.loads(p.read_text())
            return next(h["hash_string"] for h in doc["type_hashes"] if h["type_name"] == msgtype)
    raise AssertionError(f"no rosidl type description json for {msgtype}")


def test_unknown_type_is_a_clear_error(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(BagError, match="nosuch_pkg/msg/Thing"):
            w.add_topic("/x", "nosuch_pkg/msg/Thing")


def test_existing_directory_is_refused(tmp_path):
    (tmp_path / "b").mkdir()
    with pytest.raises(BagError, match="exists"):
        BagWriter(tmp_path / "b")


@pytest.mark.parametrize("bad", [dict(compression="lz5"), dict(max_bytes=-1), dict(chunk_size=0)])
def test_bad_writer_settings(tmp_path, bad):
    with pytest.raises(BagError):
        BagWriter(tmp_path / "b", **bad)


# ---------------------------------------------------------------------------------------------
# damage


def _one_file_bag(tmp_path, msgs, **kw) -> tuple[Path, Path]:
    d = write_bag(tmp_path / "bag", msgs, chunk_size=8_000, **kw)
    return d, next(d.glob("*.mcap"))


def _chunk_offsets(f: Path):
    s = scan_mcap(f)
    return s.chunks


@pytest.mark.parametrize("compression", ["none", "zstd"])
def test_truncated_bag_reads_up_to_last_complete_chunk(tmp_path, msgs, compression, capsys):
    d, f = _one_file_bag(tmp_path, msgs, compression=compression)
    chunks = _chunk_offsets(f)
    assert len(chunks) >= 3
    cut = chunks[2].offset + 20                          # inside the third chunk
    data = f.read_bytes()
    f.write_bytes(data[:cut])
    (d / "metadata.yaml").unlink()                       # as after a SIGKILL
    bag = open_bag(d)
    n_ok = sum(sum(c.counts.values()) for c in chunks[:2])
    assert bag.message_count == n_ok
    assert [x[2] for x in bag.messages()] == [m[4] for m in msgs[:n_ok]]
    assert len(bag.problems) == 1
    p = bag.problems[0]
    assert p.kind == "truncated" and p.offset == chunks[2].offset and p.file == f
    assert str(f) in str(p) and f"offset {chunks[2].offset}" in str(p)
    assert any("no metadata.yaml" in n for n in bag.notes)
    assert bag.files[0].readable_end == chunks[2].offset
    # info says where the readable part ends, exit code 1, no traceback
    assert cli.main(["info", str(d)]) == 1
    out = capsys.readouterr().out
    assert f"readable part ends at offset {chunks[2].offset} of {cut} bytes" in out
    assert f"Messages:     {n_ok}" in out
    assert "Traceback" not in out
    # repair: the readable part as a complete bag that rosbags' AnyReader opens and decodes
    from rosbags.highlevel import AnyReader
    from mobi_bag.storage import repair_bag
    assert repair_bag(d, tmp_path / "fixed") == n_ok
    with AnyReader([tmp_path / "fixed"]) as r:
        back = [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]
        scans = [r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages() if c.topic == "/sonar/scan"]
    assert back == [(m[0], m[2], m[4]) for m in msgs[:n_ok]]
    assert scans and scans[0].readings[3].sensor == 3


def test_corrupted_chunk_is_skipped_and_named(tmp_path, msgs, capsys):
    d, f = _one_file_bag(tmp_path, msgs)
    chunks = _chunk_offsets(f)
    data = bytearray(f.read_bytes())
    bad = chunks[1]
    data[bad.data_offset + bad.compressed_size // 2] ^= 0xFF   # flip a byte of message payload
    f.write_bytes(bytes(data))
    bag = open_bag(d)
    assert [(p.kind, p.offset) for p in bag.problems] == [("corrupted", bad.offset)]
    assert "CRC mismatch" in str(bag.problems[0]) and str(f) in str(bag.problems[0])
    skipped = sum(bad.counts.values())
    assert bag.message_count == len(msgs) - skipped
    got = [x[2] for x in bag.messages()]
    n0 = sum(chunks[0].counts.values())
    assert got == [m[4] for m in msgs[:n0]] + [m[4] for m in msgs[n0 + skipped:]]
    assert cli.main(["info", str(d)]) == 1
    out = capsys.readouterr().out
    assert f"offset {bad.offset}: record (opcode 0x06) unreadable: chunk CRC mismatch" in out


def test_corrupted_record_header_stops_reading_there(tmp_path, msgs):
    d, f = _one_file_bag(tmp_path, msgs)
    chunks = _chunk_offsets(f)
    data = bytearray(f.read_bytes())
    data[chunks[2].offset] = 0x77                      # an opcode that does not exist
    f.write_bytes(bytes(data))
    bag = open_bag(d)
    assert bag.problems[0].kind == "corrupted" and bag.problems[0].offset == chunks[2].offset
    assert "invalid record opcode 0x77" in str(bag.problems[0])
    assert bag.message_count == sum(sum(c.counts.values()) for c in chunks[:2])


def test_not_an_mcap_file_is_a_clear_error(tmp_path, msgs, capsys):
    d, f = _one_file_bag(tmp_path, msgs)
    f.write_bytes(b"PK\x03\x04 definitely not mcap" + b"\0" * 100)
    with pytest.raises(BagError, match=r"offset 0: not an MCAP file"):
        open_bag(d)
    assert cli.main(["info", str(d)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "offset 0" in err and "Traceback" not in err


def test_bad_metadata_yaml_falls_back_to_mcap(tmp_path, msgs):
    d, _f = _one_file_bag(tmp_path, msgs)
    (d / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    bag = open_bag(d)
    assert bag.message_count == len(msgs)
    assert any("metadata.yaml: not valid YAML" in n for n in bag.notes)


def test_missing_bag_is_a_clear_error(tmp_path, capsys):
    assert cli.main(["info", str(tmp_path / "nope")]) == 2
    assert "no such bag" in capsys.readouterr().err


def test_info_cli_in_a_subprocess_has_no_traceback(tmp_path, msgs):
    d, f = _one_file_bag(tmp_path, msgs)
    f.write_bytes(f.read_bytes()[:-100])
    r = subprocess.run([sys.executable, "-m", "mobi_bag.info", str(d)], capture_output=True, text=True)
    assert r.returncode == 1
    assert "Traceback" not in r.stdout + r.stderr
    assert "DAMAGED" in r.stdout and str(f) in r.stdout
    # only the summary was cut: every message is still there
    assert f"Messages:     {len(msgs)}" in r.stdout


def test_split_by_duration_and_info_figures(tmp_path, msgs, capsys):
    d = write_bag(tmp_path / "bag", msgs, max_duration=0.2)   # 60 messages 10 ms apart: 0.59 s
    files = sorted(d.glob("*.mcap"))
    assert [f.name for f in files] == ["bag_0.mcap", "bag_1.mcap", "bag_2.mcap"]
    bag = open_bag(d)
    per_file = [sum(sum(c.counts.values()) for c in f.chunks) for f in bag.files]
    assert per_file == [20, 20, 20]                           # each file spans [t, t + 0.2 s)
    assert [x[2] for x in bag.messages()] == [m[4] for m in msgs]
    chat = bag.topics["/chatter"]
    assert chat.count == 15 and chat.frequency == pytest.approx(25.0, rel=1e-12)   # every 40 ms
    assert cli.main(["info", str(d)]) == 0
    out = capsys.readouterr().out
    assert "Duration:     0.590 s" in out and "Messages:     60" in out
    line = next(x for x in out.splitlines() if x.strip().startswith("/chatter"))
    assert "std_msgs/msg/String" in line and " 15 " in line and "25.00" in line
    assert cli.main(["info", "--json", str(d)]) == 0
    import json
    doc = json.loads(capsys.readouterr().out)
    assert doc["start"] == T0 and doc["end"] == T0 + 59 * DT and len(doc["files"]) == 3


def test_record_cli_refuses_an_existing_directory(tmp_path):
    (tmp_path / "exists").mkdir()
    r = subprocess.run([sys.executable, "-m", "mobi_bag.record", "-o", str(tmp_path / "exists")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 1
    assert "exists already" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "mobi_bag.record", "--compression", "lz4"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid choice" in r.stderr
