"""Recordings of runs as MCAP files with ROS 2 message types.

The files open in Foxglove and PlotJuggler with no ROS installation: every schema is
embedded as its ROS 2 message definition and every message is CDR-encoded by
``mcap-ros2-support``.

Topics
------
``/ground_truth/odom``
    nav_msgs/Odometry: the true pose and actual body velocity.
``/localization/odom``
    nav_msgs/Odometry: the pose the planners saw (noisy localisation).
``/cmd_vel``
    geometry_msgs/Twist: the body velocity the motion controller asked for.
``/cmd_vel_planned``
    geometry_msgs/Twist: the local planner's command.
``/joint_states``
    sensor_msgs/JointState: the 2N wheel joints (``<wheel>_steer`` position/velocity and
    ``<wheel>_drive`` velocity).
``/discontinuity_events``
    mpc4wis_msgs/DiscontinuityEvent: one message per stop-and-reposition event.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import ConfigurationError

__all__ = ["TOPICS", "McapRecorder", "read_mcap", "save_run_mcap"]

#: A short vector: a sequence of numbers or a numpy array.
Vector = Sequence[float] | NDArray[Any]

_SEP = "=" * 80 + "\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_TWIST = "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"
_POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
_POSE_COV = "MSG: geometry_msgs/PoseWithCovariance\nPose pose\nfloat64[36] covariance\n"
_TWIST_COV = "MSG: geometry_msgs/TwistWithCovariance\nTwist twist\nfloat64[36] covariance\n"


def _msgdef(main: str, *deps: str) -> str:
    return main + "".join(_SEP + d for d in deps)


MSGDEFS: dict[str, str] = {
    "nav_msgs/msg/Odometry": _msgdef(
        "std_msgs/Header header\nstring child_frame_id\n"
        "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
        _HEADER,
        _TIME,
        _POSE_COV,
        _POSE,
        _POINT,
        _QUAT,
        _TWIST_COV,
        _TWIST,
        _VECTOR3,
    ),
    "geometry_msgs/msg/Twist": _msgdef(
        "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n", _VECTOR3
    ),
    "sensor_msgs/msg/JointState": _msgdef(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n",
        _HEADER,
        _TIME,
    ),
    "mpc4wis_msgs/msg/DiscontinuityEvent": _msgdef(
        "std_msgs/Header header\nint32[] wheels\nint8[] from_branches\nint8[] to_branches\n"
        "geometry_msgs/Vector3 velocity\nstring cause\n",
        _HEADER,
        _TIME,
        _VECTOR3,
    ),
}

#: Topic name -> ROS 2 message type of every topic a run recording holds.
TOPICS: dict[str, str] = {
    "/ground_truth/odom": "nav_msgs/msg/Odometry",
    "/localization/odom": "nav_msgs/msg/Odometry",
    "/cmd_vel": "geometry_msgs/msg/Twist",
    "/cmd_vel_planned": "geometry_msgs/msg/Twist",
    "/joint_states": "sensor_msgs/msg/JointState",
    "/discontinuity_events": "mpc4wis_msgs/msg/DiscontinuityEvent",
}


def _stamp(t_s: float) -> dict[str, int]:
    sec = math.floor(t_s)
    return {"sec": int(sec), "nanosec": round((t_s - sec) * 1e9) % 1_000_000_000}


def _vec(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _twist(v: Vector) -> dict[str, Any]:
    vx, vy, wz = (0.0 if not math.isfinite(float(c)) else float(c) for c in v)
    return {"linear": _vec(vx, vy, 0.0), "angular": _vec(0.0, 0.0, wz)}


def _odometry(t_s: float, pose: Vector, velocity: Vector) -> dict[str, Any]:
    x, y, yaw = (float(c) for c in pose)
    half = 0.5 * yaw
    return {
        "header": {"stamp": _stamp(t_s), "frame_id": "map"},
        "child_frame_id": "base_link",
        "pose": {
            "pose": {
                "position": _vec(x, y, 0.0),
                "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)},
            },
            "covariance": [0.0] * 36,
        },
        "twist": {"twist": _twist(velocity), "covariance": [0.0] * 36},
    }


class McapRecorder:
    """Write the run topics to an MCAP file, message by message (also usable live).

    Parameters
    ----------
    path
        Output file (``.mcap``).
    wheel_names
        One name per wheel; the joints are ``<name>_steer`` and ``<name>_drive``.
    start_time_ns
        Log time of t = 0 in [ns] (UNIX epoch); simulated runs start at 0.
    """

    def __init__(self, path: str | Path, wheel_names: Sequence[str], start_time_ns: int = 0):
        from mcap_ros2.writer import Writer

        self._file = Path(path).open("wb")  # noqa: SIM115 (closed in close())
        self._writer = Writer(self._file)
        self._schemas = {
            name: self._writer.register_msgdef(name.replace("/msg/", "/"), text)
            for name, text in MSGDEFS.items()
        }
        self._joints = [f"{w}_steer" for w in wheel_names] + [f"{w}_drive" for w in wheel_names]
        self._n = len(wheel_names)
        self._t0 = int(start_time_ns)
        self.counts: dict[str, int] = dict.fromkeys(TOPICS, 0)

    def _write(self, topic: str, t_s: float, message: dict[str, Any]) -> None:
        schema = self._schemas[TOPICS[topic]]
        log_time = self._t0 + round(t_s * 1e9)
        self._writer.write_message(topic, schema, message, log_time=log_time)
        self.counts[topic] += 1

    def odometry(self, topic: str, t_s: float, pose: Vector, v: Vector) -> None:
        """Write a nav_msgs/Odometry (pose ``(x, y, yaw)``, body velocity ``(vx, vy, wz)``)."""
        self._write(topic, t_s, _odometry(t_s, pose, v))

    def twist(self, topic: str, t_s: float, v: Vector) -> None:
        """Write a geometry_msgs/Twist of the body velocity ``(vx, vy, wz)``."""
        self._write(topic, t_s, _twist(v))

    def joints(
        self,
        t_s: float,
        steer_rad: Vector,
        steer_rate_rad_s: Vector | None,
        speed_rad_s: Vector,
    ) -> None:
        """Write the wheel joints as sensor_msgs/JointState."""
        rate = (
            [0.0] * self._n if steer_rate_rad_s is None else [float(x) for x in steer_rate_rad_s]
        )
        self._write(
            "/joint_states",
            t_s,
            {
                "header": {"stamp": _stamp(t_s), "frame_id": "base_link"},
                "name": self._joints,
                "position": [float(x) for x in steer_rad] + [0.0] * self._n,
                "velocity": rate + [float(x) for x in speed_rad_s],
                "effort": [],
            },
        )

    def event(
        self,
        t_s: float,
        wheels: Sequence[int],
        from_branches: Sequence[int],
        to_branches: Sequence[int],
        velocity: Vector,
        cause: str,
    ) -> None:
        """Write one discontinuity event."""
        self._write(
            "/discontinuity_events",
            t_s,
            {
                "header": {"stamp": _stamp(t_s), "frame_id": "base_link"},
                "wheels": [int(w) for w in wheels],
                "from_branches": [int(b) for b in from_branches],
                "to_branches": [int(b) for b in to_branches],
                "velocity": _vec(*(float(c) for c in velocity)),
                "cause": str(cause),
            },
        )

    def close(self) -> None:
        """Finish the MCAP summary and close the file."""
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def save_run_mcap(result: Any, path: str | Path, rate_hz: float | None = None) -> dict[str, int]:
    """Write a :class:`~mpc4wis.sim.result.RunResult` with its log as MCAP.

    Parameters
    ----------
    result
        A run made with its log.
    path
        Output file.
    rate_hz
        Write the 100 Hz streams at this rate instead (None: every control tick).

    Returns
    -------
    dict
        Messages written per topic.
    """
    log = getattr(result, "log", None)
    if log is None:
        raise ConfigurationError("result: the run has no log; run it with its log kept")
    t = np.asarray(log.t_s)
    names = _wheel_names(result, log.steer_rad.shape[1])
    with McapRecorder(path, names) as rec:
        for k in log.every(rate_hz):
            tk = float(t[k])
            rec.odometry("/ground_truth/odom", tk, log.pose[k], log.velocity_actual[k])
            rec.odometry("/localization/odom", tk, log.pose_estimate[k], log.velocity_actual[k])
            rec.twist("/cmd_vel", tk, log.velocity_commanded[k])
            rec.twist("/cmd_vel_planned", tk, log.velocity_planned[k])
            rec.joints(tk, log.steer_rad[k], None, log.speed_rad_s[k])
        for ev in result.events:
            rec.event(ev.t_s, ev.wheels, ev.from_branches, ev.to_branches, ev.velocity, ev.cause)
        return dict(rec.counts)


def _wheel_names(result: Any, n: int) -> list[str]:
    names = getattr(getattr(result, "robot", None), "wheel_names", None)
    if names and len(names) == n:
        return list(names)
    if n == 4:
        return ["front_left", "rear_left", "rear_right", "front_right"]
    return [f"wheel_{i}" for i in range(n)]


@dataclass(frozen=True)
class RecordedMessage:
    """One decoded message of a recording."""

    topic: str
    log_time_ns: int
    message: Any


def read_mcap(path: str | Path) -> Iterator[RecordedMessage]:
    """Yield every message of an MCAP file decoded (in log-time order)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with Path(path).open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=True
        ):
            yield RecordedMessage(channel.topic, int(message.log_time), decoded)
