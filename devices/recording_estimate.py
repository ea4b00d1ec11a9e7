"""The estimate's channels of a live recording, JSON with a JSON Schema each, so Foxglove
and any MCAP reader decode them without trimouse:

- ``/trimouse/pose``, Foxglove's well-known ``foxglove.PoseInFrame``: the pose in the
  odometry frame (metres, a quaternion about z);
- ``/tf``, ``foxglove.FrameTransform``: the same pose as the transform odom -> base_link;
- ``/trimouse/counts``, ``trimouse.MouseCounts``: the frame's raw counts per mouse;
- ``/trimouse/gate``, ``trimouse.Gate``: the gate's statistic, threshold and decision, and
  the pose's covariance.

One message per channel and estimation frame; ``log_time`` and the stamps are the frame's
end on the recording's clock. Field names and nesting of the ``foxglove.*`` schemas are
Foxglove's (foxglove/schemas, ``schemas/jsonschema``); ``required`` lists what we write.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from estimator.methods import StepResult
from estimator.records import Frame

POSE_TOPIC, TF_TOPIC = "/trimouse/pose", "/tf"
COUNTS_TOPIC, GATE_TOPIC = "/trimouse/counts", "/trimouse/gate"
ODOM_FRAME, BASE_FRAME = "odom", "base_link"
_NS_PER_S = 1_000_000_000


def _object(properties: dict[str, Any], title: str | None = None) -> dict[str, Any]:
    out: dict[str, Any] = {"type": "object", "properties": properties,
                           "required": list(properties)}  # fmt: skip
    if title:
        out["title"] = title
    return out


_NUMBER: dict[str, Any] = {"type": "number"}
_TIME = _object({"sec": {"type": "integer", "minimum": 0},
                 "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}, "time")
_VECTOR3 = _object({"x": _NUMBER, "y": _NUMBER, "z": _NUMBER}, "foxglove.Vector3")
_QUATERNION = _object({"x": _NUMBER, "y": _NUMBER, "z": _NUMBER, "w": _NUMBER},
                      "foxglove.Quaternion")  # fmt: skip


def _triple(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item, "minItems": 3, "maxItems": 3}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": _object(
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": _object({"position": _VECTOR3, "orientation": _QUATERNION}, "foxglove.Pose"),
        },
        "foxglove.PoseInFrame",
    ),
    "foxglove.FrameTransform": _object(
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR3,
            "rotation": _QUATERNION,
        },
        "foxglove.FrameTransform",
    ),
    "trimouse.MouseCounts": _object(
        {
            "timestamp": _TIME,
            "period_s": _NUMBER,
            "dx": _triple(_NUMBER),  # raw REL_X counts of sensors 1, 2, 3
            "dy": _triple(_NUMBER),  # raw REL_Y counts (REL_Y grows towards the user)
            "present": _triple({"type": "boolean"}),
            "reports": _triple({"type": "integer", "minimum": 0}),
        },
        "trimouse.MouseCounts",
    ),
    "trimouse.Gate": _object(
        {
            "timestamp": _TIME,
            "gate": {"type": ["string", "null"]},
            "decision": {"enum": ["accept", "isolate", "coast", "idle", None]},
            "statistic": {"type": ["number", "null"]},
            "threshold": {"type": ["number", "null"]},
            "sensor": {"type": ["integer", "null"], "minimum": 1, "maximum": 3},
            # upper triangle of cov(x mm, y mm, phi rad); null when the method has none
            "covariance": {"type": ["array", "null"], "items": _NUMBER,
                           "minItems": 6, "maxItems": 6},  # fmt: skip
        },
        "trimouse.Gate",
    ),
}
TOPIC_SCHEMAS = {
    POSE_TOPIC: "foxglove.PoseInFrame",
    TF_TOPIC: "foxglove.FrameTransform",
    COUNTS_TOPIC: "trimouse.MouseCounts",
    GATE_TOPIC: "trimouse.Gate",
}


def log_time_ns(t_s: float) -> int:
    """A time in s as an MCAP log time (ns; 0 for times before the clock's origin)."""
    return max(0, round(t_s * _NS_PER_S))


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // _NS_PER_S, "nsec": t_ns % _NS_PER_S}


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def estimate_messages(frame: Frame, step: StepResult) -> tuple[int, dict[str, bytes]]:
    """The frame's log time (ns) and its message per topic, JSON-encoded."""
    pose = step.pose
    t_ns = log_time_ns(pose.t_s)
    stamp = _time(t_ns)
    half = 0.5 * pose.phi_rad
    position = {"x": pose.x_mm / 1e3, "y": pose.y_mm / 1e3, "z": 0.0}
    rotation = {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}
    counts = np.asarray(frame.counts, dtype=float).reshape(3, 2)
    gate = step.gate
    cov = pose.covariance
    bodies: dict[str, Any] = {
        POSE_TOPIC: {"timestamp": stamp, "frame_id": ODOM_FRAME,
                     "pose": {"position": position, "orientation": rotation}},
        TF_TOPIC: {"timestamp": stamp, "parent_frame_id": ODOM_FRAME,
                   "child_frame_id": BASE_FRAME, "translation": position, "rotation": rotation},
        COUNTS_TOPIC: {
            "timestamp": stamp,
            "period_s": frame.t_end_s - frame.t_start_s,
            "dx": counts[:, 0].tolist(),
            "dy": counts[:, 1].tolist(),
            "present": [bool(p) for p in frame.present],
            "reports": [int(n) for n in frame.n_reports],
        },
        GATE_TOPIC: {
            "timestamp": stamp,
            "gate": gate.gate if gate else None,
            "decision": gate.decision.value if gate else None,
            "statistic": _finite(gate.statistic) if gate else None,
            "threshold": _finite(gate.threshold) if gate else None,
            "sensor": gate.sensor if gate else None,
            "covariance": None if cov is None
            else np.asarray(cov)[np.triu_indices(3)].tolist(),
        },
    }  # fmt: skip
    return t_ns, {topic: json.dumps(body).encode() for topic, body in bodies.items()}
