"""Recordings of detections and odometry: the JSONL format, ROS 2 bags, and recordings made in the simulator.

JSONL (one object per line, the first a header):

    {"format": "crowdnav-recording", "version": 1, "frame": "odom", "dt": 0.25, "goal": [x, y], "source": "..."}
    {"t": 0.0, "odom": {"x": 0.0, "y": 0.0, "yaw": 1.57, "vx": 0.0, "vy": 0.0},
     "detections": [[x, y], ...], "radii": [r, ...], "truth": [[id, x, y], ...]}

``radii`` and ``truth`` (ground-truth people, for scoring a tracker) are optional. Positions are metres in
the odometry frame, times in seconds.

ROS 2 bags are read with ``rosbags`` (pure Python, no ROS install): ``nav_msgs/msg/Odometry`` on the
odometry topic and ``geometry_msgs/msg/PoseArray`` (one pose per detected person, odometry frame) on the
detections topic; each detections message makes one frame with the latest odometry.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common import atomic_output

from .loop import Odometry

FORMAT, VERSION = "crowdnav-recording", 1
SHIPPED_RECORDING = Path(__file__).with_name("recordings") / "sim_default.jsonl"
"""A simulated recording in the package (scenario default, seed 0, episode 0; see its header)."""


class RecordingError(ValueError):
    """A recording cannot be read; the message says where."""


@dataclass
class Frame:
    t: float
    odom: Odometry
    detections: np.ndarray
    radii: np.ndarray | None = None
    truth: np.ndarray | None = None
    """(n, 3): id, x, y of every person really there (optional)."""


@dataclass
class Recording:
    header: dict
    frames: list[Frame] = field(default_factory=list)

    @property
    def goal(self) -> tuple[float, float] | None:
        goal = self.header.get("goal")
        return None if goal is None else (float(goal[0]), float(goal[1]))


def write_jsonl(recording: Recording, path: str | Path) -> None:
    lines = [json.dumps({"format": FORMAT, "version": VERSION, **recording.header})]
    for f in recording.frames:
        odom = {k: round(float(getattr(f.odom, k)), 6) for k in ("x", "y", "yaw", "vx", "vy")}
        row = {"t": round(f.t, 6), "odom": odom, "detections": np.round(f.detections, 4).tolist()}
        if f.radii is not None:
            row["radii"] = np.round(f.radii, 4).tolist()
        if f.truth is not None:
            row["truth"] = [[int(i), round(float(x), 4), round(float(y), 4)] for i, x, y in f.truth]
        lines.append(json.dumps(row))
    with atomic_output(path) as tmp:
        Path(tmp).write_text("\n".join(lines) + "\n")


def read_jsonl(path: str | Path) -> Recording:
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"recording {str(path)!r} does not exist")
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    try:
        header = json.loads(lines[0]) if lines else {}
    except json.JSONDecodeError as err:
        raise RecordingError(f"{path}: line 1 is not JSON ({err.msg})") from None
    if header.get("format") != FORMAT:
        raise RecordingError(f"{path}: line 1 must be a {FORMAT!r} header, got {lines[0][:80] if lines else ''!r}")
    frames = []
    for number, line in enumerate(lines[1:], start=2):
        try:
            row = json.loads(line)
            odom = Odometry(**{k: float(v) for k, v in row["odom"].items()})
            detections = np.asarray(row.get("detections", []), dtype=float).reshape(-1, 2)
            radii = np.asarray(row["radii"], dtype=float) if "radii" in row else None
            truth = np.asarray(row["truth"], dtype=float).reshape(-1, 3) if "truth" in row else None
            frames.append(Frame(float(row["t"]), odom, detections, radii, truth))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise RecordingError(f"{path}: line {number} is not a frame ({type(err).__name__}: {err})") from None
    return Recording({k: v for k, v in header.items() if k not in ("format", "version")}, frames)


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def read_bag(path: str | Path, odom_topic: str = "/odom", detections_topic: str = "/detections") -> Recording:
    """A ROS 2 bag (directory or .mcap/.db3) as a :class:`Recording` (module docstring)."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise RecordingError(f"bag {str(path)!r} does not exist")
    frames, odom = [], None
    with AnyReader([path]) as reader:
        topics = {c.topic for c in reader.connections}
        missing = [t for t in (odom_topic, detections_topic) if t not in topics]
        if missing:
            raise RecordingError(
                f"bag {str(path)!r} has no topic {', '.join(missing)} (topics: {', '.join(sorted(topics))})"
            )
        wanted = [c for c in reader.connections if c.topic in (odom_topic, detections_topic)]
        for connection, stamp, raw in reader.messages(connections=wanted):
            msg = reader.deserialize(raw, connection.msgtype)
            if connection.topic == odom_topic:
                p, q, v = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist.linear
                yaw = _yaw(q)
                # Odometry's twist is in the body frame (child_frame_id); the planner wants it in odom
                vx, vy = math.cos(yaw) * v.x - math.sin(yaw) * v.y, math.sin(yaw) * v.x + math.cos(yaw) * v.y
                odom = Odometry(p.x, p.y, yaw, vx, vy)
            elif odom is not None:
                detections = np.array([[pose.position.x, pose.position.y] for pose in msg.poses]).reshape(-1, 2)
                frames.append(Frame(stamp * 1e-9, odom, detections))
    if not frames:
        raise RecordingError(f"bag {str(path)!r} holds no detections after its first odometry message")
    t0 = frames[0].t
    for f in frames:
        f.t -= t0
    return Recording({"frame": "odom", "source": f"bag {path.name}"}, frames)


def read_recording(path: str | Path, **bag_topics) -> Recording:
    """A JSONL recording, or a ROS 2 bag (a directory, ``.mcap`` or ``.db3``)."""
    path = Path(path)
    if path.suffix == ".jsonl":
        return read_jsonl(path)
    if path.is_dir() or path.suffix in (".mcap", ".db3"):
        return read_bag(path, **bag_topics)
    raise RecordingError(f"{str(path)!r}: expected a .jsonl recording or a ROS 2 bag (directory, .mcap, .db3)")


def iterate(recording: Recording) -> Iterator[Frame]:
    yield from recording.frames


def write_bag(
    recording: Recording, path: str | Path, odom_topic: str = "/odom", detections_topic: str = "/detections"
) -> None:
    """A recording as a ROS 2 bag (sqlite3): what :func:`read_bag` reads, and what a robot would have logged.
    The odometry twist goes in the body frame, as ``nav_msgs/Odometry`` puts it (radii and truth are not
    part of these messages)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]
    Pose, Point = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"]
    Quaternion = T["geometry_msgs/msg/Quaternion"]
    Twist, Vector3 = T["geometry_msgs/msg/Twist"], T["geometry_msgs/msg/Vector3"]
    Odom, PoseArray = T["nav_msgs/msg/Odometry"], T["geometry_msgs/msg/PoseArray"]
    PoseCov, TwistCov = T["geometry_msgs/msg/PoseWithCovariance"], T["geometry_msgs/msg/TwistWithCovariance"]
    covariance = np.zeros(36)

    def header(ns: int) -> object:
        return Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="odom")

    with Writer(Path(path), version=8) as writer:
        odom_conn = writer.add_connection(odom_topic, Odom.__msgtype__, typestore=store)
        det_conn = writer.add_connection(detections_topic, PoseArray.__msgtype__, typestore=store)
        for f in recording.frames:
            ns = int(round(f.t * 1e9)) + 1_000_000_000
            o = f.odom
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            body = Vector3(x=c * o.vx + s * o.vy, y=-s * o.vx + c * o.vy, z=0.0)
            msg = Odom(
                header=header(ns),
                child_frame_id="base_link",
                pose=PoseCov(
                    pose=Pose(
                        position=Point(x=o.x, y=o.y, z=0.0),
                        orientation=Quaternion(x=0.0, y=0.0, z=math.sin(o.yaw / 2), w=math.cos(o.yaw / 2)),
                    ),
                    covariance=covariance,
                ),
                twist=TwistCov(twist=Twist(linear=body, angular=Vector3(x=0.0, y=0.0, z=0.0)), covariance=covariance),
            )
            writer.write(odom_conn, ns, store.serialize_cdr(msg, Odom.__msgtype__))
            poses = [
                Pose(position=Point(x=float(x), y=float(y), z=0.0), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
                for x, y in f.detections
            ]
            writer.write(
                det_conn,
                ns + 1,
                store.serialize_cdr(PoseArray(header=header(ns + 1), poses=poses), PoseArray.__msgtype__),
            )
