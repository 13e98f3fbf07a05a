"""Compiled kernels of the MuJoCo plant's control period (numba), each with a numpy twin.

A period of the plant is five MuJoCo steps of ~20 µs and, around them, a few dozen small
numpy calls whose dispatch costs more than their arithmetic. The kernels do that
arithmetic in one compiled call each:

:func:`ramp_controls`
    the steering and wheel-speed set-points of every sub-step (clipped into the ranges,
    ramped at the rate and acceleration limits), twin of :func:`ramp_controls_reference`;
:func:`slip_speeds`
    each wheel's contact-point slip speed after every sub-step, twin of
    :func:`slip_speeds_reference`.

Both evaluate the same expressions in the same order as their twins (no fused
multiply-add: numba's default is IEEE arithmetic). The ramps agree bit for bit; the slip
too where numpy's sin, cos and atan2 are the C library's (as here: the MuJoCo records in
``docs/`` were made with the twins and are reproduced exactly), to the last bit where
numpy uses its own SIMD versions (AVX-512).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from mpc4wis.geometry import FloatArray

__all__ = [
    "ramp_controls",
    "ramp_controls_reference",
    "slip_speeds",
    "slip_speeds_reference",
]


@njit(cache=True, nogil=True)
def ramp_controls(
    steer_set: FloatArray,
    speed_set: FloatArray,
    steer_ref: FloatArray,
    speed_ref: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    max_speed: float,
    steps: FloatArray,
    rate: float,
    accel: float,
    out: FloatArray,
) -> None:  # pragma: no cover - compiled
    """Write the set-points (n_sub, 2N) of every sub-step into ``out``: steering, speeds.

    ``steps`` (n_sub,) are the sub-steps' times ``k h`` in [s]; a set-point moves from
    its last value toward the clipped reference by at most ``steps[k] * rate`` (steering,
    [rad/s]) or ``steps[k] * accel`` (speed, [rad/s²]).
    """
    n = steer_set.shape[0]
    for i in range(n):
        target = min(max(steer_ref[i], lo[i]), hi[i])
        gap = target - steer_set[i]
        target_w = min(max(speed_ref[i], -max_speed), max_speed)
        gap_w = target_w - speed_set[i]
        for k in range(steps.shape[0]):
            reach = steps[k] * rate
            out[k, i] = steer_set[i] + min(max(gap, -reach), reach)
            reach_w = steps[k] * accel
            out[k, n + i] = speed_set[i] + min(max(gap_w, -reach_w), reach_w)


def ramp_controls_reference(
    steer_set: FloatArray,
    speed_set: FloatArray,
    steer_ref: FloatArray,
    speed_ref: FloatArray,
    lo: FloatArray,
    hi: FloatArray,
    max_speed: float,
    steps: FloatArray,
    rate: float,
    accel: float,
) -> FloatArray:
    """Return the set-points (n_sub, 2N) of :func:`ramp_controls`, in numpy."""
    k = steps[:, None]
    target = np.minimum(np.maximum(steer_ref, lo), hi)
    reach = k * rate
    steer = steer_set + np.minimum(np.maximum(target - steer_set, -reach), reach)
    target = np.minimum(np.maximum(speed_ref, -max_speed), max_speed)
    reach = k * accel
    speed = speed_set + np.minimum(np.maximum(target - speed_set, -reach), reach)
    return np.hstack([steer, speed])


@njit(cache=True, nogil=True)
def slip_speeds(
    qpos: FloatArray,
    qvel: FloatArray,
    px: FloatArray,
    py: FloatArray,
    steer_q: np.ndarray,
    drive_v: np.ndarray,
    radius: float,
    out: FloatArray,
) -> None:  # pragma: no cover - compiled
    """Write each wheel's contact-point slip speed (K, N) [m/s] after every sub-step.

    ``qpos`` (K, nq) and ``qvel`` (K, nv) are the states after K steps (a free joint
    first: position, quaternion; linear, angular velocity); ``px``, ``py`` the wheels'
    body-frame positions [m]; ``steer_q`` and ``drive_v`` the steering angles' and wheel
    speeds' addresses. The wheel centre moves with the chassis (``v + ω × r``), the
    contact point with it less the rolling velocity along the wheel's heading.
    """
    for k in range(qpos.shape[0]):
        w, qx, qy, qz = qpos[k, 3], qpos[k, 4], qpos[k, 5], qpos[k, 6]
        yaw = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy, wz = qvel[k, 0], qvel[k, 1], qvel[k, 5]
        for i in range(px.shape[0]):
            heading = yaw + qpos[k, steer_q[i]]
            roll = radius * qvel[k, drive_v[i]]
            sx = vx - wz * (s * px[i] + c * py[i]) - roll * math.cos(heading)
            sy = vy + wz * (c * px[i] - s * py[i]) - roll * math.sin(heading)
            out[k, i] = math.sqrt(sx * sx + sy * sy)


def slip_speeds_reference(
    qpos: FloatArray,
    qvel: FloatArray,
    px: FloatArray,
    py: FloatArray,
    steer_q: np.ndarray,
    drive_v: np.ndarray,
    radius: float,
) -> FloatArray:
    """Return the slip speeds (K, N) of :func:`slip_speeds`, in numpy."""
    w, qx, qy, qz = qpos[:, 3], qpos[:, 4], qpos[:, 5], qpos[:, 6]
    yaw = np.arctan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))[:, None]
    c, s = np.cos(yaw), np.sin(yaw)
    wz = qvel[:, 5:6]
    heading = yaw + qpos[:, steer_q]
    roll = radius * qvel[:, drive_v]
    sx = qvel[:, 0:1] - wz * (s * px + c * py) - roll * np.cos(heading)
    sy = qvel[:, 1:2] + wz * (c * px - s * py) - roll * np.sin(heading)
    out: FloatArray = np.sqrt(sx * sx + sy * sy)
    return out
