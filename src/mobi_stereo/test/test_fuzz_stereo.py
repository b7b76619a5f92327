"""Fuzz: the ``stereo`` node's inputs in-process: left/right images (encodings, sizes, steps,
data lengths, frame ids, stamps), camera_info (NaN, +-inf, zero focal lengths, baselines),
pan_tilt/state and pairs taken through processing. Each case: no exception; garbage is a counted
rejection; whatever pair is processed gives finite verticals."""
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from sensor_msgs.msg import CameraInfo, Image, JointState

from mobi_common import fuzz
from mobi_common.fuzz import fuzz_summary  # noqa: F401 - the per-entry-point summary
from mobi_stereo.stereo_node import StereoNode

CH = {"mono8": 1, "rgb8": 3}


@pytest.fixture(scope="module")
def node():
    with fuzz.in_process(StereoNode, {"continuous": False}) as n:
        yield n


def _image():
    @st.composite
    def build(draw):
        enc = draw(fuzz.mostly(st.sampled_from(["mono8", "rgb8"]),
                               st.one_of(st.sampled_from(["bgr8", "mono16", "16UC1", "", "MONO8", "rgb8 "]),
                                         st.text(max_size=10))))
        w = draw(fuzz.mostly(st.integers(8, 96), st.sampled_from([0, 1, 2 ** 32 - 1, 100000])))
        h = draw(fuzz.mostly(st.integers(8, 64), st.sampled_from([0, 1, 2 ** 32 - 1])))
        ch = CH.get(enc, 1)
        step = draw(fuzz.mostly(st.just(w * ch), st.sampled_from([0, max(w * ch - 1, 0), w * ch + 3, 2 ** 32 - 1])))
        n = step * h if 0 <= step * h <= 96 * 64 * 3 + 3 * 64 else 1000
        n = draw(fuzz.mostly(st.just(n), st.sampled_from([0, 1, max(n - 1, 0), n + 1])))
        pattern = draw(st.sampled_from(["noise", "flat", "bars"]))
        rng = np.random.default_rng(draw(st.integers(0, 1000)))
        if pattern == "noise":
            data = rng.integers(0, 256, n, dtype=np.uint8)
        elif pattern == "flat":
            data = np.full(n, draw(st.integers(0, 255)), np.uint8)
        else:
            data = ((np.arange(n) // 7) % 2 * 255).astype(np.uint8)
        m = Image(encoding=enc, width=w, height=h, step=step, data=data.tobytes())
        m.header.frame_id = draw(fuzz.frame_ids("camera_left", "camera_right"))
        fuzz.set_stamp(m.header, draw(fuzz.mostly(st.just((5, 0)), fuzz.stamps())))
        valid = (enc in CH and w > 0 and h > 0 and step >= w * CH[enc] and len(m.data) == step * h)
        return m, valid
    return build()


@fuzz.fuzz_settings(60)
@given(left=_image(), right=_image(), pan=fuzz.mostly(fuzz.finite_float(-3, 3), fuzz.any_float()),
       process=st.booleans())
def test_fuzz_images_and_pairs(node, left, right, pan, process):
    st_msg = JointState(name=["pan", "tilt"], position=[pan, 0.0])
    st_msg.header.stamp.sec = 5
    before = fuzz.rejected(node)
    with fuzz.no_crash("stereo:sub:pan_tilt/state"):
        node._on_state(st_msg)
    if not math.isfinite(pan):
        assert fuzz.rejected(node) == before + 1
    for side, (m, valid) in (("left", left), ("right", right)):
        before = fuzz.rejected(node)
        with fuzz.no_crash(f"stereo:sub:{side}/image_raw"):
            node._on_image(side, m)
        if not valid:
            assert fuzz.rejected(node) == before + 1, f"{side} image {m.encoding!r} {m.width}x{m.height} accepted"
    if process:
        with fuzz.no_crash("stereo:process pair"):
            out = node._process_latest()
        if out is not None:
            for e in out.edges:
                assert all(math.isfinite(v) for v in (e.x, e.y, *e.covariance)), "a non-finite vertical published"


@fuzz.fuzz_settings(80)
@given(k=st.lists(fuzz.mostly(fuzz.finite_float(1, 1000), fuzz.any_float(), odds=8), min_size=9, max_size=9),
       p=st.lists(fuzz.mostly(fuzz.finite_float(-500, 1000), fuzz.any_float(), odds=8), min_size=12, max_size=12),
       w=fuzz.mostly(st.just(640), st.sampled_from([0, 1, 2 ** 32 - 1])),
       h=fuzz.mostly(st.just(480), st.sampled_from([0, 1, 2 ** 32 - 1])), side=st.sampled_from(["left", "right"]))
def test_fuzz_camera_info(node, k, p, w, h, side):
    m = CameraInfo(k=k, p=p, width=w, height=h)
    before = fuzz.rejected(node)
    with fuzz.no_crash(f"stereo:sub:{side}/camera_info"):
        node._on_info(side, m)
        cam = node.camera_model()
    valid = (all(math.isfinite(v) for v in (k[0], k[2], k[4], k[5], p[0], p[3])) and k[0] > 0 and k[4] > 0
             and w > 0 and h > 0 and (side == "left" or (p[0] > 0 and 0 < -p[3] / p[0] < math.inf)))
    if not valid:
        assert fuzz.rejected(node) == before + 1, f"{side} camera_info K={k} P={p} accepted"
    assert all(math.isfinite(v) for v in (cam.f, cam.cx, cam.cy, cam.baseline)) and cam.f > 0 and cam.baseline > 0
