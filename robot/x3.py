"""The Yahboom ROSMASTER X3 velocity interface: safe commands, mecanum kinematics, the board's serial frames.

A planner outputs a world-frame velocity (vx, vy); the robot needs a body-frame command the base can follow.
:class:`VelocityInterface` turns one into the other and makes it safe by construction:

1. world -> body frame with the robot's yaw (REP-103: x forward, y left, yaw counter-clockwise);
2. NaN or infinity anywhere means *stop* (and is logged);
3. per-axis limits applied by scaling the whole command down (its direction is kept);
4. acceleration limits per axis, then first-order smoothing, then a deadband;
5. a watchdog: no new command within ``watchdog_timeout`` and the output is zero.

The board protocol (reconstructed from Yahboom's driver, which is proprietary and not used here): host to
board ``FF FC LEN FUNC payload CHK`` with ``CHK = (sum of the earlier bytes + 5) & 0xFF``; the motion
command is FUNC 0x12 with the car type and little-endian int16 vx, vy (mm/s) and wz (mrad/s). Board to
host ``FF FB LEN TYPE data CHK`` with ``CHK = (LEN + TYPE + sum(data)) & 0xFF``; :class:`ReportDecoder`
parses those (speed, IMU attitude, encoders, battery), rejects bad checksums and resynchronises on garbage.

Mecanum wheel order and signs (REP-103, ``L`` = wheel_base / 2, ``W`` = track / 2, ``r`` = wheel radius):
``FL = (vx - vy - (L+W) wz) / r``, ``FR = (vx + vy + (L+W) wz) / r``, ``BL = (vx + vy - (L+W) wz) / r``,
``BR = (vx - vy + (L+W) wz) / r`` (rad/s, positive = rolling the robot forward).
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

HEADER, DEVICE_ID, REPORT_ID = 0xFF, 0xFC, 0xFB
FUNC_MOTION = 0x12
CAR_TYPE_X3 = 0x01
REPORT_SPEED, REPORT_IMU_RAW, REPORT_ATTITUDE, REPORT_ENCODERS = 0x0A, 0x0B, 0x0C, 0x0D
MAX_REPORT_LENGTH = 40
"""Longest LEN a report may have (the board's are at most 18): a larger one is garbage, not a frame."""


class X3ConfigError(ValueError):
    """A robot-interface setting is invalid; the message names it."""


@dataclass(frozen=True)
class X3Limits:
    """What the base is allowed to do (SI units). The X3's own limits are 1.0 m/s in x and y and 5 rad/s
    yaw; the defaults here are more conservative."""

    vx: float = 0.6
    """|vx| limit (m/s), body frame, forward."""
    vy: float = 0.6
    """|vy| limit (m/s), body frame, left."""
    wz: float = 2.0
    """|yaw rate| limit (rad/s)."""
    ax: float = 1.0
    """|dvx/dt| limit (m/s^2)."""
    ay: float = 1.0
    """|dvy/dt| limit (m/s^2)."""
    awz: float = 4.0
    """|d wz / dt| limit (rad/s^2)."""
    smoothing: float = 0.1
    """Time constant (s) of the first-order smoothing; 0 disables it."""
    deadband: float = 0.01
    """Commands smaller than this (m/s, and rad/s for yaw) are sent as zero (the motors would only hum)."""
    watchdog_timeout: float = 0.5
    """Seconds without a new command after which the base is stopped."""

    def __post_init__(self) -> None:
        for name in ("vx", "vy", "wz", "ax", "ay", "awz", "watchdog_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 < value < math.inf):
                raise X3ConfigError(f"x3.{name} must be a finite number > 0, got {value!r}")
        for name in ("smoothing", "deadband"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0 <= value < math.inf):
                raise X3ConfigError(f"x3.{name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def hardware(cls) -> X3Limits:
        """The X3's documented maxima (1.0, 1.0 m/s, 5 rad/s) with the same acceleration limits."""
        return cls(vx=1.0, vy=1.0, wz=5.0)


@dataclass(frozen=True)
class Geometry:
    """Mecanum geometry of the X3 (m)."""

    wheel_base: float = 0.16
    """Front to rear axle."""
    track: float = 0.169
    """Left to right wheel centres."""
    wheel_radius: float = 0.0325

    @property
    def lever(self) -> float:
        """(L + W): half wheel base plus half track."""
        return 0.5 * (self.wheel_base + self.track)


def wheel_speeds(vx: float, vy: float, wz: float, geometry: Geometry = Geometry()) -> np.ndarray:
    """Inverse kinematics: body twist -> wheel angular speeds (FL, FR, BL, BR) in rad/s."""
    k, r = geometry.lever, geometry.wheel_radius
    return np.array([vx - vy - k * wz, vx + vy + k * wz, vx + vy - k * wz, vx - vy + k * wz]) / r


def body_twist(wheels: np.ndarray, geometry: Geometry = Geometry()) -> tuple[float, float, float]:
    """Forward kinematics (the least-squares inverse of :func:`wheel_speeds`): (vx, vy, wz)."""
    fl, fr, bl, br = np.asarray(wheels, dtype=float) * geometry.wheel_radius
    vx = (fl + fr + bl + br) / 4.0
    vy = (-fl + fr + bl - br) / 4.0
    wz = (-fl + fr - bl + br) / (4.0 * geometry.lever)
    return float(vx), float(vy), float(wz)


def world_to_body(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    """A world-frame velocity in the body frame of a robot heading ``yaw`` (rad, counter-clockwise)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


# ------------------------------------------------------------------------------------------ safety
@dataclass
class BodyCommand:
    """What goes to the base: body-frame velocity (m/s) and yaw rate (rad/s)."""

    vx: float = 0.0
    vy: float = 0.0
    wz: float = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return self.vx, self.vy, self.wz


def scale_into_limits(vx: float, vy: float, wz: float, limits: X3Limits) -> tuple[float, float, float]:
    """The command scaled down as a whole (direction kept) until every axis is within its limit."""
    worst = max(abs(vx) / limits.vx, abs(vy) / limits.vy, abs(wz) / limits.wz, 1.0)
    return vx / worst, vy / worst, wz / worst


@dataclass
class VelocityInterface:
    """World-frame planner commands in, safe body-frame base commands out (module docstring)."""

    limits: X3Limits = field(default_factory=X3Limits)
    last: BodyCommand = field(default_factory=BodyCommand)
    """The last command sent (after every stage)."""

    def __post_init__(self) -> None:
        self._last_time: float | None = None
        self._command_time: float | None = None
        self._target = BodyCommand()
        self.rejected = 0
        """Commands that held NaN or infinity (each one stopped the robot)."""

    def command(self, vx: float, vy: float, yaw: float, now: float, wz: float = 0.0) -> BodyCommand:
        """A new planner command (world frame, m/s; ``wz`` rad/s) at time ``now`` (s); returns what to send."""
        values = (vx, vy, yaw, wz)
        if not all(isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) for v in values):
            self.rejected += 1
            log.warning("non-finite command (vx=%r, vy=%r, yaw=%r, wz=%r): stopping", vx, vy, yaw, wz)
            self._target = BodyCommand()
        else:
            bx, by = world_to_body(float(vx), float(vy), float(yaw))
            self._target = BodyCommand(*scale_into_limits(bx, by, float(wz), self.limits))
        self._command_time = now
        return self._output(now)

    def tick(self, now: float) -> BodyCommand:
        """Called at the control rate between commands: applies the watchdog and the rate limits."""
        if self._command_time is None or now - self._command_time > self.limits.watchdog_timeout:
            self._target = BodyCommand()
        return self._output(now)

    def stop(self) -> BodyCommand:
        """Zero at once (no rate limit): for shutdown and errors."""
        self._target, self.last = BodyCommand(), BodyCommand()
        return self.last

    def _output(self, now: float) -> BodyCommand:
        lim = self.limits
        dt = 0.0 if self._last_time is None else max(0.0, now - self._last_time)
        self._last_time = now
        previous = self.last.as_tuple()
        target = self._target.as_tuple()
        out = []
        for prev, goal, accel in zip(previous, target, (lim.ax, lim.ay, lim.awz)):
            step = max(-accel * dt, min(accel * dt, goal - prev))  # acceleration limit
            value = prev + step
            if lim.smoothing > 0 and dt > 0:  # first-order lag towards the rate-limited value
                value = prev + (value - prev) * (1.0 - math.exp(-dt / lim.smoothing))
            out.append(value)
        if all(abs(v) < lim.deadband for v in out):
            out = [0.0, 0.0, 0.0]
        self.last = BodyCommand(*out)
        return self.last


# ------------------------------------------------------------------------------------------ frames
def checksum(frame: bytes) -> int:
    """Host-to-board checksum of the bytes before it."""
    return (sum(frame) + 5) & 0xFF


def motion_frame(vx: float, vy: float, wz: float, car_type: int = CAR_TYPE_X3) -> bytes:
    """The board's motion command: vx, vy in m/s, wz in rad/s, sent as int16 mm/s and mrad/s.

    >>> motion_frame(0.5, 0.0, 0.0).hex(" ")
    'ff fc 0a 12 01 f4 01 00 00 00 00 12'
    """
    values = []
    for name, v in (("vx", vx), ("vy", vy), ("wz", wz)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v!r}")
        scaled = int(round(v * 1000.0))
        if not -32768 <= scaled <= 32767:
            raise ValueError(f"{name} = {v!r} does not fit the board's int16 of 1/1000 units")
        values.append(scaled)
    body = bytes([HEADER, DEVICE_ID, 0x0A, FUNC_MOTION, car_type & 0xFF]) + struct.pack("<hhh", *values)
    return body + bytes([checksum(body)])


STOP_FRAME = motion_frame(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Report:
    """One decoded board report."""

    kind: str
    """``"speed"``, ``"attitude"``, ``"imu"``, ``"encoders"`` or ``"unknown"``."""
    values: dict


class ReportDecoder:
    """Incremental parser of the board's reports: feed it bytes as they arrive, get complete reports back.

    Bytes that do not start a valid frame are skipped one at a time (resynchronisation); a frame whose
    checksum is wrong is dropped and counted in ``bad_checksums``."""

    def __init__(self) -> None:
        self.buffer = bytearray()
        self.bad_checksums = 0
        self.skipped = 0

    def feed(self, data: bytes) -> list[Report]:
        self.buffer.extend(data)
        reports = []
        buf = self.buffer
        while True:
            start = buf.find(bytes([HEADER, REPORT_ID]))
            if start < 0:
                self.skipped += max(0, len(buf) - 1)
                del buf[: max(0, len(buf) - 1)]  # keep a trailing 0xFF that may start a frame
                return reports
            if start:
                self.skipped += start
                del buf[:start]
            if len(buf) < 4:
                return reports
            length = buf[2]
            end = 2 + length + 1  # LEN counts TYPE through the checksum, from byte 3
            if not 2 <= length <= MAX_REPORT_LENGTH:
                self.skipped += 1
                del buf[0]
                continue
            if len(buf) < end:
                return reports
            frame = bytes(buf[:end])
            kind, data, chk = frame[3], frame[4:-1], frame[-1]
            if (length + kind + sum(data)) & 0xFF != chk:
                self.bad_checksums += 1
                del buf[0]  # resynchronise on the next header
                continue
            del buf[:end]
            reports.append(_decode(kind, data))


def _decode(kind: int, data: bytes) -> Report:
    if kind == REPORT_SPEED and len(data) >= 7:
        vx, vy, wz = struct.unpack_from("<hhh", data)
        return Report("speed", {"vx": vx / 1000.0, "vy": vy / 1000.0, "wz": wz / 1000.0, "battery": data[6] / 10.0})
    if kind == REPORT_ATTITUDE and len(data) >= 6:
        roll, pitch, yaw = struct.unpack_from("<hhh", data)
        return Report("attitude", {"roll": roll / 10000.0, "pitch": pitch / 10000.0, "yaw": yaw / 10000.0})
    if kind == REPORT_IMU_RAW and len(data) >= 12:
        gx, gy, gz, ax, ay, az = struct.unpack_from("<hhhhhh", data)
        return Report("imu", {"gyro": (gx, gy, gz), "accel": (ax, ay, az)})
    if kind == REPORT_ENCODERS and len(data) >= 16:
        return Report("encoders", {"counts": struct.unpack_from("<iiii", data)})
    return Report("unknown", {"type": kind, "data": data.hex()})


def report_frame(kind: int, data: bytes) -> bytes:
    """A board-to-host frame (what the board sends; for tests and simulators)."""
    length = len(data) + 2
    return bytes([HEADER, REPORT_ID, length, kind]) + data + bytes([(length + kind + sum(data)) & 0xFF])


def speed_report(vx: float, vy: float, wz: float, battery: float) -> bytes:
    """The board's speed report (type 0x0A)."""
    data = struct.pack("<hhh", int(round(vx * 1000)), int(round(vy * 1000)), int(round(wz * 1000)))
    return report_frame(REPORT_SPEED, data + bytes([int(round(battery * 10)) & 0xFF]))
