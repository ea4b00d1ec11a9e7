"""A live recording of the simulated robot (no mice: the same recorder as for real ones)
read with the ``mcap`` library: every channel decodes with what it declares (the JSON
channels validate against their JSON Schemas, Foxglove's well-known ones for the pose;
the raw evdev channels by their declared event layout); the pose channels hold the live
estimate; the recording replays to that estimate; the shipped Foxglove layout plots
fields the recording has. The ROS 2 bag the same live run wrote (``--bag``), read with
rosbags, is message for message the one ``trimouse export`` makes of its recording."""

from __future__ import annotations

import json
import math
import re
import struct
from importlib.resources import files
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from conftest import run_trimouse
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from trimouse.devices.tum import read_tum

EV_SYN, EV_REL, REL_X, REL_Y = 0, 2, 0, 1


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("foxglove")
    result = run_trimouse("params", "nominal", "--radius-mm", "60", "--cpi", "400",
                          "--out", run / "params.toml")  # fmt: skip
    assert result.returncode == 0, result.stderr
    result = run_trimouse(
        "live", "--simulate", "straight", "--params", run / "params.toml", "--duration", "2",
        "--pose-rate", "0", "--record", run / "live.mcap", "--out", run / "live.tum",
        "--bag", run / "live_bag",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "ignored" not in result.stderr
    return run


@pytest.fixture(scope="module")
def contents(recorded: Path) -> tuple[str, dict, dict[str, list]]:
    return _read(recorded / "live.mcap")


def _read(path: Path) -> tuple[str, dict, dict[str, list]]:
    """Profile, channels by topic, and every message decoded by its declared schema."""
    decoded: dict[str, list] = {}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        profile = reader.get_header().profile
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                assert schema is not None and schema.encoding == "jsonschema", channel.topic
                if schema.id not in validators:
                    declared = json.loads(schema.data)
                    validators[schema.id] = jsonschema.validators.validator_for(declared)(declared)
                body = json.loads(message.data)
                validators[schema.id].validate(body)
            else:  # the raw evdev reads: the layout the channel declares
                assert schema is None and channel.message_encoding == "trimouse.evdev.v1"
                header = struct.Struct(channel.metadata["header"].split()[0])
                (watermark_s,) = header.unpack_from(message.data)
                events = struct.Struct(channel.metadata["event_struct"])
                body = (watermark_s, list(events.iter_unpack(message.data[header.size :])))
            decoded.setdefault(channel.topic, []).append((message.log_time, body))
        summary = reader.get_summary()
        channels = {
            c.topic: (c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()
        }
    return profile, channels, decoded


def test_every_channel_decodes_with_its_declared_schema(contents: tuple) -> None:
    profile, channels, decoded = contents
    assert profile == "trimouse"
    names = {t: (s.name if s else None) for t, (_, s) in channels.items()}
    assert names == {
        "/trimouse/status": "trimouse.Status",
        "/trimouse/evdev/1": None, "/trimouse/evdev/2": None, "/trimouse/evdev/3": None,
        "/trimouse/pose": "foxglove.PoseInFrame",
        "/tf": "foxglove.FrameTransform",
        "/trimouse/counts": "trimouse.MouseCounts",
        "/trimouse/gate": "trimouse.Gate",
    }  # fmt: skip
    assert set(decoded) == set(channels)  # every channel has messages, all of them decoded
    # the raw reads are whole reports: REL_X, REL_Y, SYN_REPORT, stamped with their time
    for topic in ("/trimouse/evdev/1", "/trimouse/evdev/2", "/trimouse/evdev/3"):
        for log_time, (watermark_s, events) in decoded[topic]:
            assert [(e[2], e[3]) for e in events] == [(EV_REL, REL_X), (EV_REL, REL_Y),
                                                      (EV_SYN, 0)]  # fmt: skip
            assert events[0][0] + events[0][1] * 1e-6 == pytest.approx(watermark_s, abs=1e-9)
            assert log_time == round(watermark_s * 1e9)


def test_the_pose_channels_are_the_live_estimate(recorded: Path, contents: tuple) -> None:
    _, _, decoded = contents
    tum = read_tum(recorded / "live.tum")
    poses, transforms = decoded["/trimouse/pose"], decoded["/tf"]
    counts, gates = decoded["/trimouse/counts"], decoded["/trimouse/gate"]
    assert len(poses) == len(transforms) == len(counts) == len(gates) == len(tum) > 100
    for (log_time, pose), (_, tf), (t, x_mm, y_mm, phi) in zip(poses, transforms, tum,
                                                               strict=True):  # fmt: skip
        stamp = pose["timestamp"]
        assert log_time == stamp["sec"] * 1_000_000_000 + stamp["nsec"] == round(t * 1e9)
        assert pose["frame_id"] == tf["parent_frame_id"] == "odom"
        assert tf["child_frame_id"] == "base_link"
        position, q = pose["pose"]["position"], pose["pose"]["orientation"]
        assert (position["x"], position["y"]) == pytest.approx((x_mm / 1e3, y_mm / 1e3),
                                                               abs=1e-9)  # fmt: skip
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(math.remainder(phi, math.tau),
                                                               abs=1e-9)  # fmt: skip
        assert tf["translation"] == position and tf["rotation"] == q
    assert {g["decision"] for _, g in gates} <= {"accept", "idle", "isolate", "coast"}
    moving = [g for _, g in gates if g["decision"] == "accept"]
    assert moving and all(0 <= g["statistic"] < g["threshold"] * 10 for g in moving)
    assert all(len(g["covariance"]) == 6 and g["covariance"][0] > 0 for _, g in gates)
    # the counts are the raw reads', frame by frame: up to the last frame's end their sums
    # agree to within the one report each mouse has across that edge
    framed = np.sum([[c["dx"], c["dy"]] for _, c in counts], axis=0)  # (2, 3)
    end_s = tum[-1, 0]
    raw, largest = np.zeros((2, 3)), np.zeros((2, 3))
    for sensor in (1, 2, 3):
        for _, (watermark_s, events) in decoded[f"/trimouse/evdev/{sensor}"]:
            dx, dy = events[0][4], events[1][4]
            largest[:, sensor - 1] = np.maximum(largest[:, sensor - 1], np.abs((dx, dy)))
            if watermark_s <= end_s:
                raw[:, sensor - 1] += (dx, dy)
    assert np.abs(raw).max() > 1000
    assert np.all(np.abs(framed - raw) <= largest + 1e-6)


def test_the_recording_replays_to_the_live_estimate(recorded: Path) -> None:
    result = run_trimouse("replay", recorded / "live.mcap", "--params",
                          recorded / "params.toml", "--out", recorded / "replay.tum")  # fmt: skip
    assert result.returncode == 0, result.stderr
    live = (recorded / "live.tum").read_text().splitlines()
    replayed = (recorded / "replay.tum").read_text().splitlines()
    assert len(live) > 100
    assert replayed[: len(live)] == live  # to the character, row by row


def test_the_shipped_layout_plots_fields_the_recording_has(contents: tuple) -> None:
    layout_file = files("trimouse.devices") / "foxglove" / "trimouse-layout.json"
    layout = json.loads(layout_file.read_text())
    _, channels, decoded = contents
    panels = layout["configById"]

    def leaves(node: object) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])  # type: ignore[index]

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    paths = [p["value"] for panel in panels.values() for p in panel.get("paths", [])]
    paths += [panel["topicPath"] for panel in panels.values() if "topicPath" in panel]
    paths += list(panels["3D!trimouse"]["topics"])
    assert len(paths) > 5
    for path in paths:
        topic, _, fields = path.partition(".")
        assert topic in channels, path
        value = decoded[topic][-1][1]
        for name, index in re.findall(r"(\w+)(?:\[(\d+)\])?", fields):
            value = value[name]
            if index:
                value = value[int(index)]
        if fields:
            assert isinstance(value, (int, float)), path


def test_the_live_bag_is_the_export_of_its_recording(recorded: Path) -> None:
    result = run_trimouse("export", recorded / "export_bag", "--from", recorded / "live.mcap",
                          "--params", recorded / "params.toml")  # fmt: skip
    assert result.returncode == 0, result.stderr

    def raw_messages(bag: Path) -> dict[str, list[tuple[int, bytes]]]:
        out: dict[str, list[tuple[int, bytes]]] = {}
        with AnyReader([bag]) as reader:
            for connection, t_ns, raw in reader.messages():
                out.setdefault(connection.topic, []).append((t_ns, bytes(raw)))
        return out

    live, exported = raw_messages(recorded / "live_bag"), raw_messages(recorded / "export_bag")
    frames = len(read_tum(recorded / "live.tum"))
    assert set(live) == set(exported) == {"/odom", "/tf", "/trimouse/counts", "/diagnostics"}
    for topic, messages in live.items():
        assert len(messages) == frames, topic
        assert messages == exported[topic][:frames], topic  # byte for byte
    with AnyReader([recorded / "live_bag"]) as reader:
        odom = next(c for c in reader.connections if c.topic == "/odom")
        _, _, raw = next(iter(reader.messages(connections=[odom])))
        twist = reader.deserialize(raw, odom.msgtype).twist
    assert twist.covariance[0] > 0  # the filter's twist, with its covariance
