"""``trimouse export``: a ROS 2 bag read back with rosbags (the types from the bag's own
definitions, as a ROS user's tools do) holds, frame by frame, what ``trimouse replay``
writes for the same log: stamps, REP 105 frames, poses, their covariance, the gate's
decisions; the twist with its covariance; the mice's raw counts."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import run_trimouse
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from trimouse.devices.tum import read_tum

BURST = "2:3.0:3.3"  # random readings of sensor 2: the gate isolates it


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("export")
    result = run_trimouse("simulate", "arc", "--out", run, "--burst", BURST)
    assert result.returncode == 0, result.stderr
    result = run_trimouse(
        "replay", run / "reports.csv", "--params", run / "params.toml", "--out", run / "ekf.tum",
        "--covariance", run / "cov.csv", "--gate-log", run / "gate.jsonl",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    result = run_trimouse(
        "export", run / "bag", "--from", run / "reports.csv", "--params", run / "params.toml",
        "--base-frame", "robot",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    return run


def _messages(bag: Path) -> dict[str, list[tuple[int, object]]]:
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag]) as reader:
        for connection, t_ns, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((t_ns, message))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types == {
        "/odom": "nav_msgs/msg/Odometry",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/trimouse/counts": "trimouse_msgs/msg/MouseCounts",
        "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    }
    return out


def _stamp_ns(header: object) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec  # type: ignore[attr-defined]


def test_the_bag_is_rosbag2_with_mcap_storage(run: Path) -> None:
    files = sorted((run / "bag").iterdir())
    assert [f.name for f in files] == ["bag.mcap", "metadata.yaml"]
    assert "storage_identifier: mcap" in (run / "bag" / "metadata.yaml").read_text()
    with open(run / "bag" / "bag.mcap", "rb") as handle:
        reader = make_reader(handle)
        assert reader.get_header().profile == "ros2"
        schemas = reader.get_summary().schemas.values()
        assert {s.encoding for s in schemas} == {"ros2msg"}
        counts = next(s for s in schemas if s.name == "trimouse_msgs/msg/MouseCounts")
        assert b"float64[3] dx" in counts.data  # the project's type travels in the bag


def test_odometry_and_tf_are_the_replays_poses_and_covariance(run: Path) -> None:
    messages = _messages(run / "bag")
    tum = read_tum(run / "ekf.tum")
    cov = np.loadtxt(run / "cov.csv", delimiter=",", skiprows=1)
    odom, tf = messages["/odom"], messages["/tf"]
    assert len(odom) == len(tf) == len(tum) > 1000
    for k in (0, 1, len(tum) // 2, len(tum) - 1):
        t_ns, msg = odom[k]
        assert t_ns == _stamp_ns(msg.header) == round(tum[k, 0] * 1e9)
        assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "robot")
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        assert (p.x, p.y, p.z) == pytest.approx((tum[k, 1] / 1e3, tum[k, 2] / 1e3, 0), abs=1e-9)
        assert 2 * math.atan2(q.z, q.w) == pytest.approx(math.remainder(tum[k, 3], math.tau),
                                                         abs=1e-9)  # fmt: skip
        xx, xy, xphi, yy, yphi, phiphi = cov[k, 1:]
        c = msg.pose.covariance.reshape(6, 6)
        expected = np.zeros((6, 6))
        expected[np.ix_([0, 1, 5], [0, 1, 5])] = [
            [xx * 1e-6, xy * 1e-6, xphi * 1e-3],
            [xy * 1e-6, yy * 1e-6, yphi * 1e-3],
            [xphi * 1e-3, yphi * 1e-3, phiphi],
        ]
        np.testing.assert_allclose(c, expected, rtol=1e-6, atol=1e-18)
        # the twist in the robot's frame: positive definite, its speed the path's
        tc = msg.twist.covariance.reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        assert np.all(np.linalg.eigvalsh(tc) > 0)
        t_tf, tf_msg = tf[k]
        (transform,) = tf_msg.transforms
        assert t_tf == t_ns
        assert (transform.header.frame_id, transform.child_frame_id) == ("odom", "robot")
        assert transform.transform.translation.x == p.x
        assert transform.transform.rotation.z == q.z
    # the twist integrates to the path: speed along the path from the poses
    speeds = np.array([math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)
                       for _, m in odom])  # fmt: skip
    steps = np.hypot(np.diff(tum[:, 1]), np.diff(tum[:, 2])) / 1e3 / np.diff(tum[:, 0])
    assert np.median(np.abs(speeds[1:] - steps)) < 0.01 * np.median(steps)


def test_counts_are_the_logs_reports_frame_by_frame(run: Path) -> None:
    counts = _messages(run / "bag")["/trimouse/counts"]
    totals = np.zeros((3, 2))
    for t_ns, msg in counts:
        assert t_ns == _stamp_ns(msg.header) and msg.header.frame_id == "robot"
        assert msg.period == pytest.approx(0.008)
        totals += np.column_stack([msg.dx, msg.dy])
    reported = np.zeros((3, 2))
    with open(run / "reports.csv") as handle:
        for row in csv.DictReader(line for line in handle if not line.startswith("#")):
            reported[int(row["sensor"]) - 1] += (int(row["dx"]), int(row["dy"]))
    assert np.abs(reported).min() > 100  # every axis moved
    np.testing.assert_allclose(totals, reported, atol=1e-6)


def test_diagnostics_are_the_gate_log(run: Path) -> None:
    diagnostics = _messages(run / "bag")["/diagnostics"]
    gates = [json.loads(line) for line in (run / "gate.jsonl").read_text().splitlines()]
    assert len(diagnostics) == len(gates)
    levels = {"accept": 0, "idle": 0, "isolate": 1, "coast": 2}
    isolated = 0
    for (t_ns, msg), gate in zip(diagnostics, gates, strict=True):
        (status,) = msg.status
        values = {kv.key: kv.value for kv in status.values}
        assert t_ns == round(gate["t"] * 1e9)
        assert values["decision"] == gate["decision"]
        assert status.level == levels[gate["decision"]]
        assert float(values["statistic"]) == gate["statistic"]
        assert values["sensor"] == ("" if gate["sensor"] is None else str(gate["sensor"]))
        isolated += gate["decision"] == "isolate"
    assert isolated > 0  # the burst was caught, and said so


def test_an_existing_bag_is_refused_and_left_alone(run: Path, tmp_path: Path) -> None:
    existing = tmp_path / "bag"
    existing.mkdir()
    (existing / "mine.txt").write_text("keep")
    result = run_trimouse("export", existing, "--from", run / "reports.csv",
                          "--params", run / "params.toml")  # fmt: skip
    assert result.returncode == 2
    assert result.stderr == f"trimouse export: {existing}: exists; a bag is never overwritten\n"
    assert [p.name for p in existing.iterdir()] == ["mine.txt"]


def test_a_bad_log_leaves_no_bag(run: Path, tmp_path: Path) -> None:
    log = tmp_path / "bad.csv"
    lines = (run / "reports.csv").read_text().splitlines()
    cut = next(i for i, line in enumerate(lines) if not line.startswith("#")) + 5000
    lines[cut] = lines[cut].rsplit(",", 1)[0] + ",x"
    log.write_text("\n".join(lines) + "\n")
    result = run_trimouse("export", tmp_path / "bag", "--from", log,
                          "--params", run / "params.toml")  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.startswith(f"trimouse export: {log}:{cut + 1}: dy:")
    assert len(result.stderr.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv"]


def test_times_before_zero_are_refused_as_ros_stamps(run: Path, tmp_path: Path) -> None:
    log = tmp_path / "negative.csv"
    rows = [f"{-2.0 + 0.001 * k:.6f},{1 + k % 3},3,-2" for k in range(300)]
    log.write_text("t,sensor,dx,dy\n" + "\n".join(rows) + "\n")
    result = run_trimouse("export", tmp_path / "bag", "--from", log,
                          "--params", run / "params.toml")  # fmt: skip
    assert result.returncode == 2
    assert result.stderr.startswith(f"trimouse export: {log}: t: time -")
    assert "cannot be a ROS stamp" in result.stderr and len(result.stderr.splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["negative.csv"]
