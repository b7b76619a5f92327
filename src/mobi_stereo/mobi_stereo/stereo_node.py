"""The ``stereo`` node: image pairs + head state -> ``stereo/verticals`` (the paper's VAX).

Subscribes ``stereo/{left,right}/image_raw`` (mono8 or rgb8; a pair = one image of each with the
same stamp, within ``stamp_tolerance``), ``stereo/{left,right}/camera_info`` (f, c_x, c_y from K;
baseline = -P_right[0, 3] / f; until they arrive, the robot description's cameras section) and
``pan_tilt/state`` (JointState ``pan``, ``tilt``; interpolated at the pair's stamp).

Publishes ``stereo/verticals`` (mobi_interfaces/VerticalEdgeArray, header = the pair's stamp and
``base_frame``; pan/tilt used) for the newest pair at most ``rate`` times a second (rate 0: every
pair), and serves ``stereo/capture`` (std_srvs/Trigger): the next pair to complete after the
request is processed at once and published; the response says how many edges and the stamp
("<n> edges, stamp <sec>.<nanosec>"), or why not (timeout after ``capture_timeout`` s). The head
at the pair is taken once a ``pan_tilt/state`` stamped at or after the pair has come (at most
``head_state_wait`` s later).

Rejected with a counted diagnostic (mobi_common Diagnostics on /diagnostics): images whose
encoding is not mono8/rgb8 (``bad_encoding``), whose data does not match height x step
(``bad_data``), a pair whose sizes differ (``size_mismatch``), images left without a partner of
the same stamp (``stamp_mismatch``), pairs without a head state within ``head_state_tolerance``
(``no_head_state``), camera_info without a usable K/P (``bad_camera_info``).
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import math
import sys
import threading
from dataclasses import dataclass, field

import cv2
import numpy as np
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from mobi_common.description import load_robot
from mobi_common.node_util import Diagnostics, declare_settings, run_node
from mobi_common.participant import StampClock
from mobi_interfaces.msg import VerticalEdge, VerticalEdgeArray

from . import topics
from .head import KEEP, head_at
from .pipeline import CameraModel, StereoSettings, process_pair


@dataclass(frozen=True)
class StereoNodeSettings:
    rate: float = field(default=2.0, metadata={"description": "most pairs processed per second [Hz] (0: every pair)"})
    continuous: bool = field(default=True, metadata={
        "description": "process pairs as they come (at most rate Hz); false: only the pairs stereo/capture asks for"})
    stamp_tolerance: float = field(default=1e-6, metadata={"description": "left/right stamps within this are one pair [s]"})
    head_state_tolerance: float = field(default=0.2, metadata={"description": "largest gap between the pair's stamp and a pan_tilt/state [s]"})
    capture_timeout: float = field(default=5.0, metadata={"description": "how long stereo/capture waits for the next pair [s, wall]"})
    head_state_wait: float = field(default=2.0, metadata={
        "description": "how long stereo/capture then waits for a pan_tilt/state stamped at or after the pair [s, wall]"})
    base_frame: str = field(default="base_link", metadata={"description": "frame of the published verticals"})
    reliable_images: bool = field(default=False, metadata={
        "description": "subscribe to the images reliably: across a lossy link a best-effort image (hundreds of "
                       "fragments) never arrives whole (the offboard profile; docs/two_hosts.md)"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})

    def __post_init__(self):
        if (self.rate < 0 or self.stamp_tolerance < 0 or self.head_state_tolerance < 0 or self.capture_timeout <= 0
                or self.head_state_wait < 0):
            raise ValueError("rate, stamp_tolerance, head_state_tolerance, head_state_wait must be >= 0, "
                             "capture_timeout > 0")
        if not self.base_frame:
            raise ValueError("base_frame must not be empty")


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class StereoNode(Node):
    def __init__(self, **kwargs):
        super().__init__("stereo", **kwargs)
        self.s = declare_settings(self, StereoNodeSettings)
        self.core = declare_settings(self, StereoSettings)
        robot = load_robot(self.s.robot_description or None)
        c = robot["cameras"]
        w, h = int(c["width"]), int(c["height"])
        self.cam_default = CameraModel(float(c["focal_length"]), (w - 1) / 2.0, (h - 1) / 2.0, w, h, float(c["baseline"]))
        self.head_height = float(c["head_height"])
        self.angle_sigma = float(robot["pan_tilt"].get("angle_sigma", 0.0))
        self.info: dict[str, CameraInfo] = {}
        self.diag = Diagnostics(self, title="stereo inputs")
        self._stamp_clock = StampClock(self)        # on sim time: the newest head state's stamp, not /clock
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._latest: dict[str, tuple[int, np.ndarray, object]] = {}
        self._pair: tuple | None = None          # (stamp_ns, header stamp, left, right)
        self._pairs_completed = 0
        self._last_processed = -1
        self._states: list[tuple[int, float, float]] = []
        self.processed = 0
        self.captures = 0                        # stereo/capture requests taken (waiting or answered)
        g_in = MutuallyExclusiveCallbackGroup()
        g_srv = ReentrantCallbackGroup()
        self.pub = self.create_publisher(VerticalEdgeArray, topics.VERTICALS, topics.VERTICALS_QOS)
        img_qos = topics.RELIABLE_IMAGE_QOS if self.s.reliable_images else topics.IMAGE_QOS
        self.create_subscription(Image, topics.LEFT_IMAGE, lambda m: self._on_image("left", m), img_qos, callback_group=g_in)
        self.create_subscription(Image, topics.RIGHT_IMAGE, lambda m: self._on_image("right", m), img_qos, callback_group=g_in)
        self.create_subscription(CameraInfo, topics.LEFT_INFO, lambda m: self._on_info("left", m), topics.INFO_QOS, callback_group=g_in)
        self.create_subscription(CameraInfo, topics.RIGHT_INFO, lambda m: self._on_info("right", m), topics.INFO_QOS, callback_group=g_in)
        self.create_subscription(JointState, topics.PAN_TILT_STATE, self._on_state, topics.STATE_QOS, callback_group=g_in)
        self.create_service(Trigger, topics.CAPTURE, self._on_capture, callback_group=g_srv)
        if self.s.rate > 0 and self.s.continuous:
            self.create_timer(1.0 / self.s.rate, self._on_timer, callback_group=g_in)

    # ------------------------------------------------------------------ inputs
    def _on_info(self, side: str, msg: CameraInfo) -> None:
        k, p = list(msg.k), list(msg.p)
        if (len(k) != 9 or len(p) != 12 or not all(math.isfinite(v) for v in (k[0], k[2], k[4], k[5], p[0], p[3]))
                or not k[0] > 0 or not k[4] > 0 or msg.width == 0 or msg.height == 0):
            self.diag.reject("bad_camera_info", f"{side}: K={k} size {msg.width}x{msg.height}")
            return
        if side == "right" and not (p[0] > 0 and 0 < -p[3] / p[0] < math.inf):
            self.diag.reject("bad_camera_info", f"right P[0,3]={p[3]}: no positive baseline")
            return
        self.info[side] = msg

    def camera_model(self) -> CameraModel:
        L, R = self.info.get("left"), self.info.get("right")
        if L is None or R is None:
            return self.cam_default
        return CameraModel(float(L.k[0]), float(L.k[2]), float(L.k[5]), int(L.width), int(L.height),
                           float(-R.p[3] / R.p[0]))

    def _on_state(self, msg: JointState) -> None:
        names = list(msg.name)
        if "pan" not in names or "tilt" not in names or len(msg.position) != len(names):
            self.diag.reject("bad_head_state", f"names {names}, {len(msg.position)} positions")
            return
        pan, tilt = msg.position[names.index("pan")], msg.position[names.index("tilt")]
        if not (np.isfinite(pan) and np.isfinite(tilt)):
            self.diag.reject("bad_head_state", "non-finite angle")
            return
        self._stamp_clock.advance(msg.header.stamp)
        with self._cond:
            self._states.append((_ns(msg.header.stamp), float(pan), float(tilt)))
            self._states.sort(key=lambda s: s[0])
            del self._states[:-KEEP]
            self._cond.notify_all()            # a capture may be waiting for the head at its pair

    def _to_grey(self, msg: Image) -> np.ndarray | None:
        ch = {"mono8": 1, "rgb8": 3}.get(msg.encoding)
        if ch is None:
            self.diag.reject("bad_encoding", f"encoding {msg.encoding!r} (need mono8 or rgb8)")
            return None
        if msg.width == 0 or msg.height == 0 or msg.step < msg.width * ch or len(msg.data) != msg.step * msg.height:
            self.diag.reject("bad_data", f"{msg.width}x{msg.height} step {msg.step}, {len(msg.data)} bytes")
            return None
        a = np.frombuffer(msg.data, dtype=np.uint8).reshape(msg.height, msg.step)[:, : msg.width * ch]
        if ch == 3:
            return cv2.cvtColor(np.ascontiguousarray(a.reshape(msg.height, msg.width, 3)), cv2.COLOR_RGB2GRAY)
        return np.ascontiguousarray(a)

    def _on_image(self, side: str, msg: Image) -> None:
        img = self._to_grey(msg)
        if img is None:
            return
        t = _ns(msg.header.stamp)
        other = "right" if side == "left" else "left"
        tol = int(round(self.s.stamp_tolerance * 1e9))
        process_now = False
        with self._lock:
            if side in self._latest:
                self.diag.reject("stamp_mismatch", f"{side} image at {self._latest[side][0]} ns had no partner")
            self._latest[side] = (t, img, msg.header.stamp)
            o = self._latest.get(other)
            if o is None:
                return
            if abs(o[0] - t) <= tol:
                left = self._latest.pop("left")
                right = self._latest.pop("right")
                if left[1].shape != right[1].shape:
                    self.diag.reject("size_mismatch", f"left {left[1].shape} right {right[1].shape}")
                    return
                self._pair = (left[0], left[2], left[1], right[1])
                self._pairs_completed += 1
                self._cond.notify_all()
                process_now = self.s.rate == 0 and self.s.continuous
            elif o[0] < t - tol:       # the other side's image is older and will never be paired
                self.diag.reject("stamp_mismatch", f"{other} image at {o[0]} ns, {side} at {t} ns")
                del self._latest[other]
        if process_now:
            self._process_latest()

    # ------------------------------------------------------------------ processing
    def _head_at(self, t: int):
        """(pan, tilt) at stamp t [ns], linearly interpolated; None if no state near enough."""
        return head_at(self._states, t, self.s.head_state_tolerance)

    def _on_timer(self) -> None:
        self._process_latest()

    def _process_latest(self) -> VerticalEdgeArray | None:
        with self._lock:
            if self._pair is None or self._pairs_completed == self._last_processed:
                return None
            pair, n = self._pair, self._pairs_completed
            self._last_processed = n
            head = self._head_at(pair[0])
        if head is None:
            self.diag.reject("no_head_state", f"no pan_tilt/state within {self.s.head_state_tolerance} s of the pair")
            return None
        return self._process(pair, head)

    def _process(self, pair, head) -> VerticalEdgeArray:
        _, stamp, left, right = pair
        pan, tilt = head
        cam = self.camera_model()
        if left.shape != (cam.height, cam.width):
            cam = CameraModel(cam.f, cam.cx, cam.cy, left.shape[1], left.shape[0], cam.baseline)
        res = process_pair(left, right, cam, pan, tilt, self.core, self.angle_sigma, self.head_height)
        msg = VerticalEdgeArray()
        msg.header.stamp = stamp
        msg.header.frame_id = self.s.base_frame
        msg.pan, msg.tilt = float(pan), float(tilt)
        for i in range(len(res)):
            e = VerticalEdge()
            e.x, e.y = float(res.xy[i, 0]), float(res.xy[i, 1])
            e.covariance = [float(v) for v in res.cov[i].reshape(-1)]
            e.column_left, e.column_right = float(res.column_left[i]), float(res.column_right[i])
            e.sigma_px = float(res.sigma_px[i])
            e.contrast = float(res.left.contrast[i])
            e.grey_left, e.grey_right = float(res.left.grey_left[i]), float(res.left.grey_right[i])
            e.polarity = int(res.left.polarity[i])
            e.row_top = float(res.left.row_top[i] + res.row_offset)
            e.row_bottom = float(res.left.row_bottom[i] + res.row_offset)
            msg.edges.append(e)
        self.pub.publish(msg)
        self.processed += 1
        self.diag.set_value("pairs_processed", self.processed)
        self.diag.set_value("last_edges", len(res))
        return msg

    def _on_capture(self, request, response):
        with self._cond:
            start = self._pairs_completed
            self.captures += 1
            ok = self._cond.wait_for(lambda: self._pairs_completed > start, timeout=self.s.capture_timeout)
            if not ok:
                response.success = False
                response.message = f"no image pair within {self.s.capture_timeout} s"
                return response
            pair = self._pair
            self._last_processed = self._pairs_completed
            # the images and the head states are separate subscriptions, and the pair can be taken
            # before the states around its stamp (seen at rate 0 beside two busy loops: three captures
            # in a row found none, and the sense failed): the head at the pair is known once a state
            # stamped at or after it has come, or the wait is over
            t = pair[0]
            self._cond.wait_for(lambda: bool(self._states) and self._states[-1][0] >= t,
                                timeout=self.s.head_state_wait)
            head = self._head_at(t)
        if head is None:
            self.diag.reject("no_head_state", "capture: no pan_tilt/state near the pair")
            response.success = False
            response.message = "no pan_tilt/state near the pair's stamp"
            return response
        msg = self._process(pair, head)
        response.success = True
        response.message = f"{len(msg.edges)} edges, stamp {msg.header.stamp.sec}.{msg.header.stamp.nanosec:09d}"
        return response


def main(args=None) -> None:
    sys.exit(run_node(StereoNode, args=args, multithreaded=True))


if __name__ == "__main__":
    main()
