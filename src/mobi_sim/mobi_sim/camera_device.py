"""The stereo head as a sim Device (SIM_CONTRACT.md): pan/tilt joints, image pairs, truth.

Subscribes ``pan_tilt/command`` (sensor_msgs/JointState: ``position`` for names ``pan``/``tilt``;
either or both; without names, positions are taken as [pan, tilt]). Targets outside the joint
limits (robot.yaml ``pan_tilt``) are clamped and counted; non-finite ones are rejected and counted.
Each joint moves toward its target at ``pan_tilt.max_speed`` [rad/s] of sim time.

Publishes (stamps are sim time):
* ``pan_tilt/state`` (JointState pan, tilt: position = true angle + N(0, angle_sigma^2) encoder
  noise, velocity) at ``cameras.state_rate`` and with every image pair (same stamp as the pair);
  in lockstep both go out after the period's tick, in the order they fell due;
* ``stereo/left/image_raw``, ``stereo/right/image_raw`` (mono8, one stamp per pair) at
  ``cameras.rate``; ``stereo/{left,right}/camera_info`` (true K; right P[0, 3] = -f * baseline);
* ``sim/truth/verticals`` (mobi_interfaces/VerticalEdgeArray, frame ``base_frame``, the pair's
  stamp, true head angles): the vertical edges both cameras see (see camera_model.truth_verticals):
  true (x, y) in base_link, zero covariance, level-image columns, noiseless greys and contrast;
  ``row_top``/``row_bottom`` = the rows of ceiling and floor at the edge in the level left image.

Parameters (prefix ``cameras.``): see :class:`CameraDeviceSettings`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from sensor_msgs.msg import CameraInfo, Image, JointState

from mobi_common.node_util import RELIABLE_QOS, SENSOR_PUB_QOS, Diagnostics, declare_settings
from mobi_interfaces.msg import VerticalEdge, VerticalEdgeArray

from .camera_model import RenderSettings, Rig, Scene, add_noise, render_camera, truth_verticals
from .clock import stamp as _stamp
from .topics import PAN_TILT_COMMAND as TOPIC_PAN_TILT_COMMAND
from .topics import PAN_TILT_STATE as TOPIC_PAN_TILT_STATE
from .topics import STEREO_LEFT_IMAGE as TOPIC_LEFT_IMAGE
from .topics import STEREO_LEFT_INFO as TOPIC_LEFT_INFO
from .topics import STEREO_RIGHT_IMAGE as TOPIC_RIGHT_IMAGE
from .topics import STEREO_RIGHT_INFO as TOPIC_RIGHT_INFO
from .topics import TRUTH_VERTICALS as TOPIC_TRUTH_VERTICALS

PARAM_PREFIX = "cameras."


@dataclass(frozen=True)
class CameraDeviceSettings:
    rate: float = field(default=1.0, metadata={"description": "image pairs per second of sim time [Hz]"})
    state_rate: float = field(default=20.0, metadata={"description": "pan_tilt/state rate [Hz] (plus one per pair)"})
    supersample: int = field(default=4, metadata={"description": "rays per pixel column"})
    floor_grey: float = field(default=60.0, metadata={"description": "floor grey 0..255"})
    ceiling_grey: float = field(default=215.0, metadata={"description": "ceiling grey 0..255"})
    ambient: float = field(default=0.75, metadata={"description": "shading ambient fraction"})
    light_azimuth: float = field(default=0.6, metadata={"description": "light direction in map [rad]"})
    pixel_noise: float = field(default=-1.0, metadata={"description": "grey-level noise sigma; < 0: robot.yaml cameras.pixel_noise"})
    initial_pan: float = field(default=0.0, metadata={"description": "head pan at start [rad]"})
    initial_tilt: float = field(default=0.0, metadata={"description": "head tilt at start [rad] (> 0 looks down)"})
    publish_truth: bool = field(default=True, metadata={"description": "publish sim/truth/verticals with each pair"})
    base_frame: str = field(default="base_link", metadata={"description": "frame of the truth verticals"})
    left_frame: str = field(default="camera_left", metadata={"description": "left optical frame id"})
    right_frame: str = field(default="camera_right", metadata={"description": "right optical frame id"})

    def __post_init__(self):
        if not self.rate > 0 or not self.state_rate > 0:
            raise ValueError("cameras.rate and cameras.state_rate must be > 0")
        RenderSettings(supersample=self.supersample, floor_grey=self.floor_grey,
                       ceiling_grey=self.ceiling_grey, ambient=self.ambient)

    def render_settings(self) -> RenderSettings:
        return RenderSettings(supersample=int(self.supersample), floor_grey=float(self.floor_grey),
                              ceiling_grey=float(self.ceiling_grey), ambient=float(self.ambient),
                              light_azimuth=float(self.light_azimuth))


class PanTilt:
    """Two rate-limited joints with limits (pure). Angles [rad]."""

    def __init__(self, rig: Rig, pan: float = 0.0, tilt: float = 0.0):
        self.rig = rig
        self.limits = (rig.pan_limits, rig.tilt_limits)
        self.q = np.array([self.clamp(0, pan), self.clamp(1, tilt)])
        self.target = self.q.copy()
        self.rate = np.zeros(2)

    def clamp(self, j: int, v: float) -> float:
        lo, hi = self.limits[j]
        return float(min(max(v, lo), hi))

    def command(self, j: int, v: float) -> bool:
        """Set joint j's target; returns False when it had to be clamped to the limits."""
        c = self.clamp(j, v)
        self.target[j] = c
        return c == v

    def step(self, dt: float) -> None:
        dq = np.clip(self.target - self.q, -self.rig.max_speed * dt, self.rig.max_speed * dt)
        self.q = self.q + dq
        self.rate = dq / dt if dt > 0 else np.zeros(2)


class CameraDevice:
    """Device ``cameras``: pan/tilt head and the stereo pair (see module docstring)."""

    def __init__(self, node, world, robot: dict, rng: np.random.Generator):
        self.node = node
        self.s = declare_settings(node, CameraDeviceSettings, prefix=PARAM_PREFIX)
        self.rig = Rig.from_description(robot)
        self.render = self.s.render_settings()
        self.scene = Scene.from_world(world)
        self.rng = rng
        self.noise = self.rig.pixel_noise if self.s.pixel_noise < 0 else float(self.s.pixel_noise)
        self.head = PanTilt(self.rig, self.s.initial_pan, self.s.initial_tilt)
        self.diag = Diagnostics(node, title="cameras")
        self.pub_state = node.create_publisher(JointState, TOPIC_PAN_TILT_STATE, SENSOR_PUB_QOS)
        self.pub_left = node.create_publisher(Image, TOPIC_LEFT_IMAGE, SENSOR_PUB_QOS)
        self.pub_right = node.create_publisher(Image, TOPIC_RIGHT_IMAGE, SENSOR_PUB_QOS)
        # camera_info goes with every image (as ROS drivers do), so it bursts like the images
        self.pub_info_l = node.create_publisher(CameraInfo, TOPIC_LEFT_INFO, SENSOR_PUB_QOS)
        self.pub_info_r = node.create_publisher(CameraInfo, TOPIC_RIGHT_INFO, SENSOR_PUB_QOS)
        self.pub_truth = node.create_publisher(VerticalEdgeArray, TOPIC_TRUTH_VERTICALS, RELIABLE_QOS)
        node.create_subscription(JointState, TOPIC_PAN_TILT_COMMAND, self._on_command, RELIABLE_QOS)
        self._t_last: float | None = None
        self._next_pair = 0.0
        self._next_state = 0.0
        self.pairs = 0
        #: set by the simulator in lockstep: pairs and head states due in a period go out in ``after_tick``
        self.defer = False
        self._deferred: list = []

    # --- messages in
    def _on_command(self, msg: JointState) -> None:
        names = list(msg.name) if msg.name else ["pan", "tilt"][: len(msg.position)]
        if len(names) != len(msg.position) or not names:
            self.diag.reject("bad_command", f"{len(names)} names, {len(msg.position)} positions")
            return
        for n, v in zip(names, msg.position):
            if n not in ("pan", "tilt"):
                self.diag.reject("unknown_joint", f"joint {n!r}")
                continue
            if not math.isfinite(v):
                self.diag.reject("non_finite_command", f"{n} = {v}")
                continue
            if not self.head.command(0 if n == "pan" else 1, float(v)):
                self.diag.reject("command_clamped", f"{n} = {v:.3f} outside the joint limits")

    # --- messages out
    def camera_info(self, which: str, stamp: Time) -> CameraInfo:
        r = self.rig
        m = CameraInfo()
        m.header.stamp = stamp
        m.header.frame_id = self.s.left_frame if which == "left" else self.s.right_frame
        m.width, m.height = r.width, r.height
        m.distortion_model = "plumb_bob"
        m.d = [0.0] * 5
        m.k = [r.f, 0.0, r.cx, 0.0, r.f, r.cy, 0.0, 0.0, 1.0]
        m.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        tx = 0.0 if which == "left" else -r.f * r.baseline
        m.p = [r.f, 0.0, r.cx, tx, 0.0, r.f, r.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        return m

    def _image(self, img: np.ndarray, stamp: Time, frame: str) -> Image:
        m = Image()
        m.header.stamp = stamp
        m.header.frame_id = frame
        m.height, m.width = img.shape
        m.encoding = "mono8"
        m.is_bigendian = 0
        m.step = img.shape[1]
        m.data = img.tobytes()
        return m

    def _state(self, stamp: Time, q: np.ndarray | None = None, rate: np.ndarray | None = None) -> JointState:
        m = JointState()
        m.header.stamp = stamp
        m.name = ["pan", "tilt"]
        noise = self.rng.normal(0.0, self.rig.angle_sigma, 2) if self.rig.angle_sigma > 0 else np.zeros(2)
        m.position = [float(v) for v in (self.head.q if q is None else q) + noise]
        m.velocity = [float(v) for v in (self.head.rate if rate is None else rate)]
        return m

    def _truth(self, pose, stamp: Time, q: np.ndarray | None = None) -> VerticalEdgeArray:
        """The vertical edges both cameras see at ``pose`` with the head at ``q`` (None: now)."""
        q = self.head.q if q is None else q
        pan, tilt = float(q[0]), float(q[1])
        m = VerticalEdgeArray()
        m.header.stamp = stamp
        m.header.frame_id = self.s.base_frame
        m.pan, m.tilt = pan, tilt
        r = self.rig
        for tv in truth_verticals(self.scene, pose, pan, tilt, r, self.render):
            e = VerticalEdge()
            e.x, e.y = tv.base_xy
            e.covariance = [0.0] * 4
            e.column_left, e.column_right = tv.column_left, tv.column_right
            e.sigma_px = 0.0
            e.contrast, e.grey_left, e.grey_right = tv.contrast, tv.grey_left, tv.grey_right
            e.polarity = 1 if tv.contrast > 0 else -1
            e.row_top = r.cy - r.f * (self.scene.ceiling - r.head_height) / tv.depth
            e.row_bottom = r.cy + r.f * r.head_height / tv.depth
            m.edges.append(e)
        return m

    # --- the Device protocol
    def step(self, t: float, body) -> None:
        dt = 0.0 if self._t_last is None else t - self._t_last
        self._t_last = t
        if dt > 0:
            self.head.step(dt)
        if t + 1e-9 >= self._next_pair:
            self._next_pair = max(self._next_pair + 1.0 / self.s.rate, t)
            if self.defer:                       # lockstep: rendered while the participants think
                self._deferred.append((self.publish_pair, (t, np.array(body.pose, dtype=float), self.head.q.copy())))
            else:
                self.publish_pair(t, np.asarray(body.pose, dtype=float))
        if t + 1e-9 >= self._next_state:
            self._next_state = max(self._next_state + 1.0 / self.s.state_rate, t)
            if self.defer:                       # lockstep: no answer depends on it (the base puts it on /tf after its answer)
                self._deferred.append((self._publish_state, (t, self.head.q.copy(), self.head.rate.copy())))
            else:
                self.pub_state.publish(self._state(_stamp(t)))

    def _publish_state(self, t: float, q: np.ndarray, rate: np.ndarray) -> None:
        self.pub_state.publish(self._state(_stamp(t), q, rate))

    def after_tick(self) -> None:
        """Lockstep: render and publish the pairs and head states that fell due in the period just
        ended, each at the pose and head angles of its own step. The simulator calls this right after it sent
        the period's tick, so the rendering overlaps the participants' work (no participant reads
        images: a stereo node is not one); the order of the random draws is fixed by the schedule."""
        pending, self._deferred = self._deferred, []
        for publish, args in pending:          # in the order they fell due (their noise draws too)
            publish(*args)

    def publish_pair(self, t: float, pose: np.ndarray, q: np.ndarray | None = None) -> None:
        """Render and publish one pair (+ infos, head state and truth) stamped ``t``; ``q`` (pan,
        tilt) [rad]: the head's angles then (None: now)."""
        stamp = _stamp(t)
        q = self.head.q if q is None else q
        pan, tilt = float(q[0]), float(q[1])
        left = add_noise(render_camera(self.scene, pose, pan, tilt, "left", self.rig, self.render), self.noise, self.rng)
        right = add_noise(render_camera(self.scene, pose, pan, tilt, "right", self.rig, self.render), self.noise, self.rng)
        self.pub_state.publish(self._state(stamp, q))
        self.pub_info_l.publish(self.camera_info("left", stamp))
        self.pub_info_r.publish(self.camera_info("right", stamp))
        self.pub_left.publish(self._image(left, stamp, self.s.left_frame))
        self.pub_right.publish(self._image(right, stamp, self.s.right_frame))
        if self.s.publish_truth and self.pub_truth.get_subscription_count() > 0:   # truth costs ~20 ms
            self.pub_truth.publish(self._truth(pose, stamp, q))
        self.pairs += 1
