"""The ``viewer`` node: the live view of a run (offboard; the Lisp machine's graphical display).

Serves, on localhost only:
- the Foxglove WebSocket protocol (foxglove-sdk) on ``port`` (default 8765): the robot, its sonar
  rays, bumpers, contacts, stereo verticals with their covariance ellipses, the world model's
  frames, points, walls, doors and halls (its markers and its map), the route, the mission's
  progress and the e-stop, as Foxglove schemas (SceneUpdate, PoseInFrame, FrameTransforms, ...)
  or JSON; ``/tf`` and ``/tf_static`` are forwarded when tf2_msgs is installed;
- the status page on ``http_port`` (default 8766): one self-contained HTML page with a canvas,
  fed by Server-Sent Events from this node (mobi_viewer.web).

Both URLs are logged at start (and so printed by the launcher as ``[viewer] ...``). A port in use
is replaced by a free one when ``port_fallback`` is true (the log names the one taken).

Cost: the high-rate streams (odom, worldmodel/pose, sonar/range, bumpers, /tf, /clock) are not
handed to callbacks one by one: a second, unspun node keeps a short keep-last queue of each, and
a wall-clock timer takes what is queued ``rate`` times a second (default 10 Hz). The rare,
latched inputs (map, markers, e-stop, route, contacts, scans, verticals, the mission's feedback)
have ordinary callbacks. Foxglove messages are built only for channels a client subscribes to,
and while nobody looks (no page open, no Foxglove subscription) the timer takes nothing: the
queues hold the latest of each stream for the first look.

Inputs are never trusted: a message with non-finite numbers, an unknown sonar frame or a wrong
array size is rejected, counted on /diagnostics (``viewer: inputs``) and logged (throttled).
"""
from __future__ import annotations

if __name__ == "__main__":               # started as a node process: a SIGINT while importing stops it
    from mobi_common.signals import note_sigint
    note_sigint()

import errno
import ipaddress
import math
import re
import sys
from dataclasses import dataclass, field

import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mobi_common.description import load_robot
from mobi_common.node_util import LATCHED_QOS, Diagnostics, declare_settings, run_node, take_queued

from .geometry import RobotShape, quat_yaw
from .model import MapData, Pose2, ViewModel

#: the streams sampled rate times a second (topic -> keep-last depth of the queue)
SAMPLED = {"odom": 1, "worldmodel/pose": 1, "sonar/range": 48, "bumpers": 20, "/clock": 1, "/tf": 50}


@dataclass(frozen=True)
class ViewerSettings:
    host: str = field(default="127.0.0.1", metadata={"description": "address both servers bind to (loopback only)"})
    port: int = field(default=8765, metadata={"description": "Foxglove WebSocket port (0: any free port)"})
    http_port: int = field(default=8766, metadata={"description": "status page HTTP port (0: any free port)"})
    port_fallback: bool = field(default=True, metadata={"description": "a port in use -> take a free one (logged)"})
    rate: float = field(default=10.0, metadata={"description": "[Hz] wall: sampling of the high-rate topics, page updates"})
    map_frame: str = field(default="map", metadata={"description": "the world model's frame F_0"})
    odom_frame: str = field(default="odom", metadata={"description": "the odometry frame"})
    base_frame: str = field(default="base_link", metadata={"description": "the robot's frame"})
    robot_description: str = field(default="", metadata={"description": "robot.yaml path ('' = the shipped one)"})
    forward_tf: bool = field(default=True, metadata={"description": "forward /tf and /tf_static (when tf2_msgs imports)"})
    title: str = field(default="Mobi", metadata={"description": "the server's name in Foxglove and the page's title"})

    def __post_init__(self):
        try:
            loop = self.host == "localhost" or ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            loop = False
        if not loop:
            raise ValueError(f"host {self.host!r}: the viewer serves localhost only (127.0.0.1, ::1, localhost)")
        for name in ("port", "http_port"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 65535):
                raise ValueError(f"{name} must be a port number 0..65535, got {v!r}")
        if not (isinstance(self.rate, (int, float)) and 0.5 <= self.rate <= 50.0):
            raise ValueError(f"rate must be in [0.5, 50] Hz, got {self.rate!r}")


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _finite(*vals) -> bool:
    return all(math.isfinite(float(v)) for v in vals)


def _cov6_to_3(c) -> np.ndarray:
    C = np.asarray(c, dtype=float).reshape(6, 6)
    return C[np.ix_([0, 1, 5], [0, 1, 5])]


def _bind_error(e: BaseException) -> bool:
    s = str(e).lower()
    return (isinstance(e, OSError) and e.errno == errno.EADDRINUSE) or "in use" in s or "addrinuse" in s


class ViewerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("viewer", **kwargs)
        self.s = declare_settings(self, ViewerSettings)
        self.shape = RobotShape.from_description(load_robot(self.s.robot_description or None))
        self.diag = Diagnostics(self, title="inputs")
        self.model = ViewModel(self.shape)
        self._sonar_re = re.compile(r"^sonar_(\d+)$")
        self._resend: set = set()           # channel topics a client just subscribed to (latched content)
        self._last_sent: dict = {}
        self._last_bumpers: list = []
        self._tf_pubs = self._tf_static_pubs = 0
        self._ticks = 0
        self._start_foxglove()
        try:
            self._start_page()
        except BaseException:
            self.ws.stop()                  # no server left behind by a node that did not start
            raise
        self._subscribe()
        self._sampler = Node("viewer_sampler", context=self.context, namespace=self.get_namespace(),
                             use_global_arguments=False, start_parameter_services=False,
                             enable_rosout=False)
        self._sampled = self._sample_subscriptions()
        self._timer = self.create_timer(1.0 / self.s.rate, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.diag.set_value("foxglove_url", self.ws_url)
        self.diag.set_value("page_url", self.page_url)
        self.get_logger().info(f"Foxglove: connect to {self.ws_url} (Open connection > Foxglove WebSocket); "
                               f"status page: {self.page_url}")

    # ------------------------------------------------------------------ servers
    def _start_foxglove(self) -> None:
        import foxglove
        from foxglove import Capability
        from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, PosesInFrameChannel, SceneUpdateChannel

        node = self

        class Listener:
            def on_subscribe(self, client, channel):
                node._resend.add(channel.topic)

            def on_unsubscribe(self, client, channel):
                pass

        port = self.s.port
        try:
            self.ws = foxglove.start_server(name=self.s.title, host=self.s.host, port=port, capabilities=[Capability.Time],
                                            server_listener=Listener())
        except Exception as e:  # noqa: BLE001 - the SDK raises its own error type for a taken port
            if not (self.s.port_fallback and port != 0):
                raise ValueError(f"cannot serve Foxglove on {self.s.host}:{port}: {e}") from None
            self.get_logger().warning(f"Foxglove port {port} unavailable ({e}); taking a free port")
            self.ws = foxglove.start_server(name=self.s.title, host=self.s.host, port=0, capabilities=[Capability.Time],
                                            server_listener=Listener())
        self.ws_url = f"ws://{self.s.host}:{self.ws.port}"
        J = foxglove.Channel
        obj = {"type": "object"}
        self.ch = {
            "/odom": PoseInFrameChannel("/odom"),
            "/worldmodel/pose": PoseInFrameChannel("/worldmodel/pose"),
            "/viewer/robot": SceneUpdateChannel("/viewer/robot"),
            "/viewer/pose_ellipse": SceneUpdateChannel("/viewer/pose_ellipse"),
            "/viewer/sonar_rays": SceneUpdateChannel("/viewer/sonar_rays"),
            "/viewer/sonar_scan": SceneUpdateChannel("/viewer/sonar_scan"),
            "/viewer/sonar_features": SceneUpdateChannel("/viewer/sonar_features"),
            "/viewer/contacts": SceneUpdateChannel("/viewer/contacts"),
            "/viewer/verticals": SceneUpdateChannel("/viewer/verticals"),
            "/viewer/route": SceneUpdateChannel("/viewer/route"),
            "/worldmodel/markers": SceneUpdateChannel("/worldmodel/markers"),
            "/planner/route": PosesInFrameChannel("/planner/route"),
            "/viewer/tf": FrameTransformsChannel("/viewer/tf"),
            "/worldmodel/map": J("/worldmodel/map", schema=obj),
            "/sonar/range": J("/sonar/range", schema=obj),
            "/bumpers": J("/bumpers", schema=obj),
            "/base/estop": J("/base/estop", schema=obj),
            "/planner/progress": J("/planner/progress", schema=obj),
        }
        self._tf2 = None
        if self.s.forward_tf:
            try:
                from tf2_msgs.msg import TFMessage
                self._tf2 = TFMessage
                self.ch["/tf"] = FrameTransformsChannel("/tf")
                self.ch["/tf_static"] = FrameTransformsChannel("/tf_static")
            except ImportError:
                self.get_logger().info("tf2_msgs is not installed: /tf and /tf_static are not forwarded "
                                       "(the frames come on /viewer/tf)")

    def _start_page(self) -> None:
        from .web import StatusServer
        try:
            self.page = StatusServer(self.model, self.s.host, self.s.http_port, self.s.rate, self.s.title)
        except OSError as e:
            if not (self.s.port_fallback and self.s.http_port != 0 and _bind_error(e)):
                raise ValueError(f"cannot serve the status page on {self.s.host}:{self.s.http_port}: {e}") from None
            self.get_logger().warning(f"status page port {self.s.http_port} in use; taking a free port")
            self.page = StatusServer(self.model, self.s.host, 0, self.s.rate, self.s.title)
        self.page.start()
        self.page_url = self.page.url

    def destroy_node(self):
        try:
            self.page.close()
        except Exception:  # noqa: BLE001 - closing anyway
            pass
        try:
            self.ws.stop()
        except Exception:  # noqa: BLE001
            pass
        try:
            self._sampler.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        return super().destroy_node()

    # ------------------------------------------------------------------ inputs
    def _subscribe(self) -> None:
        from action_msgs.msg import GoalStatusArray
        from nav_msgs.msg import Path
        from geometry_msgs.msg import TransformStamped
        from visualization_msgs.msg import MarkerArray

        from mobi_interfaces.action import GoTo
        from mobi_interfaces.msg import ContactArray, EStop, SonarFeatures, SonarScan, VerticalEdgeArray, WorldModel

        be = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
        sub = self.create_subscription
        sub(EStop, "base/estop", self._on_estop, LATCHED_QOS)
        sub(WorldModel, "worldmodel/map", self._on_map, LATCHED_QOS)
        sub(MarkerArray, "worldmodel/markers", self._on_markers, LATCHED_QOS)
        sub(TransformStamped, "worldmodel/map_to_odom", self._on_m2o, LATCHED_QOS)
        sub(SonarScan, "sonar/scan", self._on_scan, LATCHED_QOS)
        sub(SonarFeatures, "sonar/features", self._on_features, LATCHED_QOS)
        sub(ContactArray, "bumpers/contacts", self._on_contacts, be)
        sub(VerticalEdgeArray, "stereo/verticals", self._on_verticals, be)
        sub(Path, "planner/route", self._on_route, LATCHED_QOS)
        sub(GoTo.Impl.FeedbackMessage, "planner/go_to/_action/feedback", self._on_feedback, be)
        status_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        sub(GoalStatusArray, "planner/go_to/_action/status", self._on_status, status_qos)
        if self._tf2 is not None:
            tfs = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            sub(self._tf2, "/tf_static", self._on_tf_static, tfs)
        self._markers: list = []
        self._scan = self._features = None
        self._tf_static: dict = {}

    def _sample_subscriptions(self) -> dict:
        from nav_msgs.msg import Odometry
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from rosgraph_msgs.msg import Clock as ClockMsg
        from sensor_msgs.msg import Range

        from mobi_interfaces.msg import BumperState
        types = {"odom": Odometry, "worldmodel/pose": PoseWithCovarianceStamped, "sonar/range": Range,
                 "bumpers": BumperState, "/clock": ClockMsg}
        if self._tf2 is not None:
            types["/tf"] = self._tf2
        out = {}
        for topic, t in types.items():
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=SAMPLED[topic], reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
            name = self.resolve_topic_name(topic)         # this node's remappings apply to the sampler too
            out[topic] = self._sampler.create_subscription(t, name, lambda _m: None, qos)
        return out

    def _on_estop(self, m) -> None:
        if len(m.bumpers) != 12:
            self.diag.reject("bad_estop", f"base/estop with {len(m.bumpers)} bumpers")
            return
        was = self.model.estop["active"]
        self.model.set_estop(m.active, m.reason, m.reason_text, list(m.bumpers), _ns(m.header.stamp))
        self._resend.add("/base/estop")
        self._resend.add("/viewer/robot")
        if m.active and not was:
            from foxglove import StatusLevel
            self.get_logger().warning(f"e-stop latched: {m.reason_text}")
            self.ws.publish_status(f"E-STOP latched: {m.reason_text}", StatusLevel.Error, id="estop")
        elif was and not m.active:
            self.ws.remove_status(["estop"])

    def _on_map(self, m) -> None:
        d = MapData(stamp_ns=_ns(m.header.stamp), frame=m.header.frame_id or self.s.map_frame)
        bad = 0
        for t in m.transforms:
            if t.parent == d.frame and t.child != d.frame:
                if not _finite(t.x, t.y, t.theta, *t.covariance):
                    bad += 1
                    continue
                d.frames.append((t.child, t.x, t.y, t.theta, list(t.covariance)))
        for p in m.points:
            g = p.position
            if not _finite(g.x, g.y, *g.covariance):
                bad += 1
                continue
            if p.frame not in ("", d.frame):
                continue                      # the world model publishes points in map
            d.points.append((p.id, g.x, g.y, list(g.covariance), p.observations))
        for o in m.objects:
            geo = list(o.geometry)
            if not _finite(*geo):
                bad += 1
                continue
            if o.kind == 2 and len(geo) >= 4:                 # KIND_WALL
                d.walls.append((o.name, *geo[:4]))
            elif o.kind == 5 and len(geo) >= 4:               # KIND_HALL
                d.halls.append((o.name, *geo[:4], float(o.values[0]) if len(o.values) else 0.0))
            elif o.kind == 3 and len(geo) >= 6:               # KIND_DOOR: centre, jamb, jamb, ...
                d.doors.append((o.name, *geo[:6], int(o.state)))
        if bad:
            self.diag.reject("non_finite_map", f"worldmodel/map: {bad} entries with non-finite numbers", bad)
        self.model.set_map(d)
        self._resend.add("/worldmodel/map")
        self._resend.add("/viewer/tf")

    def _on_markers(self, m) -> None:
        out = []
        for mk in m.markers:
            p, o = mk.pose.position, mk.pose.orientation
            out.append({"ns": mk.ns, "id": mk.id, "type": mk.type, "action": mk.action,
                        "frame": mk.header.frame_id or self.s.map_frame, "stamp_ns": _ns(mk.header.stamp),
                        "pose": (p.x, p.y, p.z, o.x, o.y, o.z, o.w), "scale": (mk.scale.x, mk.scale.y, mk.scale.z),
                        "color": (mk.color.r, mk.color.g, mk.color.b, mk.color.a),
                        "points": [(q.x, q.y, q.z) for q in mk.points], "text": mk.text})
        self._markers = out
        self._resend.add("/worldmodel/markers")

    def _on_m2o(self, m) -> None:
        t, q = m.transform.translation, m.transform.rotation
        th = quat_yaw(q.x, q.y, q.z, q.w)
        if not _finite(t.x, t.y, th):
            self.diag.reject("non_finite_map_to_odom", "worldmodel/map_to_odom")
            return
        self.model.set_map_to_odom((t.x, t.y, th))

    def _on_scan(self, m) -> None:
        self._scan = (_ns(m.header.stamp), m.header.frame_id,
                      [(r.bearing, r.range, (r.robot_pose.x, r.robot_pose.y, r.robot_pose.theta)) for r in m.readings])
        self._resend.add("/viewer/sonar_scan")

    def _on_features(self, m) -> None:
        self._features = (_ns(m.header.stamp), m.header.frame_id,
                          [(ln.start.x, ln.start.y, ln.end.x, ln.end.y) for ln in m.lines
                           if _finite(ln.start.x, ln.start.y, ln.end.x, ln.end.y)])
        self._resend.add("/viewer/sonar_features")

    def _on_contacts(self, m) -> None:
        out = []
        for c in m.contacts:
            if not _finite(c.point.x, c.point.y, c.normal, *c.point.covariance):
                self.diag.reject("non_finite_contact", "bumpers/contacts")
                continue
            out.append((c.kind, c.point.x, c.point.y, list(c.point.covariance), c.normal, list(c.bumpers)))
        self._contacts_stamp = (_ns(m.header.stamp), m.header.frame_id or self.s.base_frame)
        self.model.set_contacts(out)
        self._resend.add("/viewer/contacts")

    def _on_verticals(self, m) -> None:
        out = []
        for g in m.edges:
            cov = list(g.covariance)
            if not _finite(g.x, g.y, *cov):
                self.diag.reject("non_finite_vertical", "stereo/verticals: an edge with non-finite numbers")
                continue
            out.append((g.x, g.y, cov))
        self._verticals_stamp = (_ns(m.header.stamp), m.header.frame_id or self.s.base_frame)
        self.model.set_verticals(out)
        self._resend.add("/viewer/verticals")

    def _on_route(self, m) -> None:
        poses = []
        for ps in m.poses:
            p, o = ps.pose.position, ps.pose.orientation
            th = quat_yaw(o.x, o.y, o.z, o.w)
            if _finite(p.x, p.y, th):
                poses.append((p.x, p.y, th))
        self._route_stamp = _ns(m.header.stamp)
        self.model.set_route(poses, m.header.frame_id or self.s.map_frame)
        self._resend.update(("/viewer/route", "/planner/route"))

    def _on_feedback(self, m) -> None:
        f = m.feedback
        self.model.set_progress(level=f.level, route=list(f.route), current_leg=int(f.current_leg),
                                current_leg_name=f.current_leg_name, status="running")
        self._resend.add("/planner/progress")

    def _on_status(self, m) -> None:
        if not m.status_list:
            return
        names = {1: "accepted", 2: "running", 3: "canceling", 4: "succeeded", 5: "canceled", 6: "aborted"}
        st = m.status_list[-1]
        self.model.set_progress(status=names.get(int(st.status), "unknown"))
        self._resend.add("/planner/progress")

    def _on_tf_static(self, m) -> None:
        for t in m.transforms:
            self._tf_static[(t.header.frame_id, t.child_frame_id)] = t
        self._resend.add("/tf_static")

    # ------------------------------------------------------------------ the tick (wall clock)
    def _take(self, topic: str, limit: int):
        try:
            return list(take_queued(self._sampled[topic], limit))
        except NotImplementedError as e:
            self.diag.reject("take_unavailable", str(e))
            return []

    def _watched(self) -> bool:
        """Somebody looks: a status page is open or a Foxglove client subscribed to a channel."""
        return self.page.watched() or any(ch.has_sinks() for ch in self.ch.values())

    def _tick(self) -> None:
        self._ticks += 1
        if self._ticks % max(1, int(self.s.rate)) == 1 or self._ticks == 1:
            self._tf_pubs = self.count_publishers(self.resolve_topic_name("/tf"))
            self._tf_static_pubs = self.count_publishers(self.resolve_topic_name("/tf_static"))
            self.diag.set_value("page_clients", self.page.clients)
        if not self._watched():
            return              # nobody looks: the queues keep the latest of each stream for the first look
        m = self.model
        clk = self._take("/clock", 1)
        if clk:
            m.set_clock(_ns(clk[-1].clock))
        odom = self._take("odom", 1)
        if odom:
            o = odom[-1]
            p, q = o.pose.pose.position, o.pose.pose.orientation
            th = quat_yaw(q.x, q.y, q.z, q.w)
            C = _cov6_to_3(o.pose.covariance)
            if _finite(p.x, p.y, th) and np.all(np.isfinite(C)):
                m.set_odom(Pose2(p.x, p.y, th, C, _ns(o.header.stamp), o.header.frame_id or self.s.odom_frame))
            else:
                self.diag.reject("non_finite_odom", "odom")
        wp = self._take("worldmodel/pose", 1)
        if wp:
            w = wp[-1]
            p, q = w.pose.pose.position, w.pose.pose.orientation
            th = quat_yaw(q.x, q.y, q.z, q.w)
            C = _cov6_to_3(w.pose.covariance)
            if _finite(p.x, p.y, th) and np.all(np.isfinite(C)):
                m.set_wm_pose(Pose2(p.x, p.y, th, C, _ns(w.header.stamp), w.header.frame_id or self.s.map_frame))
            else:
                self.diag.reject("non_finite_pose", "worldmodel/pose")
        for r in self._take("sonar/range", SAMPLED["sonar/range"]):
            mt = self._sonar_re.match(r.header.frame_id)
            if not mt or int(mt.group(1)) >= len(self.shape.sonar_angles):
                self.diag.reject("unknown_sonar_frame", f"sonar/range frame_id {r.header.frame_id!r}")
                continue
            m.set_sonar(int(mt.group(1)), float(r.range), _ns(r.header.stamp))
        bumps = self._take("bumpers", SAMPLED["bumpers"])
        if bumps:
            n = len(self.shape.bumper_vertices)
            ok = [b for b in bumps if len(b.pressed) == n]
            if len(ok) < len(bumps):
                self.diag.reject("bad_bumpers", f"bumpers: arrays not of {n}", len(bumps) - len(ok))
            if ok:                          # a press within the tick shows, even when released since
                m.set_bumpers([any(b.pressed[k] for b in ok) for k in range(n)])
        tf = self._take("/tf", SAMPLED["/tf"]) if "/tf" in self._sampled else []
        self._forward(tf)

    # ------------------------------------------------------------------ Foxglove
    def _want(self, topic: str) -> bool:
        return self.ch[topic].has_sinks()

    def _forward(self, tf_msgs) -> None:
        from . import scene as S
        m = self.model
        clock = m.clock_ns
        if clock:
            self.ws.broadcast_time(clock)
        resend, self._resend = self._resend, set()
        with m.lock:
            odom, wm, m2o = m.odom, m.wm_pose, m.map_to_odom
            robot, _src = m.robot_in_map()
            rays = m.sonar_rays_base()
            bumpers = list(m.bumpers)
            estop = dict(m.estop)
            contacts, verticals = list(m.contacts), list(m.verticals)
            route, route_frame = list(m.route), m.route_frame
            progress = dict(m.progress)
            sonar = {k: v for k, v in m.sonar.items()}
        stamp = odom.stamp_ns if odom is not None else clock
        if odom is not None and self._want("/odom"):
            self.ch["/odom"].log(S.pose_in_frame(odom), log_time=stamp or None)
        if wm is not None and self._want("/worldmodel/pose"):
            self.ch["/worldmodel/pose"].log(S.pose_in_frame(wm), log_time=wm.stamp_ns or None)
        if self._want("/viewer/robot"):
            self.ch["/viewer/robot"].log(S.update(S.robot_entity(self.shape, stamp, self.s.base_frame, bumpers,
                                                                 estop["active"])))
        if robot is not None and self._want("/viewer/pose_ellipse"):
            self.ch["/viewer/pose_ellipse"].log(S.update(S.pose_ellipse_entity(robot)))
        if rays and self._want("/viewer/sonar_rays"):
            self.ch["/viewer/sonar_rays"].log(S.update(S.sonar_entity(rays, stamp, self.s.base_frame,
                                                                      self.shape.sonar_mount_height)))
        if sonar and self._want("/sonar/range"):
            self.ch["/sonar/range"].log({"frame": self.s.base_frame, "ranges": {
                f"sonar_{k}": (v[0] if math.isfinite(v[0]) else str(v[0])) for k, v in sorted(sonar.items())},
                "stamps_ns": {f"sonar_{k}": v[1] for k, v in sorted(sonar.items())}})
        if self._want("/bumpers") and (bumpers != self._last_bumpers or "/bumpers" in resend or self._stale("/bumpers")):
            self._last_bumpers = bumpers
            self.ch["/bumpers"].log({"pressed": bumpers, "pressed_indices": [k for k, b in enumerate(bumpers) if b]})
        if self._want("/base/estop") and ("/base/estop" in resend or self._stale("/base/estop", 1.0)):
            self.ch["/base/estop"].log({**estop, "reason_name": _reason(estop["reason"])})
        if self._want("/planner/progress") and ("/planner/progress" in resend or self._stale("/planner/progress")):
            self.ch["/planner/progress"].log(progress)
        if "/viewer/contacts" in resend and self._want("/viewer/contacts"):
            st, fr = getattr(self, "_contacts_stamp", (stamp, self.s.base_frame))
            self.ch["/viewer/contacts"].log(S.update(S.contacts_entity(contacts, st, fr)))
        if "/viewer/verticals" in resend and self._want("/viewer/verticals"):
            st, fr = getattr(self, "_verticals_stamp", (stamp, self.s.base_frame))
            self.ch["/viewer/verticals"].log(S.update(S.verticals_entity(verticals, st, fr)))
        if ({"/viewer/route", "/planner/route"} & resend) or self._stale("/viewer/route"):
            st = getattr(self, "_route_stamp", clock)
            if self._want("/viewer/route"):
                self.ch["/viewer/route"].log(S.update(S.route_entity(route, st, route_frame)))
            if self._want("/planner/route"):
                self.ch["/planner/route"].log(S.route_poses(route, st, route_frame))
        if self._markers and self._want("/worldmodel/markers") and ("/worldmodel/markers" in resend
                                                                    or self._stale("/worldmodel/markers")):
            self.ch["/worldmodel/markers"].log(S.markers_update(self._markers))
        if m.map_version and self._want("/worldmodel/map") and ("/worldmodel/map" in resend
                                                               or self._stale("/worldmodel/map")):
            self.ch["/worldmodel/map"].log(self.page.cache.map_json()[1])
        if self._scan and self._want("/viewer/sonar_scan") and ("/viewer/sonar_scan" in resend
                                                                or self._stale("/viewer/sonar_scan")):
            st, fr, rd = self._scan
            self.ch["/viewer/sonar_scan"].log(S.update(S.sonar_scan_entity(rd, st, fr, self.shape.sonar_mount_radius)))
        if self._features and self._want("/viewer/sonar_features") and ("/viewer/sonar_features" in resend
                                                                        or self._stale("/viewer/sonar_features")):
            st, fr, segs = self._features
            self.ch["/viewer/sonar_features"].log(S.update(S.sonar_features_entity(segs, st, fr)))
        if self._want("/viewer/tf"):
            self.ch["/viewer/tf"].log(S.frame_transforms(self._synth_tf(odom, m2o, stamp)))
        if self._tf2 is not None:
            if tf_msgs and self._want("/tf"):
                latest = {}
                for msg in tf_msgs:
                    for t in msg.transforms:
                        latest[(t.header.frame_id, t.child_frame_id)] = t
                self.ch["/tf"].log(S.frame_transforms(_fg_tf(S, t) for t in latest.values()))
            if self._tf_static and self._want("/tf_static") and ("/tf_static" in resend or self._stale("/tf_static")):
                self.ch["/tf_static"].log(S.frame_transforms(_fg_tf(S, t) for t in self._tf_static.values()))

    def _stale(self, key: str, period: float = 2.0) -> bool:
        """True every ``period`` wall seconds per key: latched content is sent again now and then,
        so a panel opened late (or a dropped message) catches up."""
        n = self._ticks
        every = max(1, int(period * self.s.rate))
        last = self._last_sent.get(key, -every)
        if n - last >= every:
            self._last_sent[key] = n
            return True
        return False

    def _synth_tf(self, odom, m2o, stamp):
        """The frames a Foxglove user needs when /tf has no publisher: map -> odom (the world model),
        odom -> base_link (the base), base_link -> sonar_k (the description), map -> F_i (the map)."""
        from . import scene as S
        out = []
        if self._tf_pubs == 0:
            if m2o is not None:
                out.append(S.frame_transform(self.s.map_frame, self.s.odom_frame, m2o[0], m2o[1], m2o[2], stamp))
            elif odom is not None:          # before the first sense map = odom (the world model's F_0)
                out.append(S.frame_transform(self.s.map_frame, self.s.odom_frame, 0.0, 0.0, 0.0, stamp))
            if odom is not None:
                out.append(S.frame_transform(self.s.odom_frame, self.s.base_frame, odom.x, odom.y, odom.theta, stamp))
        if self._tf_static_pubs == 0:
            r = self.shape.sonar_mount_radius
            for k, a in enumerate(self.shape.sonar_angles):
                out.append(S.frame_transform(self.s.base_frame, f"sonar_{k}", r * math.cos(a), r * math.sin(a), a,
                                             stamp, z=self.shape.sonar_mount_height))
        with self.model.lock:
            frames = list(self.model.map.frames)
            mframe = self.model.map.frame
        for name, x, y, th, _c in frames:
            if name != mframe:
                out.append(S.frame_transform(mframe, name, x, y, th, stamp))
        return out


def _reason(r: int) -> str:
    from .model import REASONS
    return REASONS.get(int(r), f"reason {r}")


def _fg_tf(S, t):
    tr, q = t.transform.translation, t.transform.rotation
    return S.frame_transform(t.header.frame_id, t.child_frame_id, tr.x, tr.y, 0.0, _ns(t.header.stamp), z=tr.z,
                             quat=(q.x, q.y, q.z, q.w))


def main(args=None) -> None:
    sys.exit(run_node(ViewerNode, args=args))


if __name__ == "__main__":
    main()
