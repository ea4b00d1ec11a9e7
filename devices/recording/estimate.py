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
from trimouse.estimator.method_types import StepResult
from trimouse.estimator.records import POSE_COV_UPPER, Frame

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


# The messages as templates of the JSON json.dumps would write (a frame's four in ~15 us,
# against ~100 us through dicts: the live loop pays it every frame)
_STAMP = '{"timestamp": {"sec": %d, "nsec": %d}, '
_POSE = (_STAMP + '"frame_id": "' + ODOM_FRAME + '", "pose": {"position": '
         '{"x": %r, "y": %r, "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": %r, "w": %r}}}')
_TF = (_STAMP + '"parent_frame_id": "' + ODOM_FRAME + '", "child_frame_id": "' + BASE_FRAME
       + '", "translation": {"x": %r, "y": %r, "z": 0.0}, '
       '"rotation": {"x": 0.0, "y": 0.0, "z": %r, "w": %r}}')
_COUNTS = (_STAMP + '"period_s": %r, "dx": [%r, %r, %r], "dy": [%r, %r, %r], '
           '"present": [%s, %s, %s], "reports": [%d, %d, %d]}')
_GATE = (_STAMP + '"gate": %s, "decision": %s, "statistic": %s, "threshold": %s, '
         '"sensor": %s, "covariance": %s}')


def _json_number(value: float) -> str:
    value = float(value)  # a numpy scalar's repr is not JSON
    return repr(value) if math.isfinite(value) else "null"


def estimate_messages(frame: Frame, step: StepResult) -> tuple[int, dict[str, bytes]] | None:
    """The frame's log time (ns) and its message per topic, JSON-encoded; None for a pose
    that is not finite (a filter gone wrong: the raw events are recorded all the same)."""
    pose = step.pose
    t_ns = log_time_ns(pose.t_s)
    sec, nsec = divmod(t_ns, _NS_PER_S)
    x_m, y_m = float(pose.x_mm) / 1e3, float(pose.y_mm) / 1e3
    half = 0.5 * float(pose.phi_rad)
    if not math.isfinite(x_m + y_m + half):
        return None
    place = (sec, nsec, x_m, y_m, math.sin(half), math.cos(half))
    dx1, dy1, dx2, dy2, dx3, dy3 = np.asarray(frame.counts, dtype=float).ravel().tolist()
    present = ["true" if p else "false" for p in np.asarray(frame.present).tolist()]
    gate, cov = step.gate, pose.covariance
    if gate is not None:
        gate_fields = (json.dumps(gate.gate), json.dumps(gate.decision.value),
                       _json_number(gate.statistic), _json_number(gate.threshold),
                       "null" if gate.sensor is None else str(int(gate.sensor)))
    else:
        gate_fields = ("null",) * 5
    upper = None if cov is None else np.asarray(cov, dtype=float)[POSE_COV_UPPER]
    finite = upper is not None and bool(np.all(np.isfinite(upper)))
    covariance = json.dumps(upper.tolist()) if finite else "null"  # type: ignore[union-attr]
    messages = {
        POSE_TOPIC: _POSE % place,
        TF_TOPIC: _TF % place,
        COUNTS_TOPIC: _COUNTS % (sec, nsec, float(frame.t_end_s - frame.t_start_s),
                                 dx1, dx2, dx3, dy1, dy2, dy3, *present,
                                 *np.asarray(frame.n_reports).tolist()),
        GATE_TOPIC: _GATE % (sec, nsec, *gate_fields, covariance),
    }  # fmt: skip
    return t_ns, {topic: text.encode() for topic, text in messages.items()}
