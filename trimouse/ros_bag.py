"""A ROS 2 bag of an estimate: rosbag2 with MCAP storage, written by rosbags (pure Python,
no ROS install), one message of each topic per estimation frame.

- ``/odom`` ``nav_msgs/msg/Odometry``: the pose in the odometry frame and the body twist in
  the base frame (REP 105: ``odom`` -> ``base_link``, names configurable), each with its
  covariance in metres and radians. The planar model fixes z, roll and pitch at zero
  (variance zero); a method that estimates no covariance or no twist marks it unknown
  with element 0 of the covariance at -1 (sensor_msgs' convention) and the twist zero.
- ``/tf`` ``tf2_msgs/msg/TFMessage``: the same pose as the transform odom -> base_link.
- ``/trimouse/counts`` ``trimouse_msgs/msg/MouseCounts`` (``trimouse/msg/MouseCounts.msg``,
  registered with rosbags' type system and stored in the bag): the frame's raw counts.
- ``/diagnostics`` ``diagnostic_msgs/msg/DiagnosticArray``: the gate's decision (OK for
  accept and idle, WARN for an isolated sensor, ERROR for coasting) with its statistic,
  threshold and the sensor left out.

Stamps and bag times are the frames' ends on the log's clock. The bag directory appears
whole or not at all: it is written beside its place under a hidden name and renamed.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import NamedTuple

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from trimouse.estimator.errors import InputError
from trimouse.estimator.method_types import Decision, StepResult
from trimouse.estimator.records import N_SENSORS, Frame, FrameBatch
from trimouse.estimator.step_batch import DECISIONS, NO_SENSOR, StepBatch

COUNTS_MSGTYPE = "trimouse_msgs/msg/MouseCounts"
COUNTS_MSG_FILE = Path(__file__).with_name("msg") / "MouseCounts.msg"
BAG_VERSION = 9  # rosbag2's (Jazzy and later read it)
TOPIC_ODOM, TOPIC_TF = "/odom", "/tf"
TOPIC_COUNTS, TOPIC_DIAGNOSTICS = "/trimouse/counts", "/diagnostics"
DIAGNOSTIC_NAME = "trimouse: parity gate"
_M_PER_MM = 1e-3
_NS_PER_S = 1_000_000_000
# Odometry's 6 x 6 covariances are over (x, y, z, rot x, rot y, rot z); ours over (x, y, phi)
_PLANAR = (0, 1, 5)


def make_typestore() -> Typestore:
    """ROS 2 Jazzy's message types and trimouse's own (``trimouse_msgs``)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(COUNTS_MSG_FILE.read_text(), COUNTS_MSGTYPE))
    return store


def stamp_ns(t_s: float) -> int:
    """A log time in s as ROS nanoseconds; ValueError before 0 (a bag's times are
    unsigned)."""
    if not (t_s >= 0.0 and math.isfinite(t_s)):
        raise ValueError(f"time {t_s} s cannot be a ROS stamp (before 0 or not finite)")
    return round(t_s * _NS_PER_S)


def planar_covariance(cov: np.ndarray, unit_m: float) -> np.ndarray:
    """A 3 x 3 covariance over (a, b, angle), a and b in units of ``unit_m`` metres, as
    ROS's row-major 36 over (x, y, z, rot x, rot y, rot z); unknown (NaN): [-1, 0, ...]."""
    out = np.zeros(36)
    if np.isnan(cov).any():
        out[0] = -1.0
        return out
    scale = np.array([unit_m, unit_m, 1.0])
    metric = cov * scale[:, None] * scale[None, :]
    for a, row in enumerate(_PLANAR):
        for b, col in enumerate(_PLANAR):
            out[6 * row + col] = metric[a, b]
    return out


class BagWriter:
    """Writes frames and their steps as the module's four topics (a context manager:
    the bag appears at ``path`` on a clean exit only)."""

    def __init__(
        self, path: str | Path, *, odom_frame: str = "odom", base_frame: str = "base_link"
    ) -> None:
        self.path = Path(path)
        if self.path.exists():
            raise InputError(self.path, "exists; a bag is never overwritten")
        self.odom_frame, self.base_frame = odom_frame, base_frame
        self.store = make_typestore()
        self.messages = 0
        self._scratch: Path | None = None
        self._writer: Writer | None = None

    def __enter__(self) -> BagWriter:
        parent = self.path.parent
        if not parent.is_dir():
            raise InputError(self.path, "its directory does not exist")
        self._scratch = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", dir=parent))
        self._writer = Writer(
            self._scratch / self.path.name, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP
        )
        self._writer.open()
        add = self._writer.add_connection
        self._odom = add(TOPIC_ODOM, "nav_msgs/msg/Odometry", typestore=self.store)
        self._tf = add(TOPIC_TF, "tf2_msgs/msg/TFMessage", typestore=self.store)
        self._counts = add(TOPIC_COUNTS, COUNTS_MSGTYPE, typestore=self.store)
        self._diag = add(TOPIC_DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray",
                         typestore=self.store)  # fmt: skip
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        assert self._writer is not None and self._scratch is not None
        try:
            self._writer.close()
            if kind is None:
                (self._scratch / self.path.name).rename(self.path)
        finally:
            shutil.rmtree(self._scratch, ignore_errors=True)

    def write(self, frames: FrameBatch, steps: StepBatch) -> None:
        """One message per topic for each of the chunk's frames (a replay's batch)."""
        for j in range(len(steps)):
            self.write_row(_batch_row(frames, steps, j))

    def write_frame(
        self, frame: Frame, step: StepResult, twist: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None:
        """One frame's messages (the live pipeline's); ``twist`` the filter's twist
        (mm/s, rad/s) and its covariance, when it has one."""
        self.write_row(_step_row(frame, step, twist))

    estimate = write_frame  # the live pipeline's recorder interface

    def write_row(self, row: FrameRow) -> None:
        assert self._writer is not None
        types = self.store.types
        serialize, write = self.store.serialize_cdr, self._writer.write
        t_ns = stamp_ns(row.t_s)
        stamp = types["builtin_interfaces/msg/Time"](sec=t_ns // _NS_PER_S,
                                                     nanosec=t_ns % _NS_PER_S)  # fmt: skip
        odom_header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=self.odom_frame)
        base_header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=self.base_frame)
        odom = self._odometry(odom_header, row)
        write(self._odom, t_ns, serialize(odom, self._odom.msgtype))
        transform = types["geometry_msgs/msg/TransformStamped"](
            header=odom_header,
            child_frame_id=self.base_frame,
            transform=types["geometry_msgs/msg/Transform"](
                translation=types["geometry_msgs/msg/Vector3"](
                    x=odom.pose.pose.position.x, y=odom.pose.pose.position.y, z=0.0
                ),
                rotation=odom.pose.pose.orientation,
            ),
        )
        tf = types["tf2_msgs/msg/TFMessage"](transforms=[transform])
        write(self._tf, t_ns, serialize(tf, self._tf.msgtype))
        write(self._counts, t_ns, serialize(self._mouse_counts(base_header, row), COUNTS_MSGTYPE))
        self.messages += 3
        if row.gate is not None:
            diag = self._diagnostics(base_header, row)
            write(self._diag, t_ns, serialize(diag, self._diag.msgtype))
            self.messages += 1

    def _odometry(self, header: object, row: FrameRow) -> object:
        types = self.store.types
        x_mm, y_mm, phi = row.pose
        vector3 = types["geometry_msgs/msg/Vector3"]
        if row.twist is not None:
            vx, vy, omega = row.twist
            twist_cov = planar_covariance(row.twist_cov, _M_PER_MM)  # type: ignore[arg-type]
        else:
            vx = vy = omega = 0.0
            twist_cov = planar_covariance(np.full((3, 3), np.nan), _M_PER_MM)
        return types["nav_msgs/msg/Odometry"](
            header=header,
            child_frame_id=self.base_frame,
            pose=types["geometry_msgs/msg/PoseWithCovariance"](
                pose=types["geometry_msgs/msg/Pose"](
                    position=types["geometry_msgs/msg/Point"](
                        x=x_mm * _M_PER_MM, y=y_mm * _M_PER_MM, z=0.0
                    ),
                    orientation=types["geometry_msgs/msg/Quaternion"](
                        x=0.0, y=0.0, z=math.sin(0.5 * phi), w=math.cos(0.5 * phi)
                    ),
                ),
                covariance=planar_covariance(row.cov, _M_PER_MM),
            ),
            twist=types["geometry_msgs/msg/TwistWithCovariance"](
                twist=types["geometry_msgs/msg/Twist"](
                    linear=vector3(x=vx * _M_PER_MM, y=vy * _M_PER_MM, z=0.0),
                    angular=vector3(x=0.0, y=0.0, z=float(omega)),
                ),
                covariance=twist_cov,
            ),
        )

    def _mouse_counts(self, header: object, row: FrameRow) -> object:
        counts = np.asarray(row.counts, dtype=np.float64).reshape(N_SENSORS, 2)
        return self.store.types[COUNTS_MSGTYPE](
            header=header,
            period=row.period_s,
            dx=np.ascontiguousarray(counts[:, 0]),
            dy=np.ascontiguousarray(counts[:, 1]),
            present=np.asarray(row.present, dtype=np.bool_),
            reports=np.asarray(row.n_reports, dtype=np.uint32),
        )

    def _diagnostics(self, header: object, row: FrameRow) -> object:
        types = self.store.types
        status_type = types["diagnostic_msgs/msg/DiagnosticStatus"]
        decision, sensor = row.decision, row.sensor
        level = {Decision.ISOLATE: status_type.WARN, Decision.COAST: status_type.ERROR}.get(
            decision, status_type.OK  # type: ignore[arg-type]
        )
        message = decision.value + (f": sensor {sensor} left out" if sensor else "")  # type: ignore[union-attr]
        key_value = types["diagnostic_msgs/msg/KeyValue"]
        values = [
            key_value(key="gate", value=str(row.gate)),
            key_value(key="decision", value=decision.value),  # type: ignore[union-attr]
            key_value(key="statistic", value=repr(row.statistic)),
            key_value(key="threshold", value=repr(row.threshold)),
            key_value(key="sensor", value=str(sensor) if sensor else ""),
        ]
        status = status_type(
            level=level, name=DIAGNOSTIC_NAME, message=message, hardware_id="trimouse",
            values=values,
        )  # fmt: skip
        return types["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[status])


class FrameRow(NamedTuple):
    """What one frame's messages say: the pose (x mm, y mm, phi rad) and its covariance
    (NaN: none), the twist and its covariance (None: none), the frame's counts, and the
    gate's decision (``gate`` None: no gate)."""

    t_s: float
    pose: np.ndarray
    cov: np.ndarray
    twist: np.ndarray | None
    twist_cov: np.ndarray | None
    counts: np.ndarray
    present: np.ndarray
    n_reports: np.ndarray
    period_s: float
    gate: str | None
    decision: Decision | None
    statistic: float
    threshold: float
    sensor: int | None


def _batch_row(frames: FrameBatch, steps: StepBatch, j: int) -> FrameRow:
    has_twist = steps.twist is not None and steps.twist_cov is not None
    return FrameRow(
        float(steps.t_s[j]), steps.pose[j], steps.cov[j],
        steps.twist[j] if has_twist else None,  # type: ignore[index]
        steps.twist_cov[j] if has_twist else None,  # type: ignore[index]
        frames.counts[j], frames.present[j], frames.n_reports[j],
        float(frames.t_end_s[j] - frames.t_start_s[j]),
        steps.gate, DECISIONS[steps.decision[j]] if steps.gate is not None else None,
        float(steps.statistic[j]), float(steps.threshold[j]),
        int(steps.sensor[j]) if steps.sensor[j] != NO_SENSOR else None,
    )  # fmt: skip


def _step_row(
    frame: Frame, step: StepResult, twist: tuple[np.ndarray, np.ndarray] | None
) -> FrameRow:
    pose, gate = step.pose, step.gate
    cov = pose.covariance if pose.covariance is not None else np.full((3, 3), np.nan)
    return FrameRow(
        pose.t_s, np.array([pose.x_mm, pose.y_mm, pose.phi_rad]), np.asarray(cov),
        twist[0] if twist else None, twist[1] if twist else None,
        frame.counts, frame.present, frame.n_reports, frame.t_end_s - frame.t_start_s,
        gate.gate if gate else None, gate.decision if gate else None,
        float(gate.statistic) if gate else math.nan, float(gate.threshold) if gate else math.nan,
        gate.sensor if gate else None,
    )  # fmt: skip
