"""From palanquin's messages to Foxglove's: the derived channels of a recording and the live view.

:class:`Deriver` takes decoded messages (``contract.wire.Envelope``) and logs Foxglove messages
(protobuf, the schemas of ``foxglove.messages``) or JSON on channels of one ``foxglove.Context``;
whatever sinks that context has (an MCAP file, a WebSocket server) get them. Topics:

==============================  =====================  ==========================================
topic                           schema                 from
==============================  =====================  ==========================================
``/palanquin/robots``           foxglove.SceneUpdate   PoseFrame: footprint cylinder, heading, id
``/palanquin/poses``            foxglove.PosesInFrame  PoseFrame: every seen robot's pose
``/tf``                         foxglove.FrameTransforms  PoseFrame: ``world`` -> robot id
``/palanquin/plans``            foxglove.SceneUpdate   Plan (SDMPC states) or Iterate (IDMPC)
``/palanquin/reference``        foxglove.SceneUpdate   Reference: the COM reference r_rc(k..k+H)
``/palanquin/path``             foxglove.SceneUpdate   Path: the mission's goals, the planned path
``/palanquin/map``              foxglove.SceneUpdate   Map: the obstacle polygons
``/palanquin/plate``            foxglove.SceneUpdate   PlateTruth (simulator), the plate's box
``/palanquin/contacts``         JSON                   PlateTruth: normal/friction force, contact
``/palanquin/formation``        JSON                   Reference: the formation scale s(k)
``/palanquin/telemetry``        JSON                   Telemetry: step latency, solve, counters
``/palanquin/log``              foxglove.Log           Telemetry: deadline misses, fallbacks, stops
``/palanquin/camera/<cam>``     foxglove.CompressedImage / RawImage   CameraImage
==============================  =====================  ==========================================

Every entity is in the ``world`` frame (the floor, metres, z up) and has a lifetime of zero
(until replaced by the next message of its id). Times: a message's own capture or measurement
time where it has one (pose frames, images, plate truth), else its header's send time — never
the recorder's clock. Colours and quaternions are always given in full: Foxglove's defaults
(alpha 0, quaternion (0, 0, 0, 0)) are invisible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import messages as fm

from contract.config.fleet import FleetConfig
from contract.messages import (
    CameraImage,
    ImageEncoding,
    Iterate,
    Map,
    Message,
    Path,
    Plan,
    PlateTruth,
    PoseFrame,
    Reference,
    Telemetry,
)

FRAME = "world"
PREFIX = "/palanquin"
PLATE_THICKNESS_M = 0.012  # drawn thickness of the plate when the scenario gives none
ROBOT_HEIGHT_M = 0.3  # drawn height of a robot's footprint cylinder (Robotino 3 with its beam)

# Telemetry counters that announce a fallback: (field, log level, what it means)
FALLBACKS = (
    ("deadline_misses", fm.LogLevel.Warning, "deadline miss"),
    ("candidates_used", fm.LogLevel.Warning, "fallback to the shifted previous plan (candidate)"),
    ("stale_poses", fm.LogLevel.Warning, "step skipped: stale pose"),
    ("neighbours_missing", fm.LogLevel.Error, "neighbour missing"),
    ("dropped_messages", fm.LogLevel.Info, "message dropped"),
)

JSON_SCHEMAS = {
    "formation": {
        "type": "object", "title": "palanquin.Formation",
        "properties": {"k": {"type": "integer"}, "robot": {"type": "integer"},
                       "scale": {"type": "number"}, "scale_min_horizon": {"type": "number"},
                       "com_x_m": {"type": "number"}, "com_y_m": {"type": "number"}},
        "required": ["k", "scale", "scale_min_horizon", "com_x_m", "com_y_m"],
    },
    "contacts": {
        "type": "object", "title": "palanquin.Contacts",
        "properties": {"k": {"type": "integer"}, "plate_x_m": {"type": "number"},
                       "plate_y_m": {"type": "number"}, "plate_yaw_rad": {"type": "number"},
                       "normal_force_n": {"type": "array", "items": {"type": "number"}},
                       "friction_force_n": {"type": "array", "items": {"type": "array",
                                                                        "items": {"type": "number"}}},
                       "in_contact": {"type": "array", "items": {"type": "boolean"}}},
        "required": ["k", "plate_x_m", "plate_y_m", "plate_yaw_rad", "normal_force_n", "in_contact"],
    },
    "telemetry": {
        "type": "object", "title": "palanquin.TelemetrySample",
        "properties": {"robot": {"type": "string"}, "k": {"type": "integer"},
                       "step_latency_ms": {"type": "number"}, "solve_time_ms": {"type": "number"},
                       "wait_time_ms": {"type": "number"}, "deadline_misses": {"type": "integer"},
                       "candidates_used": {"type": "integer"}, "stopped": {"type": "boolean"}},
        "required": ["robot", "k", "step_latency_ms", "solve_time_ms", "deadline_misses", "stopped"],
    },
}

_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.4, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5))


def colour(i: int, a: float = 1.0) -> fm.Color:
    """Robot i's colour (the matplotlib tab10 order), opaque unless ``a`` says otherwise."""
    r, g, b = _PALETTE[i % len(_PALETTE)] if i >= 0 else (0.2, 0.2, 0.2)
    return fm.Color(r=r, g=g, b=b, a=a)


def stamp(t_s: float) -> fm.Timestamp:
    sec = math.floor(t_s)
    return fm.Timestamp(sec=int(sec), nsec=min(int(round((t_s - sec) * 1e9)), 999_999_999))


def to_ns(t_s: float) -> int:
    """Seconds since the epoch -> integer nanoseconds (clamped at 0: MCAP times are unsigned)."""
    return max(0, int(round(t_s * 1e9)))


def yaw_quaternion(yaw: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))


def cardan_quaternion(alpha: float, beta: float, gamma: float) -> fm.Quaternion:
    """R = Rx(alpha) Ry(beta) Rz(gamma) as a unit quaternion."""
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for axis, angle in ((0, alpha), (1, beta), (2, gamma)):
        r = np.zeros(4)
        r[0], r[1 + axis] = math.cos(0.5 * angle), math.sin(0.5 * angle)
        w1, x1, y1, z1 = q
        w2, x2, y2, z2 = r
        q = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    return fm.Quaternion(x=float(q[1]), y=float(q[2]), z=float(q[3]), w=float(q[0]))


def pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=float(x), y=float(y), z=float(z)), orientation=yaw_quaternion(yaw))


def points(xy: np.ndarray, z: float = 0.0) -> list[fm.Point3]:
    return [fm.Point3(x=float(p[0]), y=float(p[1]), z=z) for p in np.asarray(xy, dtype=float)]


def step_metadata(k: int) -> list[fm.KeyValuePair]:
    """The step k an entity shows, as entity metadata (the Foxglove app lists it on hover)."""
    return [fm.KeyValuePair(key="k", value=str(int(k)))]


def message_time_s(msg: Message, send_time_s: float) -> float:
    """The time a message is about: its capture/measurement time where it has one, else the
    header's send time [s]."""
    for name in ("capture_time_s", "time_s"):
        t = getattr(msg, name, None)
        if t is not None:
            return float(t)
    return float(send_time_s)


class Deriver:
    """Logs Foxglove messages derived from palanquin messages on channels of ``context``.

    Parameters
    ----------
    fleet : FleetConfig
        Robot ids (names of entities and frames), footprint diameter, T_s and H.
    context : foxglove.Context
        Where the channels live; its sinks (MCAP writer, WebSocket server) get every message.
    plate_size_m : (float, float), optional
        The plate's size [m] for its box; default: the formation's extent plus a footprint.
    plate_thickness_m : float
        Drawn thickness of the plate [m].
    """

    def __init__(self, fleet: FleetConfig, context: foxglove.Context,
                 plate_size_m: Sequence[float] | None = None,
                 plate_thickness_m: float = PLATE_THICKNESS_M) -> None:
        self.fleet = fleet
        self.context = context
        self.ids = fleet.ids
        self.radius_m = 0.5 * fleet.robot.diameter_m
        self.ts_s = fleet.controller.ts_s
        if plate_size_m is None:
            extent = np.ptp(fleet.offsets_m, axis=0) if fleet.n > 1 else np.zeros(2)
            plate_size_m = extent + fleet.robot.diameter_m
        self.plate_size_m = (float(plate_size_m[0]), float(plate_size_m[1]))
        self.plate_thickness_m = float(plate_thickness_m)
        c = context
        self.robots = fch.SceneUpdateChannel(f"{PREFIX}/robots", context=c)
        self.poses = fch.PosesInFrameChannel(f"{PREFIX}/poses", context=c)
        self.tf = fch.FrameTransformsChannel("/tf", context=c)
        self.plans = fch.SceneUpdateChannel(f"{PREFIX}/plans", context=c)
        self.reference = fch.SceneUpdateChannel(f"{PREFIX}/reference", context=c)
        self.path = fch.SceneUpdateChannel(f"{PREFIX}/path", context=c)
        self.map = fch.SceneUpdateChannel(f"{PREFIX}/map", context=c)
        self.plate = fch.SceneUpdateChannel(f"{PREFIX}/plate", context=c)
        self.log = fch.LogChannel(f"{PREFIX}/log", context=c)
        self.json = {name: foxglove.Channel(f"{PREFIX}/{name}", schema=schema, context=c)
                     for name, schema in JSON_SCHEMAS.items()}
        self.images: dict[int, object] = {}
        self._frame: PoseFrame | None = None  # the newest pose frame (IDMPC predictions start there)
        self._counters: dict[tuple[int, str], int] = {}  # (robot, counter) -> last value
        self._stopped: dict[int, bool] = {}
        self.derived = 0  # messages logged

    def topics(self) -> list[str]:
        """The derived topics that exist now (camera channels appear with the first image)."""
        fixed = [self.robots, self.poses, self.tf, self.plans, self.reference, self.path, self.map,
                 self.plate, self.log, *self.json.values(), *self.images.values()]
        return [ch.topic() for ch in fixed]

    def name(self, robot: int) -> str:
        return self.ids[robot] if 0 <= robot < len(self.ids) else f"#{robot}"

    # -- one message -----------------------------------------------------------------------
    def on(self, msg: Message, send_time_s: float) -> None:
        """Derive what ``msg`` (sent at ``send_time_s`` by its header) shows."""
        t_s = message_time_s(msg, send_time_s)
        t_ns = to_ns(t_s)
        if isinstance(msg, PoseFrame):
            self._pose_frame(msg, t_s, t_ns)
        elif isinstance(msg, Plan):
            self._line(self.plans, f"plan/{self.name(msg.robot)}", msg.states[:, :2], colour(msg.robot), t_s,
                       t_ns, 0.02, k=msg.k)
        elif isinstance(msg, Iterate):
            self._iterate(msg, t_s, t_ns)
        elif isinstance(msg, Reference):
            self._reference(msg, t_s, t_ns)
        elif isinstance(msg, Path):
            self._path(msg, t_s, t_ns)
        elif isinstance(msg, Map):
            self._map(msg, t_s, t_ns)
        elif isinstance(msg, PlateTruth):
            self._plate(msg, t_s, t_ns)
        elif isinstance(msg, Telemetry):
            self._telemetry(msg, t_s, t_ns)
        elif isinstance(msg, CameraImage):
            self._image(msg, t_s, t_ns)

    def _pose_frame(self, f: PoseFrame, t_s: float, t_ns: int) -> None:
        self._frame = f
        ts = stamp(t_s)
        entities, poses, transforms = [], [], []
        for i in range(len(f.yaw)):
            if not f.seen[i]:
                entities.append(fm.SceneEntity(timestamp=ts, frame_id=FRAME, id=f"robot/{self.name(i)}"))
                continue
            x, y, yaw = float(f.positions[i, 0]), float(f.positions[i, 1]), float(f.yaw[i])
            p = pose(x, y, 0.5 * ROBOT_HEIGHT_M, yaw)
            entities.append(fm.SceneEntity(
                timestamp=ts, frame_id=FRAME, id=f"robot/{self.name(i)}",
                cylinders=[fm.CylinderPrimitive(
                    pose=p, size=fm.Vector3(x=2 * self.radius_m, y=2 * self.radius_m, z=ROBOT_HEIGHT_M),
                    bottom_scale=1.0, top_scale=1.0, color=colour(i, 0.8))],
                arrows=[fm.ArrowPrimitive(
                    pose=pose(x, y, ROBOT_HEIGHT_M + 0.01, yaw), shaft_length=self.radius_m,
                    shaft_diameter=0.03, head_length=0.08, head_diameter=0.08,
                    color=fm.Color(r=0.05, g=0.05, b=0.05, a=1.0))],
                texts=[fm.TextPrimitive(pose=pose(x, y, ROBOT_HEIGHT_M + 0.15), billboard=True,
                                        font_size=14.0, scale_invariant=True,
                                        color=fm.Color(r=0.0, g=0.0, b=0.0, a=1.0),
                                        text=self.name(i) if f.quality[i] >= 1.0
                                        else f"{self.name(i)} q={float(f.quality[i]):.2f}")],
            ))
            poses.append(pose(x, y, 0.0, yaw))
            transforms.append(fm.FrameTransform(
                timestamp=ts, parent_frame_id=FRAME, child_frame_id=self.name(i),
                translation=fm.Vector3(x=x, y=y, z=0.0), rotation=yaw_quaternion(yaw)))
        self.robots.log(fm.SceneUpdate(entities=entities), log_time=t_ns)
        self.poses.log(fm.PosesInFrame(timestamp=ts, frame_id=FRAME, poses=poses), log_time=t_ns)
        if transforms:
            self.tf.log(fm.FrameTransforms(transforms=transforms), log_time=t_ns)
        self.derived += 3

    def _line(self, channel, entity: str, xy: np.ndarray, color: fm.Color, t_s: float, t_ns: int,
              thickness: float, z: float = 0.02, k: int = 0) -> None:
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=pose(0.0, 0.0),
                                thickness=thickness, points=points(xy, z), color=color)
        channel.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp(t_s), frame_id=FRAME, id=entity, lines=[line], metadata=step_metadata(k))]),
            log_time=t_ns)
        self.derived += 1

    def _path(self, p: Path, t_s: float, t_ns: int) -> None:
        # The mission (robot -1, the simulator's or the lab's goal waypoints) and the navigator's
        # planned path are different entities: the mission is re-sent and must not hide the plan.
        orange = fm.Color(r=1.0, g=0.55, b=0.0, a=1.0)
        if p.robot >= 0:
            self._line(self.path, "path/planned", p.waypoints_m, orange, t_s, t_ns, 0.03, k=p.k)
            return
        ball = fm.Vector3(x=0.15, y=0.15, z=0.15)
        goals = [fm.SpherePrimitive(pose=pose(float(w[0]), float(w[1]), 0.05), size=ball, color=orange)
                 for w in p.waypoints_m]
        line = fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineStrip, pose=pose(0.0, 0.0), thickness=0.01,
                                points=points(p.waypoints_m, 0.02),
                                color=fm.Color(r=1.0, g=0.55, b=0.0, a=0.5))
        self.path.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=stamp(t_s), frame_id=FRAME, id="path/mission", spheres=goals, lines=[line],
            metadata=step_metadata(p.k))]), log_time=t_ns)
        self.derived += 1

    def _iterate(self, it: Iterate, t_s: float, t_ns: int) -> None:
        # IDMPC's model (9): x_i(t+1) = x_i(t) + T_s ū_i(t), ū_i(t+k) = ū_i(t-1) + sum_{l<=k} Δū_i(t+l) (24)
        f = self._frame
        if f is None or f.k != it.k or not 0 <= it.robot < len(f.yaw) or not f.seen[it.robot]:
            return
        v = it.v_prev + np.cumsum(it.du, axis=0)
        xy = f.positions[it.robot] + self.ts_s * np.vstack([np.zeros(2), np.cumsum(v, axis=0)])
        self._line(self.plans, f"plan/{self.name(it.robot)}", xy, colour(it.robot), t_s, t_ns, 0.02, k=it.k)

    def _reference(self, r: Reference, t_s: float, t_ns: int) -> None:
        self._line(self.reference, "com_reference", r.com_m, fm.Color(r=0.0, g=0.0, b=0.0, a=1.0), t_s, t_ns,
                   0.04, z=0.03, k=r.k)
        self.json["formation"].log({
            "k": int(r.k), "robot": int(r.robot), "scale": float(r.scale[0]),
            "scale_min_horizon": float(r.scale.min()), "com_x_m": float(r.com_m[0, 0]),
            "com_y_m": float(r.com_m[0, 1])}, log_time=t_ns)
        self.derived += 1

    def _map(self, m: Map, t_s: float, t_ns: int) -> None:
        ts = stamp(t_s)
        red = fm.Color(r=0.55, g=0.0, b=0.0, a=1.0)
        lines = [fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, pose=pose(0.0, 0.0), thickness=0.03,
                                  points=points(poly, 0.01), color=red) for poly in m.polygons]
        self.map.log(fm.SceneUpdate(entities=[fm.SceneEntity(timestamp=ts, frame_id=FRAME, id="map",
                                                             lines=lines)]), log_time=t_ns)
        self.derived += 1

    def _plate(self, p: PlateTruth, t_s: float, t_ns: int) -> None:
        x, y, z, a, b, g = (float(v) for v in p.pose)
        plate_z = z if z > 0.0 else ROBOT_HEIGHT_M + 0.5 * self.plate_thickness_m
        cube = fm.CubePrimitive(
            pose=fm.Pose(position=fm.Vector3(x=x, y=y, z=plate_z), orientation=cardan_quaternion(a, b, g)),
            size=fm.Vector3(x=self.plate_size_m[0], y=self.plate_size_m[1], z=self.plate_thickness_m),
            color=fm.Color(r=0.76, g=0.6, b=0.42, a=0.6))
        entity = fm.SceneEntity(timestamp=stamp(t_s), frame_id=FRAME, id="plate", cubes=[cube])
        self.plate.log(fm.SceneUpdate(entities=[entity]), log_time=t_ns)
        self.json["contacts"].log({
            "k": int(p.k), "plate_x_m": x, "plate_y_m": y, "plate_yaw_rad": g,
            "normal_force_n": [float(v) for v in p.normal_force_n],
            "friction_force_n": [[float(v) for v in row] for row in p.friction_force_n],
            "in_contact": [bool(v) for v in p.in_contact]}, log_time=t_ns)
        self.derived += 2

    def _telemetry(self, m: Telemetry, t_s: float, t_ns: int) -> None:
        name = self.name(m.robot) if m.robot >= 0 else "service"
        self.json["telemetry"].log({
            "robot": name, "k": int(m.k), "step_latency_ms": 1e3 * m.step_latency_s,
            "solve_time_ms": 1e3 * m.solve_time_s, "wait_time_ms": 1e3 * m.wait_time_s,
            "deadline_misses": int(m.deadline_misses), "candidates_used": int(m.candidates_used),
            "stopped": bool(m.stopped)}, log_time=t_ns)
        self.derived += 1
        ts = stamp(t_s)
        for field, level, what in FALLBACKS:
            value = int(getattr(m, field))
            last = self._counters.get((m.robot, field), 0)
            self._counters[(m.robot, field)] = value
            if value > last:
                self.log.log(fm.Log(timestamp=ts, level=level, name=name, file="telemetry", line=int(m.k),
                                    message=f"{name} k={m.k}: {what} x{value - last} (total {value})"),
                             log_time=t_ns)
                self.derived += 1
        if m.stopped != self._stopped.get(m.robot, False):
            self._stopped[m.robot] = m.stopped
            what = "held at zero velocity" if m.stopped else "moving again"
            level = fm.LogLevel.Error if m.stopped else fm.LogLevel.Info
            self.log.log(fm.Log(timestamp=ts, level=level, name=name, file="telemetry", line=int(m.k),
                                message=f"{name} k={m.k}: {what}"), log_time=t_ns)
            self.derived += 1

    def _image(self, img: CameraImage, t_s: float, t_ns: int) -> None:
        ch = self.images.get(img.camera)
        jpeg = img.encoding == ImageEncoding.JPEG
        if ch is None:
            topic = f"{PREFIX}/camera/cam{img.camera}"
            ch = (fch.CompressedImageChannel(topic, context=self.context) if jpeg
                  else fch.RawImageChannel(topic, context=self.context))
            self.images[img.camera] = ch
        frame_id = f"camera{img.camera}"
        if jpeg:
            ch.log(fm.CompressedImage(timestamp=stamp(t_s), frame_id=frame_id, data=bytes(img.data),
                                      format="jpeg"), log_time=t_ns)
        else:
            mono = img.encoding == ImageEncoding.GRAY8
            ch.log(fm.RawImage(timestamp=stamp(t_s), frame_id=frame_id, width=img.width, height=img.height,
                               encoding="mono8" if mono else "bgr8", step=img.width * (1 if mono else 3),
                               data=bytes(img.data)), log_time=t_ns)
        self.derived += 1
