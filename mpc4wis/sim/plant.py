"""The simulated drive: steering actuators, drive motors, wheel-ground contact and the pose.

Per wheel the plant models

* a **steering actuator**: a brushed DC motor (armature inductance and resistance, rotor
  inertia; normalised so that full duty gives the no-load speed) under a PID position loop
  with a filtered derivative. Motor and controller are built as python-control state-space
  systems and discretised once with :func:`control.c2d` (zero-order hold) at
  ``PlantSettings.physics_dt_s``; the time loop is a vectorised state-space recursion over
  all wheels with the duty saturated between controller and motor, conditional integration
  (anti-windup), a rate limit at ``Robot.max_steer_rate_rad_s`` and inelastic mechanical
  hard stops at the steering limits;
* a **drive motor**: a first-order lag on the wheel speed with an acceleration limit and a
  speed limit at ``Robot.max_wheel_speed_rad_s``;
* the **contact**: each wheel's contact velocity is its rolling velocity plus seeded slip
  noise; the body moves with their least-squares rigid-body fit
  (:func:`mpc4wis.model.forward_kinematics`), and the residual of every wheel against the fit
  is its scrub rate, integrated into ``PlantState.scrub_m``.

The pose is integrated in the world frame with the midpoint heading of every physics step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import control
import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_fields
from mpc4wis.geometry import FloatArray, wrap_angle
from mpc4wis.model import Robot, WheelCommand

__all__ = ["Plant", "PlantSettings", "PlantState"]


@dataclass(frozen=True)
class PlantSettings:
    """Actuator, contact and noise parameters of the simulated drive.

    The body-level limits of the paper's robot (0.5 m/s, 1.0 rad/s, 1.0 m/s², 2.0 rad/s²,
    steering rate 3.0 rad/s) live in :class:`mpc4wis.model.Robot`; the plant takes the
    steering rate and wheel-speed limits from there and everything else from here.

    Parameters
    ----------
    physics_dt_s
        Physics step in [s] (1-2 ms); :meth:`Plant.step` splits its period into steps of at
        most this length.
    steer_motor_mech_time_constant_s
        Mechanical time constant ``J R / (K_t K_e)`` of the steering motor (with gearbox and
        wheel inertia) in [s].
    steer_motor_elec_time_constant_s
        Electrical time constant ``L / R`` of the steering motor in [s].
    steer_no_load_speed_factor
        No-load steering speed at full duty as a multiple of ``Robot.max_steer_rate_rad_s``;
        above 1 the motor has headroom and the rate limit is the controller's rate clamp.
    steer_kp_1_s
        Proportional gain of the position loop, as steering speed demand per error, [1/s].
    steer_ki_1_s2
        Integral gain in [1/s²]; small, because the model has no steady load torque and a
        large integrator only adds overshoot and a slow tail.
    steer_kd
        Derivative gain (speed demand per error rate, dimensionless).
    steer_derivative_filter_s
        Time constant of the derivative filter in [s].
    drive_time_constant_s
        Time constant of the drive-speed loop (first-order lag) in [s].
    drive_max_accel_m_s2
        Largest wheel rim acceleration in [m/s²]. None = the largest wheel acceleration the
        robot's ``max_body_accel`` can ask for (norm of the linear limits plus the yaw limit
        times the farthest wheel's lever arm), so that a command within the body limits is
        never clipped by the drive.
    steer_duty_noise_std
        Standard deviation of a white disturbance on the steering duty (cogging, load
        torque) per physics step, as a fraction of full duty.
    drive_speed_noise_std_rad_s
        Standard deviation of the white noise on each drive speed in [rad/s].
    slip_longitudinal_std
        Standard deviation of the relative longitudinal slip of each contact velocity.
    slip_lateral_std
        Standard deviation of the lateral slip of each contact velocity, relative to its speed.
    slip_floor_m_s
        Absolute slip-noise floor in [m/s] per axis (creep while the wheels barely turn).
    steer_rate_scale
        The steering actuator's rate limit as a multiple of ``Robot.max_steer_rate_rad_s``
        (below 1: a drive slower than the planners believe, as on a loaded physical robot).
    linear_fast_path
        While no saturation, clamp or hard stop acts during a control period the steering
        loop is linear and :meth:`Plant.step` solves it in closed form (the same numbers as
        the step-by-step recursion, several times faster); False always steps one physics
        step at a time (for checks and profiling).
    """

    physics_dt_s: float = 0.002
    steer_motor_mech_time_constant_s: float = 0.03
    steer_motor_elec_time_constant_s: float = 0.002
    steer_no_load_speed_factor: float = 1.5
    steer_kp_1_s: float = 25.0
    steer_ki_1_s2: float = 2.0
    steer_kd: float = 0.4
    steer_derivative_filter_s: float = 0.01
    drive_time_constant_s: float = 0.05
    drive_max_accel_m_s2: float | None = None
    steer_duty_noise_std: float = 0.01
    drive_speed_noise_std_rad_s: float = 0.05
    slip_longitudinal_std: float = 0.01
    slip_lateral_std: float = 0.005
    slip_floor_m_s: float = 0.0005
    steer_rate_scale: float = 1.0
    linear_fast_path: bool = True

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "physics_dt_s",
                "steer_motor_mech_time_constant_s",
                "steer_motor_elec_time_constant_s",
                "steer_no_load_speed_factor",
                "steer_kp_1_s",
                "steer_derivative_filter_s",
                "drive_time_constant_s",
                "steer_rate_scale",
            ),
        )
        if self.physics_dt_s > 0.01:
            raise ConfigurationError(
                f"physics_dt_s: {self.physics_dt_s} s is too coarse for the actuator models; "
                "use 0.001-0.002 s"
            )
        check_fields(
            self,
            non_negative=(
                "steer_ki_1_s2",
                "steer_kd",
                "steer_duty_noise_std",
                "drive_speed_noise_std_rad_s",
                "slip_longitudinal_std",
                "slip_lateral_std",
                "slip_floor_m_s",
            ),
        )
        accel = self.drive_max_accel_m_s2
        if accel is not None and not (math.isfinite(accel) and accel > 0):
            raise ConfigurationError(
                f"drive_max_accel_m_s2: must be positive or None (derived), got {accel!r}"
            )

    @classmethod
    def noiseless(cls, **overrides: Any) -> PlantSettings:
        """Return settings with every noise source switched off (and ``overrides``)."""
        values: dict[str, Any] = {
            "steer_duty_noise_std": 0.0,
            "drive_speed_noise_std_rad_s": 0.0,
            "slip_longitudinal_std": 0.0,
            "slip_lateral_std": 0.0,
            "slip_floor_m_s": 0.0,
        }
        values.update(overrides)
        return cls(**values)


@dataclass(frozen=True)
class PlantState:
    """A snapshot of the simulated drive (arrays are read-only copies).

    Attributes
    ----------
    t_s
        Simulation time in [s].
    pose
        (3,) world pose ``(x, y, yaw)`` in [m, m, rad], yaw wrapped to (-π, π].
    body_velocity
        (3,) actual body velocity ``(vx, vy, wz)`` in the body frame: the least-squares fit
        of the wheel contact velocities.
    steer_rad
        (N,) actual steering angles in [rad].
    steer_rate_rad_s
        (N,) actual steering rates in [rad/s].
    speed_rad_s
        (N,) actual drive speeds in [rad/s].
    scrub_m
        Integrated scrub in [m]: the sum over wheels of the forward-kinematics residual
        speed times the time step.
    """

    t_s: float
    pose: FloatArray
    body_velocity: FloatArray
    steer_rad: FloatArray
    steer_rate_rad_s: FloatArray
    speed_rad_s: FloatArray
    scrub_m: float


def command_arrays(command: WheelCommand, n_wheels: int) -> tuple[FloatArray, FloatArray]:
    """Return a wheel command's steering angles and speeds (each (N,)), checked.

    Raises
    ------
    ConfigurationError
        Not a command of ``n_wheels`` finite angles and speeds.
    """
    try:
        steer = np.asarray(command[0], dtype=np.float64)
        speed = np.asarray(command[1], dtype=np.float64)
    except (TypeError, ValueError, IndexError) as exc:
        raise ConfigurationError(
            f"command: expected a WheelCommand(steer_rad, speed_rad_s), got {command!r}"
        ) from exc
    if steer.shape != (n_wheels,) or speed.shape != (n_wheels,):
        raise ConfigurationError(
            f"command: steer_rad and speed_rad_s need {n_wheels} values each, got shapes "
            f"{steer.shape} and {speed.shape}"
        )
    if not (np.isfinite(steer).all() and np.isfinite(speed).all()):
        raise ConfigurationError(
            "command: steer_rad / speed_rad_s contain NaN or infinite values; the motion "
            "controller must never emit them"
        )
    return steer, speed


def initial_steer(
    initial_steer_rad: ArrayLike | None, lo: FloatArray, hi: FloatArray
) -> FloatArray:
    """Return a plant's steering angles at t = 0 (None: 0 clipped into each range), checked.

    Raises
    ------
    ConfigurationError
        Not one finite angle per wheel, or one outside its range.
    """
    n = len(lo)
    if initial_steer_rad is None:
        return np.clip(0.0, lo, hi)
    steer0 = np.asarray(initial_steer_rad, dtype=np.float64)
    if steer0.shape != (n,) or not np.all(np.isfinite(steer0)):
        raise ConfigurationError(
            f"initial_steer_rad: expected {n} finite angles, got {initial_steer_rad!r}"
        )
    if np.any(steer0 < lo - 1e-9) or np.any(steer0 > hi + 1e-9):
        raise ConfigurationError(
            "initial_steer_rad: every angle must lie within the wheel's steering limits; "
            "clip it into [steer_min_rad, steer_max_rad]"
        )
    return np.clip(steer0, lo, hi)


def initial_pose_array(initial_pose: ArrayLike) -> FloatArray:
    """Return a plant's start pose ``(x, y, yaw)`` as an array, checked.

    Raises
    ------
    ConfigurationError
        Not three finite numbers.
    """
    pose = np.asarray(initial_pose, dtype=np.float64)
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ConfigurationError(
            f"initial_pose: expected 3 finite numbers (x, y, yaw), got {initial_pose!r}"
        )
    return pose


def body_limit_wheel_accel_m_s2(robot: Robot) -> float:
    """Return the largest wheel rim acceleration the robot's body limits ask for [m/s²].

    The norm of the linear limits plus the yaw limit times the farthest wheel's lever
    arm: a drive that accelerates this fast never clips a command within the limits.
    """
    lever = float(np.max(np.linalg.norm(robot.wheel_positions_m, axis=1)))
    acc = robot.max_body_accel
    return float(math.hypot(acc[0], acc[1]) + acc[2] * lever)


def read_only(values: ArrayLike) -> FloatArray:
    """Return a read-only float copy."""
    out = np.array(values, dtype=np.float64)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class _Discrete:
    """The zero-order-hold matrices of one physics step, in the stacked affine form.

    The per-wheel state is ``z = [theta, omega, i, xi, xd]`` (motor angle, speed and
    normalised current; PID integral and derivative-filter states). With the set-point
    ``r`` and the saturated duty ``u`` one physics step is ``z' = A z + b_r r + b_u u`` and
    the controller's speed demand is ``c_z . z + d_r r``.
    """

    dt_s: float
    a: FloatArray  # (5, 5)
    b_r: FloatArray  # (5, 1)
    b_u: FloatArray  # (5, 1)
    c_z: FloatArray  # (5,)
    d_r: float
    closed_loop: FloatArray  # (5, 5): A + b_u c_z / w0 (no saturation)
    closed_loop_r: FloatArray  # (5,): b_r + b_u d_r / w0
    drive_alpha: float  # speed <- speed + alpha (cmd - speed)


@dataclass(frozen=True)
class _Horizon:
    """Stacked powers of the closed loop over ``n`` physics steps (the linear fast path)."""

    powers: FloatArray  # (n*5, 5): A_cl^k, k = 1..n
    ref_gain: FloatArray  # (n*5, 1): sum_{j<k} A_cl^j g_r
    noise_gain: FloatArray  # (n*5, n): A_cl^(k-1-j) b_u for j < k
    drive_decay: FloatArray  # (n + 1, 1): (1 - alpha)^k, k = 0..n


class Plant:
    """The simulated drive, stepped at the control period.

    Parameters
    ----------
    robot
        The drive (geometry, steering limits and rate, wheel radius and speed limit).
    settings
        Actuator, contact and noise parameters (None = :class:`PlantSettings` defaults).
    seed
        Seed of the noise generator; the same seed gives the same trajectory.
    initial_pose
        World pose ``(x, y, yaw)`` at t = 0 in [m, m, rad].
    initial_steer_rad
        (N,) steering angles at t = 0 (defaults to 0 clipped into each range).
    """

    def __init__(
        self,
        robot: Robot,
        settings: PlantSettings | None = None,
        seed: int = 0,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        initial_steer_rad: ArrayLike | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
        settings = PlantSettings() if settings is None else settings
        if not isinstance(settings, PlantSettings):
            raise ConfigurationError(f"settings: expected PlantSettings, got {type(settings)!r}")
        self.robot = robot
        self.settings = settings
        self.seed = int(seed)
        n = robot.n_wheels
        self._n = n
        self._rng = np.random.default_rng(self.seed)
        pose = initial_pose_array(initial_pose)
        self._lo = np.array(robot.steer_min_rad, dtype=np.float64)
        self._hi = np.array(robot.steer_max_rad, dtype=np.float64)
        steer0 = initial_steer(initial_steer_rad, self._lo, self._hi)
        # Limits and constants used in the loop.
        self._max_rate = float(robot.max_steer_rate_rad_s) * settings.steer_rate_scale
        self._no_load_rad_s = self._max_rate * settings.steer_no_load_speed_factor
        self._max_speed = float(robot.max_wheel_speed_rad_s)
        self._radius = float(robot.wheel_radius_m)
        accel_m_s2 = settings.drive_max_accel_m_s2
        if accel_m_s2 is None:
            accel_m_s2 = body_limit_wheel_accel_m_s2(robot)
        self.drive_max_accel_rad_s2 = accel_m_s2 / self._radius
        # The least-squares fit of model.forward_kinematics: v = pinv(M) u, with the stacked
        # (2N, 3) contact matrix M; the columns of pinv interleave x0, y0, x1, y1, ...
        pinv = np.linalg.pinv(robot.contact_matrix.reshape(-1, 3))
        self._pinv_x = np.ascontiguousarray(pinv[:, 0::2].T)  # (N, 3)
        self._pinv_y = np.ascontiguousarray(pinv[:, 1::2].T)
        contact = robot.contact_matrix  # (N, 2, 3)
        self._contact_x = np.ascontiguousarray(contact[:, 0, :].T)  # (3, N)
        self._contact_y = np.ascontiguousarray(contact[:, 1, :].T)
        self._noisy = any(
            getattr(settings, k) > 0
            for k in (
                "steer_duty_noise_std",
                "drive_speed_noise_std_rad_s",
                "slip_longitudinal_std",
                "slip_lateral_std",
                "slip_floor_m_s",
            )
        )
        self._discrete: dict[float, _Discrete] = {}
        self._horizons: dict[tuple[float, int], _Horizon] = {}
        #: How many control periods took the exact linear fast path / the saturating loop.
        self.fast_steps = 0
        self.loop_steps = 0
        self._default = self._discretise(settings.physics_dt_s)
        # State.
        self._t_s = 0.0
        self._x = float(pose[0])
        self._y = float(pose[1])
        self._yaw = wrap_angle(float(pose[2]))
        self._z = np.zeros((5, n))  # theta, omega, current, PID integral, PID filter
        self._z[0] = steer0
        self._speed_state = np.zeros(n)  # drive speeds without the ripple noise
        self._speed = np.zeros(n)
        self._body = np.zeros(3)
        self._scrub_m = 0.0
        self._state: PlantState | None = None

    # -- discretisation ----------------------------------------------------------------------
    def _discretise(self, dt_s: float) -> _Discrete:
        """Return (and cache) the zero-order-hold matrices for a physics step of ``dt_s``."""
        key = round(dt_s, 12)
        cached = self._discrete.get(key)
        if cached is not None:
            return cached
        s = self.settings
        tau_m = s.steer_motor_mech_time_constant_s
        tau_e = s.steer_motor_elec_time_constant_s
        w0 = self._no_load_rad_s
        # Normalised DC motor, states [theta, omega, i], input duty u in [-1, 1]:
        #   theta' = omega;  omega' = (w0 / tau_m) i;  tau_e i' = u - i - omega / w0.
        motor = control.ss(
            [[0.0, 1.0, 0.0], [0.0, 0.0, w0 / tau_m], [0.0, -1.0 / (w0 * tau_e), -1.0 / tau_e]],
            [[0.0], [0.0], [1.0 / tau_e]],
            np.eye(3),
            np.zeros((3, 1)),
        )
        # PID on the position error e with a filtered derivative, output = speed demand:
        #   xi' = e;  xd' = (e - xd) / tf;  out = kp e + ki xi + kd (e - xd) / tf.
        tf = s.steer_derivative_filter_s
        pid = control.ss(
            [[0.0, 0.0], [0.0, -1.0 / tf]],
            [[1.0], [1.0 / tf]],
            [[s.steer_ki_1_s2, -s.steer_kd / tf]],
            [[s.steer_kp_1_s + s.steer_kd / tf]],
        )
        drive = control.ss(
            [[-1.0 / s.drive_time_constant_s]], [[1.0 / s.drive_time_constant_s]], [[1.0]], [[0.0]]
        )
        md = control.c2d(motor, dt_s, method="zoh")
        cd = control.c2d(pid, dt_s, method="zoh")
        dd = control.c2d(drive, dt_s, method="zoh")
        am, bm = np.asarray(md.A, dtype=np.float64), np.ravel(md.B).astype(np.float64)
        ac, bc = np.asarray(cd.A, dtype=np.float64), np.ravel(cd.B).astype(np.float64)
        cc, dc = np.ravel(cd.C).astype(np.float64), float(np.ravel(cd.D)[0])
        # Stack motor and controller; the error r - theta is affine in the state.
        a = np.zeros((5, 5))
        a[:3, :3] = am
        a[3:, 3:] = ac
        a[3:, 0] = -bc
        b_r = np.concatenate([np.zeros(3), bc])
        b_u = np.concatenate([bm, np.zeros(2)])
        c_z = np.concatenate([[-dc], np.zeros(2), cc])
        inv_w0 = 1.0 / w0
        out = _Discrete(
            dt_s=dt_s,
            a=a,
            b_r=b_r[:, None].copy(),
            b_u=b_u[:, None].copy(),
            c_z=c_z,
            d_r=dc,
            closed_loop=a + np.outer(b_u, c_z) * inv_w0,
            closed_loop_r=b_r + b_u * dc * inv_w0,
            drive_alpha=float(1.0 - np.ravel(dd.A)[0]),
        )
        self._discrete[key] = out
        return out

    def _horizon(self, d: _Discrete, n: int) -> _Horizon:
        """Return (and cache) the stacked closed-loop powers for ``n`` steps of ``d``."""
        key = (round(d.dt_s, 12), n)
        cached = self._horizons.get(key)
        if cached is not None:
            return cached
        acl, g = d.closed_loop, d.closed_loop_r
        powers = [np.eye(5)]
        for _ in range(n):
            powers.append(acl @ powers[-1])
        stacked = np.vstack(powers[1:])
        ref_gain = np.zeros((n * 5, 1))
        acc = np.zeros(5)
        noise_gain = np.zeros((n * 5, n))
        bu = d.b_u[:, 0]
        for k in range(1, n + 1):
            acc = acl @ acc + g
            ref_gain[(k - 1) * 5 : k * 5, 0] = acc
            for j in range(k):
                noise_gain[(k - 1) * 5 : k * 5, j] = powers[k - 1 - j] @ bu
        decay = (1.0 - d.drive_alpha) ** np.arange(n + 1, dtype=np.float64)
        out = _Horizon(stacked, ref_gain, noise_gain, decay[:, None].copy())
        self._horizons[key] = out
        return out

    # -- state -----------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """The present :class:`PlantState`."""
        if self._state is None:
            self._state = PlantState(
                t_s=self._t_s,
                pose=read_only(np.array([self._x, self._y, self._yaw])),
                body_velocity=read_only(self._body),
                steer_rad=read_only(self._z[0]),
                steer_rate_rad_s=read_only(self._z[1]),
                speed_rad_s=read_only(self._speed),
                scrub_m=self._scrub_m,
            )
        return self._state

    def _command(self, command: WheelCommand) -> tuple[FloatArray, FloatArray]:
        return command_arrays(command, self._n)

    # -- time step -------------------------------------------------------------------------
    def step(self, command: WheelCommand, dt_s: float) -> PlantState:
        """Hold ``command`` for ``dt_s`` seconds and return the new state.

        Parameters
        ----------
        command
            Steering set-points [rad] (the actuator stops at its limits whatever it is asked)
            and drive-speed set-points [rad/s] (clipped at ``Robot.max_wheel_speed_rad_s``).
        dt_s
            Duration in [s], e.g. the 10 ms control period; split into equal physics steps
            of at most ``PlantSettings.physics_dt_s``.
        """
        if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0):
            raise ConfigurationError(f"dt_s: must be a positive finite duration, got {dt_s!r}")
        steer_ref, speed_ref = self._command(command)
        physics = self.settings.physics_dt_s
        n_sub = max(1, math.ceil(dt_s / physics - 1e-9))
        h = dt_s / n_sub
        disc = self._default if abs(h - physics) < 1e-12 else self._discretise(h)
        self._integrate(
            steer_ref, np.clip(speed_ref, -self._max_speed, self._max_speed), disc, n_sub
        )
        self._t_s += dt_s
        self._state = None
        return self.state

    def _integrate(
        self, steer_ref: FloatArray, speed_ref: FloatArray, d: _Discrete, n: int
    ) -> None:
        """Advance the state by ``n`` physics steps of ``d.dt_s`` holding the set-points."""
        s = self.settings
        h = d.dt_s
        noise = self._rng.standard_normal((6, n, self._n)) if self._noisy else None
        duty_noise = (
            None
            if noise is None or s.steer_duty_noise_std == 0
            else (s.steer_duty_noise_std * noise[0])
        )
        horizon = self._horizon(d, n)
        thetas = (
            self._steer_linear(steer_ref, d, horizon, duty_noise) if s.linear_fast_path else None
        )
        if thetas is None:
            thetas = self._steer_loop(steer_ref, d, n, duty_noise)
            self.loop_steps += 1
        else:
            self.fast_steps += 1
        speeds = self._drive(speed_ref, d, horizon, n)
        if noise is not None and s.drive_speed_noise_std_rad_s > 0:
            speeds = speeds.copy()
            speeds[1:] += s.drive_speed_noise_std_rad_s * noise[1]
        self._speed = speeds[-1]
        # Contact velocities over every physics step (midpoint angle and speed) + slip.
        mid = 0.5 * (thetas[:-1] + thetas[1:])
        lin = (0.5 * self._radius) * (speeds[:-1] + speeds[1:])
        c, sn = np.cos(mid), np.sin(mid)
        if noise is not None:
            along = lin * (1.0 + s.slip_longitudinal_std * noise[2])
            lateral = np.abs(lin) * (s.slip_lateral_std * noise[3])
            ux = along * c - lateral * sn + s.slip_floor_m_s * noise[4]
            uy = along * sn + lateral * c + s.slip_floor_m_s * noise[5]
        else:
            ux = lin * c
            uy = lin * sn
        body = ux @ self._pinv_x + uy @ self._pinv_y  # (n, 3) least-squares fit
        rx = ux - body @ self._contact_x
        ry = uy - body @ self._contact_y
        self._scrub_m += float(np.sqrt(rx * rx + ry * ry).sum()) * h
        # Pose in the world frame with the midpoint heading of every physics step.
        wz = body[:, 2]
        yaw_end = self._yaw + h * np.cumsum(wz)
        yaw_mid = yaw_end - 0.5 * h * wz
        cm, sm = np.cos(yaw_mid), np.sin(yaw_mid)
        vx, vy = body[:, 0], body[:, 1]
        self._x += h * float(np.dot(vx, cm) - np.dot(vy, sm))
        self._y += h * float(np.dot(vx, sm) + np.dot(vy, cm))
        self._yaw = wrap_angle(float(yaw_end[-1]))
        self._body = body[-1].copy()

    def _steer_linear(
        self,
        steer_ref: FloatArray,
        d: _Discrete,
        horizon: _Horizon,
        duty_noise: FloatArray | None,
    ) -> FloatArray | None:
        """Return the angles (n+1, N) if no saturation, stop or clamp acts, else None.

        Without saturation the loop is linear and ``n`` steps are three matrix products;
        the result equals the step-by-step recursion whenever it is accepted.
        """
        z0 = self._z
        n = horizon.drive_decay.shape[0] - 1
        stacked = horizon.powers @ z0 + horizon.ref_gain * steer_ref
        if duty_noise is not None:
            stacked += horizon.noise_gain @ duty_noise
        zs = stacked.reshape(n, 5, self._n)
        before = np.concatenate([z0[None], zs[:-1]])  # the state at the start of each step
        demand = d.c_z @ before + d.d_r * steer_ref  # (n, N)
        max_rate = self._max_rate
        if np.abs(demand).max() > max_rate:
            return None
        if duty_noise is not None and np.abs(demand / self._no_load_rad_s + duty_noise).max() > 1:
            return None
        theta = zs[:, 0]
        if ((theta <= self._lo) | (theta >= self._hi)).any():
            return None
        if np.abs(zs[:, 1]).max() > max_rate:
            return None
        thetas = np.concatenate([z0[:1], theta])
        # Plain slicing: np.diff's Python wrapper costs more than the arithmetic here.
        if np.abs(thetas[1:] - thetas[:-1]).max() > max_rate * d.dt_s:
            return None
        self._z = zs[-1].copy()
        return thetas

    def _steer_loop(
        self, steer_ref: FloatArray, d: _Discrete, n: int, duty_noise: FloatArray | None
    ) -> FloatArray:
        """Step the steering actuators one physics step at a time with all saturations."""
        z = self._z
        lo, hi = self._lo, self._hi
        max_rate = self._max_rate
        max_step = max_rate * d.dt_s
        inv_w0 = 1.0 / self._no_load_rad_s
        a, b_u, c_z = d.a, d.b_u, d.c_z
        ref_term = d.b_r * steer_ref
        demand_ref = d.d_r * steer_ref
        thetas = np.empty((n + 1, self._n))
        thetas[0] = z[0]
        for k in range(n):
            demand = c_z @ z + demand_ref
            saturated = np.abs(demand) > max_rate
            duty = np.clip(demand, -max_rate, max_rate) * inv_w0  # the rate limit
            if duty_noise is not None:
                duty = np.clip(duty + duty_noise[k], -1.0, 1.0)
            new = a @ z + ref_term + b_u * duty
            # Rate clamp, then inelastic hard stops at the steering limits.
            theta = z[0] + np.clip(new[0] - z[0], -max_step, max_step)
            np.clip(new[1], -max_rate, max_rate, out=new[1])
            at_stop = (theta <= lo) | (theta >= hi)
            if at_stop.any():
                theta = np.clip(theta, lo, hi)
                new[1:3, at_stop] = 0.0
            new[0] = theta
            hold = saturated | at_stop  # conditional integration (anti-windup)
            if hold.any():
                new[3, hold] = z[3, hold]
            z = new
            thetas[k + 1] = theta
        self._z = z
        return thetas

    def _drive(self, speed_ref: FloatArray, d: _Discrete, horizon: _Horizon, n: int) -> FloatArray:
        """Return the drive speeds (n+1, N) at the physics steps' boundaries."""
        s0 = self._speed_state
        dv_max = self.drive_max_accel_rad_s2 * d.dt_s
        gap = s0 - speed_ref
        if d.drive_alpha * float(np.abs(gap).max()) <= dv_max:
            speeds: FloatArray = speed_ref + horizon.drive_decay * gap  # exact lag solution
        else:
            speeds = np.empty((n + 1, self._n))
            speeds[0] = s0
            speed = s0
            for k in range(n):
                speed = speed + np.clip(d.drive_alpha * (speed_ref - speed), -dv_max, dv_max)
                speeds[k + 1] = speed
        self._speed_state = speeds[-1].copy()
        return speeds
