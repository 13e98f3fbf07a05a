"""The motion controller and the flip manager: body velocity -> wheel commands at 100 Hz.

A wheel's *branch* is state: on the forward branch (+1) it points along its contact
velocity, on the reversed branch (-1) against it with a negative drive speed. A body
velocity outside the smooth set of the present branch vector
(:func:`mpc4wis.constraints.smooth_set`) cannot be realised without a **flip**: a wheel
swings its steering by about π to the other branch. Doing that while the robot moves makes
the wheels fight the motion, so the :class:`FlipManager` runs the paper's recovery as a
state machine::

    TRACKING -> STOPPING -> REPOSITIONING -> RESUMING -> TRACKING

STOPPING decelerates the body velocity within ``Robot.max_body_accel`` to rest with the
wheels on their old branches; REPOSITIONING steers every wheel to its new orientation at
zero drive speed until the measured angles are within a tolerance; RESUMING ramps the
velocity up to the command. Every such stop is one :class:`DiscontinuityEvent`, the
paper's metric. ``wheel_flips`` counts every flip of every wheel, including flips at rest
(which need no stop and are no event), so no planner can hide a flip behind a deliberate
stop.

Flips and drive reversals
    A branch change of a wheel is classified by how far its steering target moves. When
    the target swings by more than ``FlipSettings.flip_swing_rad`` (π/2) the wheel
    re-orients: that is a flip. When it moves less, the contact velocity itself has turned
    round (it passed through or near zero, e.g. the robot goes from forward to backward):
    the steering stays put and only the drive direction reverses, which is smooth. The
    branch label changes in both cases (the smooth set is defined for the new labels); only
    flips count and only flips while moving stop the robot. A crossing of a steering limit
    always swings the target by π and so is always a flip. A wheel whose range is 2π or
    more keeps its branch at its hard stop but must turn the long way round: a swing of
    more than ``π + flip_swing_rad`` on the same branch (a *wrap*) is a flip as well.
    ``drive_reversals`` counts the branch changes that are not flips.

Policies
    ``"basic"``: eq. (5) (`steerLimit2`), keep atan2's angle when it is within the limits,
    else flip it by π. ``"shortest"``: baseline-2, the valid orientation nearest the present
    steering. ``"sticky"``: keep every wheel's branch while the command stays in the smooth
    set of the present branches; otherwise flip only the wheels that cannot realise it (or
    switch to ``requested_branches`` when the planner asks for a branch vector that
    realises the command).

Thrash guard
    The paper's baseline-1 failure: the planner keeps issuing velocities on both sides of a
    discontinuity and the wheels flip back and forth. With ``FlipSettings.thrash_guard``,
    after ``thrash_max_flips`` flip decisions within ``thrash_window_s`` the branches are
    held for ``thrash_hold_s``: a command outside the smooth set is replaced by the nearest
    velocity inside it (exact projection onto the smooth set's convex cones). The paper's
    baselines have no such guard: use ``FlipSettings(thrash_guard=False)`` to reproduce
    them.

Every output is within the limits: angles inside ``[steer_min_rad, steer_max_rad]``,
drive speeds within ``Robot.max_wheel_speed_rad_s`` (the body velocity is scaled down
uniformly when a wheel would exceed it, and to ``Robot.max_body_velocity``), never NaN. A
NaN or infinite command is treated as a command to stop (decelerated within the limits)
and counted in ``invalid_commands``.
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.constraints import smooth_set
from mpc4wis.errors import ConfigurationError, check_fields, check_flags
from mpc4wis.geometry import FloatArray
from mpc4wis.model import (
    POLICIES,
    SINGULAR_SPEED_M_S,
    Robot,
    WheelCommand,
    flip_mask,
    wheel_kinematics,
)

__all__ = [
    "POLICIES",
    "DiscontinuityEvent",
    "FlipManager",
    "FlipSettings",
    "FlipState",
]

IntArray = NDArray[np.int8]


class FlipState(enum.Enum):
    """States of the flip manager (the value is the code stored in run logs)."""

    TRACKING = 0
    STOPPING = 1
    REPOSITIONING = 2
    RESUMING = 3


@dataclass(frozen=True)
class DiscontinuityEvent:
    """One stop-and-reposition event (the paper's discontinuity count).

    Attributes
    ----------
    t_s
        Time at which the stop began in [s].
    wheels
        Indices of the wheels that had to flip.
    from_branches, to_branches
        Branch vectors (+1 forward / -1 reversed per wheel) before and after.
    velocity
        The commanded body velocity ``(vx, vy, wz)`` that required the flip.
    cause
        ``"limit"`` (the command left the smooth set of the present branches),
        ``"policy"`` (basic / shortest chose the other branch although the present one could
        realise the command), ``"requested"`` (the planner asked for the branch vector) or
        ``"wrap"`` (a wheel with a range of 2π or more turning round its hard stop).
    """

    t_s: float
    wheels: tuple[int, ...]
    from_branches: tuple[int, ...]
    to_branches: tuple[int, ...]
    velocity: tuple[float, float, float]
    cause: str


@dataclass(frozen=True)
class FlipSettings:
    """Thresholds of the flip manager and its thrash guard.

    Parameters
    ----------
    moving_speed_m_s
        The robot moves when the fastest wheel's measured rim speed exceeds this in
        [m/s]; below it a flip needs no stop (and is no event).
    flip_swing_rad
        A branch change whose steering target moves by more than this [rad] is a flip (a
        re-orientation); a smaller move is a drive reversal (see the module notes).
    steer_tolerance_rad
        REPOSITIONING ends when every measured angle is within this of its target [rad].
    stop_timeout_s
        STOPPING ends at most this long [s] after the commanded velocity reached zero, even
        if the measured wheel speeds have not settled below ``moving_speed_m_s``.
    reposition_timeout_s
        REPOSITIONING ends after this long [s] even if a wheel has not arrived (a stuck
        wheel must not stall the robot for ever); counted in ``reposition_timeouts``.
    align_drive
        Scale each wheel's drive speed by ``max(0, cos(e))``, ``e`` the difference between
        its commanded and its measured steering angle (the usual swerve-module practice):
        a wheel still swinging towards its angle does not push the body the wrong way.
        Without it a large steering swing at speed drives the body along the wheels'
        transient angles, which odometry reports and a planner that centres its window
        on odometry then follows.
    thrash_guard
        Enable the guard against flipping back and forth. The paper's baselines have none.
    thrash_max_flips
        Number of flip decisions within ``thrash_window_s`` that triggers a hold.
    thrash_window_s
        Length of the sliding window in [s].
    thrash_hold_s
        How long [s] the branches are then held.
    """

    moving_speed_m_s: float = 0.05
    flip_swing_rad: float = 0.5 * math.pi
    steer_tolerance_rad: float = 0.05
    stop_timeout_s: float = 1.0
    reposition_timeout_s: float = 3.0
    align_drive: bool = True
    thrash_guard: bool = True
    thrash_max_flips: int = 3
    thrash_window_s: float = 10.0
    thrash_hold_s: float = 5.0

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=(
                "moving_speed_m_s",
                "steer_tolerance_rad",
                "stop_timeout_s",
                "reposition_timeout_s",
                "thrash_window_s",
                "thrash_hold_s",
            ),
        )
        swing = self.flip_swing_rad
        if not (isinstance(swing, int | float) and 0.0 < swing < math.pi):
            raise ConfigurationError(f"flip_swing_rad: must lie in (0, π), got {swing!r}")
        if not isinstance(self.thrash_max_flips, int) or self.thrash_max_flips < 1:
            raise ConfigurationError(
                f"thrash_max_flips: must be an integer >= 1, got {self.thrash_max_flips!r}"
            )
        check_flags(self, ("thrash_guard", "align_drive"))


class _ConeProjector:
    """Exact Euclidean projection onto the union of a smooth set's convex cones.

    Works in the scaled coordinates ``(vx, vy, ρ·wz)``. The projection onto a polyhedral
    cone in R³ lies in the interior, on a face, on an edge or at the origin; every such
    candidate is precomputed as a projection matrix and the nearest feasible one wins.
    """

    def __init__(self, robot: Robot, branches: tuple[int, ...], yaw_weight_m: float) -> None:
        w = np.array([1.0, 1.0, yaw_weight_m])
        self._w = w
        mats: list[FloatArray] = []
        rows: list[FloatArray] = []
        pieces = smooth_set(robot, np.array(branches))
        m_max = max((p.A.shape[0] for p in pieces), default=0)
        for piece in pieces:
            a = piece.A / w  # rows in scaled coordinates: A v = (A / w) x
            norms = np.linalg.norm(a, axis=1)
            a = a[norms > 0] / norms[norms > 0, None]
            padded = np.zeros((max(m_max, 1), 3))
            padded[: a.shape[0]] = a
            cands = [np.eye(3)]
            cands += [np.eye(3) - np.outer(r, r) for r in a]
            for i in range(a.shape[0]):
                for j in range(i + 1, a.shape[0]):
                    d = np.cross(a[i], a[j])
                    norm = float(np.linalg.norm(d))
                    if norm > 1e-12:
                        d /= norm
                        cands.append(np.outer(d, d))
            mats.extend(cands)
            rows.extend([padded] * len(cands))
        self._mats = np.array(mats).reshape(-1, 3, 3)
        self._rows = np.array(rows).reshape(len(rows), -1, 3)

    def project(self, v: FloatArray) -> FloatArray:
        """Return the velocity of the smooth set nearest ``v`` (zero when the set is empty)."""
        if self._mats.shape[0] == 0:
            return np.zeros(3)
        x = v * self._w
        p = self._mats @ x  # (C, 3)
        scale = 1e-9 * (1.0 + float(np.linalg.norm(x)))
        feasible = np.all(np.einsum("cmk,ck->cm", self._rows, p) >= -scale, axis=1)
        if not feasible.any():
            return np.zeros(3)
        dist = np.where(feasible, np.sum((p - x) ** 2, axis=1), np.inf)
        k = int(np.argmin(dist))
        out: FloatArray = p[k] / self._w
        return out


@lru_cache(maxsize=256)
def _projector(robot: Robot, branches: tuple[int, ...], yaw_weight_m: float) -> _ConeProjector:
    return _ConeProjector(robot, branches, yaw_weight_m)


# ---------------------------------------------------------------------------------------
# The controller
# ---------------------------------------------------------------------------------------
class FlipManager:
    """Branch bookkeeping and the stop -> reposition -> resume state machine.

    Parameters
    ----------
    robot
        The drive.
    policy
        ``"basic"``, ``"shortest"`` or ``"sticky"`` (see the module notes).
    settings
        Thresholds and the thrash guard.

    Attributes
    ----------
    state
        The present :class:`FlipState`.
    branches
        (N,) present branch per wheel (+1 forward / -1 reversed), a read-only copy.
    commanded_velocity
        (3,) the body velocity the wheels are asked to realise now (after the stop and ramp
        logic and the speed limits).
    discontinuities
        Number of stop-and-reposition events.
    wheel_flips
        Number of wheel flips (re-orientations to the other branch), moving or at rest.
    drive_reversals
        Number of branch changes that were drive reversals (no re-orientation).
    invalid_commands
        Number of NaN / infinite commands (each treated as a stop).
    thrash_holds
        Number of times the thrash guard started holding the branches.
    reposition_timeouts
        Number of REPOSITIONING phases ended by ``reposition_timeout_s``.
    """

    def __init__(
        self,
        robot: Robot,
        policy: str = "sticky",
        settings: FlipSettings | None = None,
    ) -> None:
        if not isinstance(robot, Robot):
            raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
        if policy not in POLICIES:
            raise ConfigurationError(
                f"policy: unknown policy {policy!r}; choose one of {POLICIES}"
            )
        settings = FlipSettings() if settings is None else settings
        if not isinstance(settings, FlipSettings):
            raise ConfigurationError(f"settings: expected FlipSettings, got {type(settings)!r}")
        self.robot = robot
        self.policy = policy
        self.settings = settings
        self._kin = wheel_kinematics(robot)
        self._n = robot.n_wheels
        self._max_v = np.array(robot.max_body_velocity, dtype=np.float64)
        self._max_a = np.array(robot.max_body_accel, dtype=np.float64)
        self._max_w = float(robot.max_wheel_speed_rad_s)
        self._yaw_weight_m = robot.characteristic_radius_m
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self, steer_rad: ArrayLike | None = None, branches: ArrayLike | None = None) -> None:
        """Forget all state: TRACKING, zero velocity, no events, counters at zero.

        Parameters
        ----------
        steer_rad
            (N,) present steering angles [rad]; None = take them from the first
            :meth:`step`.
        branches
            (N,) present branches; None = all forward.
        """
        n = self._n
        self._target: FloatArray | None = None
        if steer_rad is not None:
            steer = np.asarray(steer_rad, dtype=np.float64)
            if steer.shape != (n,) or not np.all(np.isfinite(steer)):
                raise ConfigurationError(
                    f"steer_rad: expected {n} finite angles, got {np.asarray(steer_rad).tolist()}"
                )
            self._target = np.clip(steer, self._kin.lo, self._kin.hi)
        self._branches = np.ones(n, dtype=np.int8)
        if branches is not None:
            self._branches = self._check_branches(branches, "branches")
        self.state = FlipState.TRACKING
        self._commanded = np.zeros(3)
        self._pending: IntArray | None = None
        self._pending_cause = ""
        self._phase_t_s = 0.0
        self._stopped_since_s: float | None = None
        self._flip_times: deque[float] = deque()
        self._hold_until_s = -math.inf
        self._events: list[DiscontinuityEvent] = []
        self._last_t_s = -math.inf
        self._speed_meas = np.zeros(n)
        self._measured_ok = True
        self._plan_key: tuple[bytes, ...] = ()
        self._plan_value: tuple[FloatArray, FloatArray, IntArray, str] | None = None
        self.discontinuities = 0
        self.wheel_flips = 0
        self.drive_reversals = 0
        self.invalid_commands = 0
        self.thrash_holds = 0
        self.reposition_timeouts = 0

    def _check_branches(self, branches: ArrayLike, name: str) -> IntArray:
        br = np.asarray(branches)
        if br.shape != (self._n,) or not (np.abs(br) == 1).all():
            raise ConfigurationError(
                f"{name}: expected {self._n} entries of +1 (forward) or -1 (reversed), got "
                f"{br.tolist()}"
            )
        return br.astype(np.int8)

    @property
    def branches(self) -> IntArray:
        """(N,) present branch per wheel (+1 forward / -1 reversed)."""
        out = self._branches.copy()
        out.setflags(write=False)
        return out

    @property
    def commanded_velocity(self) -> FloatArray:
        """(3,) the body velocity the wheels are asked to realise now."""
        out = self._commanded.copy()
        out.setflags(write=False)
        return out

    @property
    def events(self) -> tuple[DiscontinuityEvent, ...]:
        """Every discontinuity event so far, in time order."""
        return tuple(self._events)

    @property
    def holding(self) -> bool:
        """True while the thrash guard holds the branches."""
        return self._last_t_s < self._hold_until_s

    @property
    def steer_target_rad(self) -> FloatArray:
        """(N,) the steering angles commanded last (zeros before the first step)."""
        return np.zeros(self._n) if self._target is None else self._target.copy()

    # -- helpers ---------------------------------------------------------------------------
    def _limit_velocity(self, v: FloatArray) -> FloatArray:
        """Scale ``v`` uniformly into ``Robot.max_body_velocity``."""
        m = self._max_v
        excess = max(abs(v[0]) / m[0], abs(v[1]) / m[1], abs(v[2]) / m[2])
        return v / excess if excess > 1.0 else v

    def _toward(self, current: FloatArray, target: FloatArray, dt_s: float) -> FloatArray:
        """Move along the straight line to ``target`` within the acceleration limits."""
        delta = target - current
        ratio = float(np.max(np.abs(delta) / (self._max_a * dt_s)))
        if ratio <= 1.0:
            return target.copy()
        return current + delta / ratio

    def _plan_branches(
        self, v: FloatArray, requested: IntArray | None
    ) -> tuple[FloatArray, FloatArray, IntArray, str]:
        """Return the policy's command for ``v`` and the branch vector it implies.

        Returns steering [rad], speed [rad/s], the (N,) branches and the cause of a change
        (``"limit"``, ``"policy"`` or ``"requested"``; ``""`` when nothing changes).
        """
        assert self._target is not None
        key = (
            v.tobytes(),
            self._branches.tobytes(),
            self._target.tobytes(),
            b"" if requested is None else requested.tobytes(),
        )
        if key == self._plan_key and self._plan_value is not None:
            return self._plan_value
        value = self._plan_uncached(v, requested)
        self._plan_key, self._plan_value = key, value
        return value

    def _plan_uncached(
        self, v: FloatArray, requested: IntArray | None
    ) -> tuple[FloatArray, FloatArray, IntArray, str]:
        kin = self._kin
        assert self._target is not None
        ux, uy = kin.contact(v)
        fwd, fwd_ok, rev, rev_ok = kin.candidates(ux, uy)
        singular = np.hypot(ux, uy) < SINGULAR_SPEED_M_S
        cur_rev = self._branches < 0
        cur_ok = np.where(cur_rev, rev_ok, fwd_ok) | singular
        cause = ""
        if self.policy == "basic":
            choose_rev = ~fwd_ok
        elif self.policy == "shortest":
            prev = self._target
            d_fwd = np.where(fwd_ok, np.abs(fwd - prev), np.inf)
            d_rev = np.where(rev_ok, np.abs(rev - prev), np.inf)
            choose_rev = d_rev < d_fwd
        else:
            choose_rev = cur_rev
            if requested is not None and np.any(requested != self._branches):
                req_rev = requested < 0
                if np.all(np.where(req_rev, rev_ok, fwd_ok) | singular):
                    choose_rev, cause = req_rev, "requested"
            if not cause and not cur_ok.all():
                # Flip only the wheels that cannot realise v and whose other branch can.
                other_ok = np.where(cur_rev, fwd_ok, rev_ok)
                choose_rev = np.where(cur_ok | ~other_ok, cur_rev, ~cur_rev)
        choose_rev = np.where(singular, cur_rev, choose_rev)
        steer, speed, _ = kin.command(ux, uy, choose_rev, fwd, fwd_ok, rev, rev_ok, self._target)
        new = np.where(choose_rev, -1, 1).astype(np.int8)
        if not cause and np.any(new != self._branches):
            cause = "policy" if cur_ok.all() else "limit"
        return steer, speed, new, cause

    def _on_branches(self, v: FloatArray, branches: IntArray) -> tuple[FloatArray, FloatArray]:
        """Return the command that realises ``v`` on ``branches`` (clipped where it cannot)."""
        kin = self._kin
        assert self._target is not None
        ux, uy = kin.contact(v)
        fwd, fwd_ok, rev, rev_ok = kin.candidates(ux, uy)
        steer, speed, _ = kin.command(ux, uy, branches < 0, fwd, fwd_ok, rev, rev_ok, self._target)
        return steer, speed

    def _flips(self, steer: FloatArray, new: IntArray) -> NDArray[np.bool_]:
        """Wheels that must re-orient: a flip to the other branch, or a wrap-around.

        A branch change is a flip when the target swings by more than ``flip_swing_rad``
        (else it is a drive reversal). On the same branch a swing of more than
        ``π + flip_swing_rad`` is a wrap-around: a wheel whose range is 2π or more turning
        the long way round its hard stop.
        """
        assert self._target is not None
        return flip_mask(steer, self._target, new != self._branches, self.settings.flip_swing_rad)

    def _commit(self, steer: FloatArray, new: IntArray, t_s: float) -> None:
        """Adopt the branch vector ``new``, counting flips and reversals."""
        changed = new != self._branches
        flips = self._flips(steer, new)
        if not (changed.any() or flips.any()):
            return
        self.wheel_flips += int(np.count_nonzero(flips))
        self.drive_reversals += int(np.count_nonzero(changed & ~flips))
        self._branches = new.copy()

    def _guard_allows(self, t_s: float) -> bool:
        """Record a flip decision; False when the thrash guard holds the branches."""
        if not self.settings.thrash_guard:
            return True
        if t_s < self._hold_until_s:
            return False
        window = self._flip_times
        while window and window[0] < t_s - self.settings.thrash_window_s:
            window.popleft()
        if len(window) >= self.settings.thrash_max_flips:
            self._hold_until_s = t_s + self.settings.thrash_hold_s
            self.thrash_holds += 1
            window.clear()
            return False
        window.append(t_s)
        return True

    def _held(self, v: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return the nearest smooth velocity to ``v`` on the present branches and its command."""
        branches = tuple(int(b) for b in self._branches)
        v_smooth = _projector(self.robot, branches, self._yaw_weight_m).project(v)
        steer, speed = self._on_branches(v_smooth, self._branches)
        return v_smooth, steer, speed

    def _enter(self, state: FlipState, t_s: float) -> None:
        self.state = state
        self._phase_t_s = t_s
        self._stopped_since_s = None

    def _start_flip(
        self,
        t_s: float,
        v: FloatArray,
        steer: FloatArray,
        new: IntArray,
        cause: str,
        moving: bool,
    ) -> None:
        """Begin a flip: a stop (one event) when moving, else reposition at once."""
        cause = cause or "wrap"
        if moving:
            flips = self._flips(steer, new)
            self._events.append(
                DiscontinuityEvent(
                    t_s=float(t_s),
                    wheels=tuple(int(i) for i in np.flatnonzero(flips)),
                    from_branches=tuple(int(b) for b in self._branches),
                    to_branches=tuple(int(b) for b in new),
                    velocity=(float(v[0]), float(v[1]), float(v[2])),
                    cause=cause,
                )
            )
            self.discontinuities += 1
            self._pending = new.copy()
            self._pending_cause = cause
            self._enter(FlipState.STOPPING, t_s)
        else:
            self._commit(steer, new, t_s)
            self._target = steer
            self._commanded = np.zeros(3)
            self._enter(FlipState.REPOSITIONING, t_s)

    # -- the 100 Hz step -------------------------------------------------------------------
    def step(
        self,
        t_s: float,
        v_cmd: ArrayLike,
        steer_rad: ArrayLike,
        speed_rad_s: ArrayLike,
        dt_s: float = 0.01,
        requested_branches: ArrayLike | None = None,
    ) -> WheelCommand:
        """Turn a body-velocity command and the measured wheel state into a wheel command.

        Parameters
        ----------
        t_s
            Present time in [s] (non-decreasing).
        v_cmd
            (3,) commanded body velocity ``(vx, vy, wz)``; NaN / infinite = stop (counted).
        steer_rad, speed_rad_s
            (N,) measured steering angles [rad] and drive speeds [rad/s].
        dt_s
            Control period in [s] (the acceleration limits apply over it).
        requested_branches
            (N,) branch vector the planner asks for (honoured by ``"sticky"`` when it
            realises the command), or None.

        Returns
        -------
        WheelCommand
            Angles inside the limits and speeds within ``max_wheel_speed_rad_s``, never NaN.
        """
        n = self._n
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ConfigurationError(f"dt_s: must be a positive finite period, got {dt_s!r}")
        steer_meas = np.asarray(steer_rad, dtype=np.float64)
        speed_meas = np.asarray(speed_rad_s, dtype=np.float64)
        if steer_meas.shape != (n,) or speed_meas.shape != (n,):
            raise ConfigurationError(
                f"steer_rad / speed_rad_s: expected {n} values each, got shapes "
                f"{steer_meas.shape} and {speed_meas.shape}"
            )
        # A sum is finite exactly when every (bounded) entry is: one reduction per array.
        measured_ok = math.isfinite(float(steer_meas.sum()) + float(speed_meas.sum()))
        if self._target is None:
            start = steer_meas if measured_ok else np.zeros(n)
            self._target = np.clip(start, self._kin.lo, self._kin.hi)
        requested = (
            None
            if requested_branches is None
            else self._check_branches(requested_branches, "requested_branches")
        )
        v = np.array(v_cmd, dtype=np.float64).reshape(-1)
        if v.shape != (3,):
            raise ConfigurationError(f"v_cmd: expected (vx, vy, wz), got shape {v.shape}")
        invalid = not math.isfinite(float(v[0]) + float(v[1]) + float(v[2]))
        if invalid:
            self.invalid_commands += 1
            v = np.zeros(3)
        v = self._limit_velocity(v)
        self._last_t_s = t_s
        self._speed_meas = speed_meas
        self._measured_ok = measured_ok
        steer, speed = self._dispatch(t_s, v, requested, steer_meas, invalid, dt_s)
        return self._finish(steer, speed, steer_meas if measured_ok else None)

    def _rim_measured(self) -> float:
        """Fastest measured rim speed of this tick in [m/s] (inf when unknown)."""
        if not self._measured_ok:
            return math.inf
        return float(np.max(np.abs(self._speed_meas))) * self._kin.radius_m

    def _moving(self) -> bool:
        """Return True when a measured rim speed exceeds ``moving_speed_m_s``.

        The robot's motion is what a flip would have to stop, so the measurement decides
        (an unknown measurement counts as moving); a command the wheels have not yet
        realised needs no stop: the flip manager drops it and repositions at rest.
        """
        return self._rim_measured() > self.settings.moving_speed_m_s

    def _dispatch(
        self,
        t_s: float,
        v: FloatArray,
        requested: IntArray | None,
        steer_meas: FloatArray,
        invalid: bool,
        dt_s: float,
    ) -> tuple[FloatArray, FloatArray]:
        s = self.settings
        assert self._target is not None
        state = self.state
        if state is FlipState.STOPPING:
            self._commanded = self._toward(self._commanded, np.zeros(3), dt_s)
            steer, speed = self._on_branches(self._commanded, self._branches)
            if not self._commanded.any():
                if self._stopped_since_s is None:
                    self._stopped_since_s = t_s
                settled = self._rim_measured() <= s.moving_speed_m_s
                if settled or t_s - self._stopped_since_s >= s.stop_timeout_s - 1e-12:
                    return self._begin_reposition(t_s, v, requested, steer, speed)
            return steer, speed

        if state is FlipState.REPOSITIONING:
            new_steer, _, new, _ = self._plan_branches(v, requested)
            flips = self._flips(new_steer, new)
            if flips.any() or (new != self._branches).any():
                # The command changed while the wheels turn: at rest, so no new event.
                if flips.any() and not self._guard_allows(t_s):
                    new_steer, _ = self._on_branches(v, self._branches)
                else:
                    self._commit(new_steer, new, t_s)
            self._target = new_steer
            aligned = self._measured_ok and bool(
                np.all(np.abs(steer_meas - new_steer) <= s.steer_tolerance_rad)
            )
            timed_out = t_s - self._phase_t_s >= s.reposition_timeout_s - 1e-12
            if aligned or timed_out:
                if timed_out and not aligned:
                    self.reposition_timeouts += 1
                self._enter(FlipState.RESUMING, t_s)
            self._commanded = np.zeros(3)
            return new_steer, np.zeros(self._n)

        # TRACKING or RESUMING: follow the command unless it needs a flip.
        steer, speed, new, cause = self._plan_branches(v, requested)
        flips = self._flips(steer, new)
        if flips.any() or (new != self._branches).any():
            if flips.any():
                if self._guard_allows(t_s):
                    self._start_flip(t_s, v, steer, new, cause, self._moving())
                    if self.state is FlipState.STOPPING:
                        return self._dispatch(t_s, v, requested, steer_meas, invalid, dt_s)
                    return steer, np.zeros(self._n)
                v, steer, speed = self._held(v)
            else:
                self._commit(steer, new, t_s)
        if state is FlipState.RESUMING or invalid:
            target = v
            self._commanded = self._toward(self._commanded, target, dt_s)
            if state is FlipState.RESUMING and np.array_equal(self._commanded, target):
                self._enter(FlipState.TRACKING, t_s)
            if not np.array_equal(self._commanded, target):
                steer, speed = self._on_branches(self._commanded, self._branches)
        else:
            self._commanded = v
        return steer, speed

    def _begin_reposition(
        self,
        t_s: float,
        v: FloatArray,
        requested: IntArray | None,
        steer: FloatArray,
        speed: FloatArray,
    ) -> tuple[FloatArray, FloatArray]:
        """At rest after a stop: adopt the branches the latest command needs, then turn."""
        new_steer, _, new, _ = self._plan_branches(v, requested)
        self._pending = None
        if self._flips(new_steer, new).any():
            self._commit(new_steer, new, t_s)
            self._target = new_steer
            self._enter(FlipState.REPOSITIONING, t_s)
            return new_steer, np.zeros(self._n)
        # The command no longer needs a flip (it changed during the stop): resume directly.
        self._commit(new_steer, new, t_s)
        self._enter(FlipState.RESUMING, t_s)
        return steer, speed

    def _finish(
        self, steer: FloatArray, speed: FloatArray, steer_meas: FloatArray | None = None
    ) -> WheelCommand:
        """Clip to the limits, scale to the wheel-speed limit, never emit NaN.

        With ``FlipSettings.align_drive`` and a measured angle, each wheel's speed is then
        scaled by ``max(0, cos(steer - steer_meas))``.
        """
        assert self._target is not None
        kin = self._kin
        if not math.isfinite(float(steer.sum()) + float(speed.sum())):  # pragma: no cover
            steer, speed = self._target, np.zeros(self._n)
            self._commanded = np.zeros(3)
        steer = np.minimum(np.maximum(steer, kin.lo), kin.hi)
        peak = float(np.abs(speed).max())
        if peak > self._max_w:
            factor = self._max_w / peak
            speed = speed * factor
            self._commanded = self._commanded * factor
        if steer_meas is not None and self.settings.align_drive:
            speed = speed * np.maximum(np.cos(steer - steer_meas), 0.0)
        self._target = steer
        return WheelCommand(steer_rad=steer, speed_rad_s=speed)
