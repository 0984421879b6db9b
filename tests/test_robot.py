"""The X3 interface (frames, decoder, limits, watchdog, frames of reference, kinematics, serial over a real
pseudo-terminal), the tracker against ground truth, and the deploy loop on JSONL and ROS 2 bag replays."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from robot.tracker import Tracker, TrackerConfig
from robot.x3 import (
    STOP_FRAME,
    ReportDecoder,
    VelocityInterface,
    X3Limits,
    body_twist,
    motion_frame,
    report_frame,
    scale_into_limits,
    speed_report,
    wheel_speeds,
    world_to_body,
)


# ------------------------------------------------------------------ frames
@pytest.mark.parametrize(
    "command, frame",
    [
        ((0.5, 0.0, 0.0), "ff fc 0a 12 01 f4 01 00 00 00 00 12"),
        ((0.0, 0.0, 0.0), "ff fc 0a 12 01 00 00 00 00 00 00 1d"),
        ((-0.2, 0.1, 1.0), "ff fc 0a 12 01 38 ff 64 00 e8 03 a3"),
    ],
)
def test_motion_frames_byte_for_byte(command, frame):
    assert motion_frame(*command).hex(" ") == frame


def test_motion_frame_rejects_what_the_board_cannot_carry():
    with pytest.raises(ValueError, match="vx must be finite"):
        motion_frame(float("nan"), 0.0, 0.0)
    with pytest.raises(ValueError, match="int16"):
        motion_frame(0.0, 40.0, 0.0)


def test_decoder_rejects_bad_checksums_and_resynchronises_on_garbage():
    good = speed_report(0.25, -0.1, 0.5, 12.3)
    bad = bytearray(speed_report(1.0, 0.0, 0.0, 11.0))
    bad[-1] ^= 0xFF
    stream = b"\x00\x13\xff\x42" + good + bytes(bad) + b"\xff\xfb" + good
    decoder = ReportDecoder()
    reports = []
    for i in range(0, len(stream), 5):  # bytes arrive in pieces
        reports += decoder.feed(stream[i : i + 5])
    assert [r.kind for r in reports] == ["speed", "speed"]
    assert reports[0].values == pytest.approx({"vx": 0.25, "vy": -0.1, "wz": 0.5, "battery": 12.3})
    assert decoder.bad_checksums == 1 and decoder.skipped >= 4
    # a corrupted length that reaches into the next frame: only the header byte is given up, the next frame
    # is still found
    long = bytearray(speed_report(0.3, 0.0, 0.0, 12.0))
    long[2] = 14
    recovered = ReportDecoder().feed(bytes(long) + good)
    assert [r.values["vx"] for r in recovered] == [pytest.approx(0.25)]
    attitude = ReportDecoder().feed(report_frame(0x0C, (1000).to_bytes(2, "little", signed=True) * 3))
    assert attitude[0].kind == "attitude" and attitude[0].values["yaw"] == pytest.approx(0.1)


# ------------------------------------------------------------------ safety
def test_limits_scale_the_whole_command_keeping_its_direction():
    limits = X3Limits(vx=0.6, vy=0.4, wz=2.0)
    vx, vy, wz = scale_into_limits(1.2, 0.4, 1.0, limits)
    assert (vx, vy, wz) == pytest.approx((0.6, 0.2, 0.5))  # vx binds: everything halved
    assert scale_into_limits(0.3, -0.2, 0.0, limits) == (0.3, -0.2, 0.0)  # inside: untouched


def test_interface_converts_to_the_body_frame_and_limits_acceleration():
    iface = VelocityInterface(X3Limits(vx=1.0, vy=1.0, ax=1.0, ay=1.0, smoothing=0.0, deadband=0.0))
    iface.command(0.0, 0.0, math.pi / 2, now=0.0)
    out = iface.command(0.0, 0.8, math.pi / 2, now=0.1)  # world +y, robot facing +y: straight ahead
    assert out.vx == pytest.approx(0.1) and out.vy == pytest.approx(0.0, abs=1e-12)  # 1 m/s^2 for 0.1 s
    for k in range(2, 12):
        out = iface.command(0.0, 0.8, math.pi / 2, now=0.1 * k)
    assert out.vx == pytest.approx(0.8)
    assert world_to_body(1.0, 0.0, math.pi / 2) == pytest.approx((0.0, -1.0))


def test_non_finite_commands_stop_the_robot_and_are_counted(caplog):
    iface = VelocityInterface(X3Limits(smoothing=0.0, deadband=0.0, ax=100.0, ay=100.0))
    iface.command(0.5, 0.0, 0.0, now=0.0)
    iface.command(0.5, 0.0, 0.0, now=0.1)
    with caplog.at_level("WARNING"):
        out = iface.command(float("nan"), 0.0, 0.0, now=0.2)
    assert out.as_tuple() == (0.0, 0.0, 0.0) and iface.rejected == 1 and "non-finite" in caplog.text
    assert iface.command(0.1, float("inf"), 0.0, now=0.3).as_tuple() == (0.0, 0.0, 0.0)


def test_watchdog_stops_the_base_when_commands_stop():
    iface = VelocityInterface(X3Limits(watchdog_timeout=0.5, smoothing=0.0, ax=100.0, ay=100.0))
    iface.command(0.5, 0.0, 0.0, now=0.0)
    iface.command(0.5, 0.0, 0.0, now=0.05)
    assert iface.tick(0.4).vx == pytest.approx(0.5)  # within the timeout: keeps going
    assert iface.tick(0.6).as_tuple() == (0.0, 0.0, 0.0)  # silent for 0.55 s: stopped
    assert VelocityInterface().tick(0.0).as_tuple() == (0.0, 0.0, 0.0)  # never commanded: stays still


def test_mecanum_kinematics_round_trip_and_signs():
    rng = np.random.default_rng(0)
    for _ in range(20):
        twist = rng.uniform(-1, 1, 3)
        assert body_twist(wheel_speeds(*twist)) == pytest.approx(tuple(twist))
    forward = wheel_speeds(0.5, 0.0, 0.0)
    np.testing.assert_allclose(forward, 0.5 / 0.0325)  # all four wheels alike
    left = wheel_speeds(0.0, 0.5, 0.0)
    assert left[0] < 0 < left[1] and left[2] > 0 > left[3]  # FL, BR backwards; FR, BL forwards
    turn = wheel_speeds(0.0, 0.0, 1.0)
    assert turn[0] < 0 < turn[1] and turn[2] < 0 < turn[3]  # left side back, right side forward


# ------------------------------------------------------------------ serial over a pseudo-terminal
def test_serial_transport_over_a_real_pty_and_a_vanished_port():
    import termios
    import tty

    from robot.transport import SerialTransport, TransportError

    master, slave = os.openpty()
    tty.setraw(slave)
    termios.tcsetattr(slave, termios.TCSANOW, termios.tcgetattr(slave))
    link = SerialTransport(os.ttyname(slave), reconnect_tries=1, reconnect_wait=0.01)
    link.send(0.5, 0.0, 0.0)
    assert os.read(master, 64) == motion_frame(0.5, 0.0, 0.0)
    os.write(master, speed_report(0.5, 0.0, 0.0, 12.0))
    import time

    time.sleep(0.05)
    reports = link.read_reports()
    assert reports and reports[0].values["vx"] == pytest.approx(0.5)
    link.close()
    assert os.read(master, 64).endswith(STOP_FRAME)  # closing sends a stop first
    os.close(master)
    os.close(slave)
    with pytest.raises(TransportError, match="/dev/no-such-x3"):
        SerialTransport("/dev/no-such-x3")


# ------------------------------------------------------------------ tracker against ground truth
def mota(recording, config=TrackerConfig(), gate=0.5):
    """CLEAR-MOT counts of the tracker's confirmed tracks against the recording's truth."""
    tracker = Tracker(config)
    misses = false_pos = switches = total = 0
    last = {}
    for frame in recording.frames:
        tracks = tracker.update(frame.detections, frame.t)
        truth = frame.truth
        total += len(truth)
        if not len(tracks) or not len(truth):
            misses += len(truth)
            false_pos += len(tracks)
            continue
        cost = np.linalg.norm(np.array([t.position for t in tracks])[:, None] - truth[None, :, 1:], axis=-1)
        rows, cols = linear_sum_assignment(cost)
        pairs = [(r, c) for r, c in zip(rows, cols) if cost[r, c] <= gate]
        misses += len(truth) - len(pairs)
        false_pos += len(tracks) - len(pairs)
        for r, c in pairs:
            person = int(truth[c, 0])
            if person in last and last[person] != tracks[r].id:
                switches += 1
            last[person] = tracks[r].id
    return 1 - (misses + false_pos + switches) / total, misses, false_pos, switches, total


def test_tracker_follows_people_through_noise_and_dropouts():
    from harness.deploy import record_from_simulator

    recording = record_from_simulator("default", seed=3, episode=1, noise=0.05, dropout=0.15, method="orca")
    score, misses, false_pos, switches, total = mota(recording)
    assert total > 300
    assert score > 0.8, (score, misses, false_pos, switches)
    assert switches <= 0.02 * total
    clean = record_from_simulator("default", seed=3, episode=1, noise=0.0, dropout=0.0, method="orca")
    assert mota(clean)[0] > score  # noise and dropouts cost something, and the count sees it


# ------------------------------------------------------------------ the deploy loop
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    from harness.deploy import record_from_simulator
    from robot.recording import write_jsonl

    path = tmp_path_factory.mktemp("rec") / "sim.jsonl"
    recording = record_from_simulator("default", seed=0, episode=2, noise=0.03, dropout=0.1)
    recording.frames = recording.frames[:40]
    for f in recording.frames:
        f.radii = None  # a bag carries no radii: keep the two replays comparable
    write_jsonl(recording, path)
    return path


def test_jsonl_replay_writes_commands_timing_and_plots(recorded, tmp_path):
    from harness.deploy import main
    from robot.recording import read_jsonl

    out = tmp_path / "out"
    assert main(["--planner", "mpc", "orca", "--replay", str(recorded), "--out", str(out)]) == 0
    commands = [json.loads(line) for line in (out / "commands_mpc.jsonl").read_text().splitlines()]
    assert len(commands) == len(read_jsonl(recorded).frames) >= 20
    limits = X3Limits()
    for c in commands:
        assert abs(c["vx"]) <= limits.vx + 1e-9 and abs(c["vy"]) <= limits.vy + 1e-9
        assert bytes.fromhex(c["frame"]) == motion_frame(c["vx"], c["vy"], c["wz"])
    timing = json.loads((out / "timing.json").read_text())
    assert set(timing["mpc"]) >= {"tracker", "predictor", "dtaci", "planner", "interface", "cycle", "headroom_p95"}
    assert timing["mpc"]["predictor"]["mean_ms"] > 0 and timing["mpc"]["dtaci"]["mean_ms"] > 0
    assert (out / "timing.png").stat().st_size > 1000 and (out / "run_mpc.png").stat().st_size > 1000


def test_bag_replay_gives_the_jsonl_replays_commands(recorded, tmp_path):
    from harness.deploy import main
    from robot.recording import read_jsonl, write_bag

    bag = tmp_path / "bag"
    write_bag(read_jsonl(recorded), bag)
    goal = read_jsonl(recorded).goal
    for source, out in ((str(recorded), tmp_path / "j"), (str(bag), tmp_path / "b")):
        assert (
            main(["--planner", "orca", "--replay", source, "--goal", str(goal[0]), str(goal[1]), "--out", str(out)])
            == 0
        )
    from_json = [json.loads(line) for line in (tmp_path / "j" / "commands_orca.jsonl").read_text().splitlines()]
    from_bag = [json.loads(line) for line in (tmp_path / "b" / "commands_orca.jsonl").read_text().splitlines()]
    assert len(from_bag) == len(from_json) == len(read_jsonl(recorded).frames)
    for a, b in zip(from_json, from_bag):
        assert (a["vx"], a["vy"]) == pytest.approx((b["vx"], b["vy"]), abs=1e-6)


def test_deploy_bad_input_is_one_line(tmp_path, capsys):
    from harness.deploy import main

    assert main(["--planner", "mpc", "--replay", str(tmp_path / "missing.jsonl")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["--planner", "teleport", "--replay", "x.jsonl"]) == 2
    assert "unknown method" in capsys.readouterr().err
    assert main([]) == 2
    assert "exactly one of --replay" in capsys.readouterr().err


def test_ros2_node_without_rclpy_says_how_to_get_it():
    import importlib.util

    from robot import ros2

    if importlib.util.find_spec("rclpy") is not None:
        pytest.skip("rclpy is installed here: the message is for machines without ROS 2")
    with pytest.raises(SystemExit) as exit_info:
        ros2.main([])
    assert "ROS 2" in str(exit_info.value) and "rclpy" in str(exit_info.value)
    assert "\n" not in str(exit_info.value)


def test_the_shipped_recording_replays(tmp_path):
    from pathlib import Path

    from harness.deploy import main
    from robot.recording import read_jsonl

    shipped = Path(__file__).parents[1] / "robot" / "recordings" / "sim_default.jsonl"
    recording = read_jsonl(shipped)
    assert len(recording.frames) > 20 and recording.goal is not None and "simulator" in recording.header["source"]
    assert main(["--planner", "orca", "--replay", str(shipped), "--long-range", "--out", str(tmp_path)]) == 0
