"""Pose fixes and their fusion with wheel odometry, with latency compensation.

Pure maths (no I/O). A localiser (AMCL, a motion-capture system, the simulator) reports
:class:`PoseFix` es: a world pose ``(x, y, yaw)`` in [m, m, rad] with its covariance, stamped
with the time at which the pose was true on the consumer's monotonic clock. A
:class:`PoseSource` hands them over without blocking. :class:`OdometryFusion` dead-reckons
the body velocity of the forward kinematics every control cycle (:meth:`~OdometryFusion.
predict`) and folds fixes in as they arrive (:meth:`~OdometryFusion.correct`), an extended
Kalman filter on the pose.

Odometry noise. Over a step travelling ``d`` [m] and turning ``|Δyaw|`` [rad] in ``dt``
[s] with a forward-kinematics residual ``r`` [m/s], the position variance of each axis
grows by ``odom_xy_std_per_m² · d + (residual_gain · r)² · dt`` and the yaw variance by
``odom_yaw_std_per_rad² · |Δyaw| + odom_yaw_std_per_m² · d``: a random walk in distance
(the standard deviation after one metre is ``odom_xy_std_per_m``), independent of the
step length. The residual is the rate at which the wheels disagree with a rigid-body
motion (slip, scrub): while they disagree, odometry is trusted less.

Latency compensation. Odometry is integrated in its own frame (it starts at the origin
at :meth:`~OdometryFusion.reset`) and kept in a bounded history; the estimate is a rigid
transform of it, ``estimate(t) = T ∘ odom(t)``. A fix stamped ``s`` is compared with the
estimate at ``s`` (odometry interpolated by integrating the velocity held over the step
that holds ``s``), the Kalman update is made at ``s``, and the odometry motion
``odom(s)⁻¹ ∘ odom(now)`` is re-applied to it: ``T`` becomes ``x⁺(s) ∘ odom(s)⁻¹``. The
covariance at ``s`` is propagated from the one after the previous accepted fix, with the
process noise of the steps between (kept as running sums, so the propagation is exact and
costs the same for any delay). A delayed fix therefore gives the estimate the same fix
would have given had it arrived at once.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.errors import ConfigurationError, check_fields, check_finite, check_integer
from mpc4wis.geometry import FloatArray, wrap_angle

__all__ = [
    "FixOutcome",
    "FixResult",
    "FusionSettings",
    "OdometryFusion",
    "PoseFix",
    "PoseSource",
    "check_covariance",
]

#: Below this |wz| [rad/s] a step uses the Taylor series of the arc (as geometry.step_pose).
_SMALL_TURN = 1e-6
#: Relative tolerance of the symmetry and positive-semidefiniteness checks of a covariance.
_COVARIANCE_TOL = 1e-9


def check_covariance(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a symmetric positive-semidefinite (3, 3) covariance (a copy).

    Parameters
    ----------
    value
        The matrix; asymmetry and negative eigenvalues up to a relative ``1e-9`` of its
        largest entry are rounding and tolerated (the copy is symmetrised).
    name
        Named in the message of the :class:`ConfigurationError` raised otherwise.

    Returns
    -------
    numpy.ndarray
        (3, 3) the symmetrised covariance.
    """
    try:
        c = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: expected a (3, 3) matrix of numbers") from exc
    if c.shape != (3, 3) or not np.all(np.isfinite(c)):
        raise ConfigurationError(
            f"{name}: expected a finite (3, 3) matrix [m², m², rad²], got shape {c.shape}"
        )
    scale = max(1.0, float(np.max(np.abs(c))))
    if not np.allclose(c, c.T, rtol=0.0, atol=_COVARIANCE_TOL * scale):
        raise ConfigurationError(f"{name}: must be symmetric, got {c.tolist()}")
    c = 0.5 * (c + c.T)
    if float(np.linalg.eigvalsh(c)[0]) < -_COVARIANCE_TOL * scale:
        raise ConfigurationError(
            f"{name}: must be positive semidefinite (no negative variance), got {c.tolist()}"
        )
    return c


def _check_pose(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a finite (3,) pose with its yaw wrapped (a copy)."""
    try:
        p = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: expected (x, y, yaw) numbers") from exc
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ConfigurationError(
            f"{name}: expected a finite (x, y, yaw) [m, m, rad], got {p.tolist()}"
        )
    p[2] = wrap_angle(float(p[2]))
    return p


@dataclass(frozen=True)
class PoseFix:
    """A pose reported by a localiser, with its uncertainty and the time it was true.

    Parameters
    ----------
    stamp_s
        Time at which the pose was true, on the consumer's monotonic clock in [s].
    pose
        (3,) world pose ``(x, y, yaw)`` in [m, m, rad]; copied, yaw wrapped to (-π, π].
    covariance
        (3, 3) symmetric positive-semidefinite covariance in [m², m², rad²]; copied.

    Both arrays are read-only.
    """

    stamp_s: float
    pose: FloatArray
    covariance: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "stamp_s", check_finite(self.stamp_s, "stamp_s"))
        pose = _check_pose(self.pose, "pose")
        cov = check_covariance(self.covariance, "covariance")
        pose.flags.writeable = False
        cov.flags.writeable = False
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "covariance", cov)


@runtime_checkable
class PoseSource(Protocol):
    """Anything that hands over pose fixes without blocking."""

    def poll(self, now_s: float) -> list[PoseFix]:
        """Return the fixes that arrived since the last poll, oldest first (never blocks)."""
        ...

    def close(self) -> None:
        """Release the source's resources (sockets); a closed source yields nothing."""
        ...


@dataclass(frozen=True)
class FusionSettings:
    """Settings of :class:`OdometryFusion`.

    Parameters
    ----------
    odom_xy_std_per_m
        Position noise of odometry: standard deviation per axis after one metre travelled
        in [m/√m] (the variance grows linearly with distance).
    odom_yaw_std_per_rad
        Yaw noise per radian turned in [rad/√rad].
    odom_yaw_std_per_m
        Yaw noise per metre travelled in [rad/√m].
    residual_gain
        Extra position noise from the forward-kinematics residual ``r`` [m/s]: the
        variance grows by ``(residual_gain · r)² · dt``, a standard deviation of
        ``residual_gain · r`` [m] after one second of disagreeing wheels.
    max_jump_m, max_jump_rad
        A fix whose innovation is beyond ``jump_sigma`` and beyond either bound in [m] /
        [rad] is a pose jump: reported, not applied.
    jump_sigma
        The Mahalanobis gate of a jump in standard deviations.
    history_s
        Odometry history kept for latency compensation in [s]; older fixes are stale.
    history_capacity
        Entries of the history ring buffer (one per :meth:`OdometryFusion.predict`); at
        10 ms cycles 512 entries hold 5.12 s, more than ``history_s``.
    max_future_s
        A fix stamped more than this after the newest odometry time in [s] is invalid
        (a clock error); one up to this far ahead is applied at the newest time.
    """

    odom_xy_std_per_m: float = 0.02
    odom_yaw_std_per_rad: float = 0.02
    odom_yaw_std_per_m: float = 0.005
    residual_gain: float = 1.0
    max_jump_m: float = 0.5
    max_jump_rad: float = 0.5
    jump_sigma: float = 5.0
    history_s: float = 1.0
    history_capacity: int = 512
    max_future_s: float = 0.5

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("max_jump_m", "max_jump_rad", "jump_sigma", "history_s"),
            non_negative=(
                "odom_xy_std_per_m",
                "odom_yaw_std_per_rad",
                "odom_yaw_std_per_m",
                "residual_gain",
                "max_future_s",
            ),
        )
        check_integer(self.history_capacity, "history_capacity", minimum=2)


class FixOutcome(enum.Enum):
    """What :meth:`OdometryFusion.correct` did with a fix."""

    #: Fused into the estimate.
    ACCEPTED = "accepted"
    #: Older than the odometry history, or than the last accepted fix: ignored.
    STALE = "stale"
    #: Far from the prediction (beyond the gate and the jump bounds): not applied.
    JUMP = "jump"
    #: Unusable (stamped too far in the future, or a singular innovation covariance).
    INVALID = "invalid"


@dataclass(frozen=True)
class FixResult:
    """The outcome of one fix.

    Parameters
    ----------
    outcome
        What was done with the fix.
    innovation
        (3,) the fix minus the estimate at the time it was applied at, yaw wrapped
        [m, m, rad]; NaN for a stale fix (no estimate at its stamp).
    distance_m
        ``|innovation[:2]|`` in [m] (NaN for a stale fix).
    mahalanobis
        The innovation in standard deviations of its covariance (NaN when stale or
        invalid).
    applied_s
        The time at which the fix was compared (its stamp, or the newest odometry time
        for one stamped after it) in [s]; NaN for a stale fix.
    """

    outcome: FixOutcome
    innovation: FloatArray
    distance_m: float
    mahalanobis: float
    applied_s: float


def _step(
    x: float, y: float, th: float, vx: float, vy: float, wz: float, dt: float
) -> tuple[float, float, float]:
    """Return the pose moved by a body twist held for ``dt``: :func:`geometry.step_pose`.

    The same exact arc on plain floats (a control cycle cannot afford numpy's overhead).
    """
    turn = wz * dt
    if abs(wz) < _SMALL_TURN:
        a = dt * (1.0 - turn * turn / 6.0)
        b = dt * turn * 0.5
    else:
        a = math.sin(turn) / wz
        b = (1.0 - math.cos(turn)) / wz
    dx = vx * a - vy * b
    dy = vx * b + vy * a
    c, s = math.cos(th), math.sin(th)
    return x + c * dx - s * dy, y + s * dx + c * dy, wrap_angle(th + turn)


#: Columns of the history: time, odometry pose, twist and residual held over the step
#: ending there, then the running sums of the process noise (see ``_place``).
_T, _X, _Y, _TH, _VX, _VY, _WZ, _RES = range(8)
_SUMS = slice(8, 15)
_WIDTH = 15


def _place(a: float, b: float, x: float, y: float) -> tuple[float, ...]:
    """Return the running-sum terms of step noise ``diag(a, a, b)`` added at odometry (x, y).

    With ``q = (-y, x)`` (the lever of a yaw error), the terms are
    ``(a, b, b qx, b qy, b qx², b qx qy, b qy²)``: enough to propagate the noise of any
    run of steps to any later pose (see ``_process_noise``).
    """
    qx, qy = -y, x
    bx, by = b * qx, b * qy
    return a, b, bx, by, bx * qx, bx * qy, by * qy


def _process_noise(
    sums_from: FloatArray, sums_to: FloatArray, x: float, y: float, c: float, s: float
) -> FloatArray:
    """Return the world covariance (3, 3) added by the steps between two running sums.

    ``Σ Φ_k Q_k Φ_kᵀ`` with ``Φ_k`` the Jacobian from step k to the odometry pose (x, y)
    (a shear by the lever ``perp(p - p_k)``), rotated from the odometry frame into the
    world by the estimate's transform ``(c, s) = (cos, sin)`` of its rotation.
    """
    da, db, dbx, dby, dbxx, dbxy, dbyy = (sums_to - sums_from).tolist()
    px, py = -y, x
    xx = da + db * px * px - 2.0 * px * dbx + dbxx
    xy = db * px * py - px * dby - py * dbx + dbxy
    yy = da + db * py * py - 2.0 * py * dby + dbyy
    xt = db * px - dbx
    yt = db * py - dby
    # rotate the position block and the position-yaw column into the world frame
    rxx = c * c * xx - 2.0 * c * s * xy + s * s * yy
    ryy = s * s * xx + 2.0 * c * s * xy + c * c * yy
    rxy = c * s * (xx - yy) + (c * c - s * s) * xy
    rxt = c * xt - s * yt
    ryt = s * xt + c * yt
    return np.array([[rxx, rxy, rxt], [rxy, ryy, ryt], [rxt, ryt, db]])


def _shear(p: FloatArray, u: float, w: float) -> FloatArray:
    """Return ``F p Fᵀ`` for ``F = [[1, 0, u], [0, 1, w], [0, 0, 1]]``."""
    f = np.array([[1.0, 0.0, u], [0.0, 1.0, w], [0.0, 0.0, 1.0]])
    out: FloatArray = f @ p @ f.T
    return out


def _six(m: FloatArray) -> tuple[float, float, float, float, float, float]:
    """Return the six distinct entries of a symmetric (3, 3) matrix as floats."""
    return (
        float(m[0, 0]),
        float(m[0, 1]),
        float(m[0, 2]),
        float(m[1, 1]),
        float(m[1, 2]),
        float(m[2, 2]),
    )


class OdometryFusion:
    """Fuse wheel odometry with delayed pose fixes (an EKF on the pose, see the module).

    Parameters
    ----------
    settings
        The noise model, the jump gate and the history (defaults when None).

    Notes
    -----
    Call :meth:`reset` (or :meth:`reseed` with a first fix) before anything else, then
    :meth:`predict` every control cycle and :meth:`correct` for each fix. Counters of the
    outcomes: :attr:`accepted`, :attr:`stale`, :attr:`jumps`, :attr:`invalid`.
    """

    def __init__(self, settings: FusionSettings | None = None) -> None:
        self.settings = FusionSettings() if settings is None else settings
        if not isinstance(self.settings, FusionSettings):
            raise ConfigurationError(
                f"settings: expected FusionSettings or None, got {type(settings).__name__}"
            )
        st = self.settings
        self._kxy2 = st.odom_xy_std_per_m**2
        self._kyr2 = st.odom_yaw_std_per_rad**2
        self._kym2 = st.odom_yaw_std_per_m**2
        self._g2 = st.residual_gain**2
        self._capacity = st.history_capacity
        self._hist = np.zeros((self._capacity, _WIDTH))
        self._head = 0  # index of the newest row
        self._count = 0
        self.accepted = 0
        self.stale = 0
        self.jumps = 0
        self.invalid = 0
        self._init = False
        self._last_fix_s: float | None = None
        # the newest odometry row as floats, the estimate, its covariance, the transform
        self._t = 0.0
        self._odom = (0.0, 0.0, 0.0)
        self._sums = (0.0,) * 7
        self._est = (0.0, 0.0, 0.0)
        self._cov = (0.0,) * 6  # xx, xy, x-yaw, yy, y-yaw, yaw-yaw
        self._tf = (0.0, 0.0, 0.0, 1.0, 0.0)  # x, y, yaw, cos, sin
        # the anchor: odometry, running sums and posterior covariance after the last fix
        self._anchor_odom = (0.0, 0.0)
        self._anchor_sums = np.zeros(7)
        self._anchor_cov = np.zeros((3, 3))

    # -- state -----------------------------------------------------------------------------
    @property
    def initialised(self) -> bool:
        """Whether :meth:`reset` or :meth:`reseed` has given an estimate."""
        return self._init

    @property
    def pose(self) -> FloatArray:
        """(3,) the present estimate ``(x, y, yaw)`` [m, m, rad] (a copy)."""
        return np.array(self._est)

    @property
    def covariance(self) -> FloatArray:
        """(3, 3) the covariance of the present estimate [m², m², rad²] (a copy)."""
        xx, xy, xt, yy, yt, tt = self._cov
        return np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])

    @property
    def odom_pose(self) -> FloatArray:
        """(3,) pose in the odometry frame (the origin at :meth:`reset`), a copy.

        Dead reckoning alone: continuous, never moved by a fix (REP-105's ``odom`` frame).
        """
        ox, oy, oth = self._odom
        return np.array([ox, oy, wrap_angle(oth)])

    @property
    def map_to_odom(self) -> FloatArray:
        """(3,) the transform ``(x, y, yaw)`` of the odometry frame in the world, a copy.

        ``pose = map_to_odom ∘ odom_pose``; each accepted fix moves it (``map → odom``).
        """
        return np.array(self._tf[:3])

    @property
    def t_s(self) -> float:
        """The newest odometry time in [s]."""
        return self._t

    @property
    def last_fix_s(self) -> float | None:
        """The stamp of the last accepted (or reseeded) fix in [s], None before one."""
        return self._last_fix_s

    @property
    def counts(self) -> dict[str, int]:
        """The outcome counters: accepted, stale, jumps, invalid."""
        return {
            "accepted": self.accepted,
            "stale": self.stale,
            "jumps": self.jumps,
            "invalid": self.invalid,
        }

    # -- set-up ------------------------------------------------------------------------------
    def reset(self, pose: ArrayLike, t_s: float, covariance: ArrayLike | None = None) -> None:
        """Start from ``pose`` (3,) at time ``t_s`` [s], forgetting the history.

        ``covariance`` (3, 3) defaults to zero (the pose is taken as exact).
        """
        p = _check_pose(pose, "pose")
        t = check_finite(t_s, "t_s")
        cov = (
            np.zeros((3, 3)) if covariance is None else check_covariance(covariance, "covariance")
        )
        self._hist[:] = 0.0
        self._hist[0, _T] = t
        self._head, self._count = 0, 1
        self._t = t
        self._odom = (0.0, 0.0, 0.0)
        self._sums = (0.0,) * 7
        self._set_transform(float(p[0]), float(p[1]), float(p[2]))
        self._est = (float(p[0]), float(p[1]), float(p[2]))
        self._cov = _six(cov)
        self._anchor_odom = (0.0, 0.0)
        self._anchor_sums = np.zeros(7)
        self._anchor_cov = cov.copy()
        self._last_fix_s = None
        self._init = True

    def reseed(self, fix: PoseFix) -> None:
        """Take ``fix`` as the estimate outright (e.g. the initial pose from the first fix).

        Before any estimate this is :meth:`reset` at the fix's stamp. Afterwards the fix
        replaces the estimate at its stamp (clamped into the history) and the odometry
        motion since is re-applied; older fixes are then stale.
        """
        if not isinstance(fix, PoseFix):
            raise ConfigurationError(f"fix: expected a PoseFix, got {type(fix).__name__}")
        if not self._init:
            self.reset(fix.pose, fix.stamp_s, fix.covariance)
            self._last_fix_s = fix.stamp_s
            return
        times = self._times()
        at = min(max(fix.stamp_s, float(times[0])), self._t)
        odom, _, after = self._at(at, times)
        p = fix.pose
        self._anchor(float(p[0]), float(p[1]), float(p[2]), fix.covariance, odom, after)
        self._last_fix_s = fix.stamp_s

    # -- the cycle ---------------------------------------------------------------------------
    def predict(self, t_s: float, velocity: ArrayLike, residual_m_s: float = 0.0) -> FloatArray:
        """Integrate the body velocity held since the last time and return the estimate.

        Parameters
        ----------
        t_s
            The present time in [s], not before :attr:`t_s`.
        velocity
            (3,) body velocity ``(vx, vy, wz)`` [m/s, m/s, rad/s] held since :attr:`t_s`
            (the forward kinematics of the wheels).
        residual_m_s
            The forward-kinematics residual in [m/s], >= 0 (e.g. the largest wheel's of
            :func:`mpc4wis.model.forward_kinematics`): inflates the position noise.

        Returns
        -------
        numpy.ndarray
            (3,) the estimate at ``t_s`` (a copy).
        """
        if not self._init:
            raise ConfigurationError("predict: no estimate yet; call reset() or reseed() first")
        try:
            vx, vy, wz = np.asarray(velocity, dtype=np.float64).tolist()
            t, res = float(t_s), float(residual_m_s)
        except (TypeError, ValueError) as exc:
            raise ConfigurationError(
                "velocity: expected (vx, vy, wz) numbers and a numeric t_s, residual_m_s"
            ) from exc
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
            raise ConfigurationError(f"velocity: must be finite, got {(vx, vy, wz)}")
        if not (math.isfinite(res) and res >= 0.0):
            raise ConfigurationError(f"residual_m_s: must be a finite number >= 0, got {res}")
        if not math.isfinite(t) or t < self._t:
            raise ConfigurationError(
                f"t_s: must be finite and not before the last time {self._t}, got {t}"
            )
        dt = t - self._t
        if dt == 0.0:
            return np.array(self._est)
        ox, oy, oth = _step(*self._odom, vx, vy, wz, dt)
        a, b = self._noise(vx, vy, wz, res, dt)
        s0, s1, s2, s3, s4, s5, s6 = self._sums
        p0, p1, p2, p3, p4, p5, p6 = _place(a, b, ox, oy)
        sums = (s0 + p0, s1 + p1, s2 + p2, s3 + p3, s4 + p4, s5 + p5, s6 + p6)
        tx, ty, tth, c, s = self._tf
        ex, ey = tx + c * ox - s * oy, ty + s * ox + c * oy
        # covariance: the step's Jacobian is a shear by the world displacement, then noise
        u, w = self._est[1] - ey, ex - self._est[0]
        pxx, pxy, pxt, pyy, pyt, ptt = self._cov
        nxt, nyt = pxt + u * ptt, pyt + w * ptt
        self._cov = (
            pxx + u * (pxt + nxt) + a,
            pxy + u * pyt + w * nxt,
            nxt,
            pyy + w * (pyt + nyt) + a,
            nyt,
            ptt + b,
        )
        self._head = (self._head + 1) % self._capacity
        self._count = min(self._count + 1, self._capacity)
        self._hist[self._head] = (t, ox, oy, oth, vx, vy, wz, res, *sums)
        self._t, self._odom, self._sums = t, (ox, oy, oth), sums
        self._est = (ex, ey, wrap_angle(tth + oth))
        return np.array(self._est)

    def correct(self, fix: PoseFix) -> FixResult:
        """Fold a fix into the estimate, compensating its latency (see the module).

        A fix older than the history or than the last accepted fix is stale, one stamped
        more than ``max_future_s`` after the newest odometry time invalid; a jump (beyond
        ``jump_sigma`` and beyond ``max_jump_m`` or ``max_jump_rad``) is reported and not
        applied: the caller decides whether to stop the robot.
        """
        if not self._init:
            raise ConfigurationError("correct: no estimate yet; call reset() or reseed() first")
        if not isinstance(fix, PoseFix):
            raise ConfigurationError(f"fix: expected a PoseFix, got {type(fix).__name__}")
        st = self.settings
        times = self._times()
        stamp = fix.stamp_s
        nan3 = np.full(3, np.nan)
        if (
            (self._last_fix_s is not None and stamp < self._last_fix_s)
            or stamp < float(times[0])
            or stamp < self._t - st.history_s
        ):
            self.stale += 1
            return FixResult(FixOutcome.STALE, nan3, math.nan, math.nan, math.nan)
        if stamp > self._t + st.max_future_s:
            self.invalid += 1
            return FixResult(FixOutcome.INVALID, nan3, math.nan, math.nan, math.nan)
        at = min(stamp, self._t)
        odom, before, after = self._at(at, times)
        # the prior at the stamp: the estimate's transform of odometry, the covariance
        # propagated from the anchor
        tx, ty, tth, c, s = self._tf
        prior = np.array(
            [
                tx + c * odom[0] - s * odom[1],
                ty + s * odom[0] + c * odom[1],
                wrap_angle(tth + odom[2]),
            ]
        )
        dx, dy = odom[0] - self._anchor_odom[0], odom[1] - self._anchor_odom[1]
        wdx, wdy = c * dx - s * dy, s * dx + c * dy
        p_prior = _shear(self._anchor_cov, -wdy, wdx) + _process_noise(
            self._anchor_sums, before, odom[0], odom[1], c, s
        )
        nu = fix.pose - prior
        nu[2] = wrap_angle(float(nu[2]))
        dist = math.hypot(float(nu[0]), float(nu[1]))
        s_cov = p_prior + fix.covariance
        try:
            chol = np.linalg.cholesky(s_cov)
        except np.linalg.LinAlgError:
            self.invalid += 1
            return FixResult(FixOutcome.INVALID, nu, dist, math.nan, at)
        white = np.linalg.solve(chol, nu)
        maha = float(np.sqrt(white @ white))
        if not math.isfinite(maha):
            self.invalid += 1
            return FixResult(FixOutcome.INVALID, nu, dist, math.nan, at)
        if maha > st.jump_sigma and (dist > st.max_jump_m or abs(nu[2]) > st.max_jump_rad):
            self.jumps += 1
            return FixResult(FixOutcome.JUMP, nu, dist, maha, at)
        # K = P Sᵀ⁻¹ through the Cholesky factor; Joseph form keeps the covariance PSD
        gain = np.linalg.solve(chol.T, np.linalg.solve(chol, p_prior)).T
        post = prior + gain @ nu
        ikh = np.eye(3) - gain
        p_post = ikh @ p_prior @ ikh.T + gain @ fix.covariance @ gain.T
        p_post = 0.5 * (p_post + p_post.T)
        self._anchor(float(post[0]), float(post[1]), float(post[2]), p_post, odom, after)
        self._last_fix_s = stamp
        self.accepted += 1
        return FixResult(FixOutcome.ACCEPTED, nu, dist, maha, at)

    # -- internals ---------------------------------------------------------------------------
    def _noise(
        self, vx: float, vy: float, wz: float, res: float, dt: float
    ) -> tuple[float, float]:
        """Return the position and yaw variance ``(a, b)`` a step adds (see the module)."""
        d = math.hypot(vx, vy) * dt
        a = self._kxy2 * d + self._g2 * res * res * dt
        b = self._kyr2 * abs(wz) * dt + self._kym2 * d
        return a, b

    def _set_transform(self, x: float, y: float, yaw: float) -> None:
        self._tf = (x, y, yaw, math.cos(yaw), math.sin(yaw))

    def _times(self) -> FloatArray:
        """Return the times of the history, oldest first."""
        cap = self._capacity
        order = (self._head - self._count + 1 + np.arange(self._count)) % cap
        out: FloatArray = self._hist[order, _T]
        return out

    def _row(self, k: int) -> FloatArray:
        """Return history row ``k`` (0 = the oldest kept)."""
        cap = self._capacity
        out: FloatArray = self._hist[(self._head - self._count + 1 + k) % cap]
        return out

    def _at(
        self, t: float, times: FloatArray
    ) -> tuple[tuple[float, float, float], FloatArray, FloatArray]:
        """Return odometry at time ``t`` (within the history) and the running sums there.

        A time inside a step splits it: the sums "before" hold its noise up to ``t``
        (placed at ``t``), those "after" all but its remainder (placed at its end), so
        that propagating up to ``t`` and on from ``t`` both match a step split at ``t``.
        """
        k = int(np.searchsorted(times, t, side="left"))
        row = self._row(k)
        if k == 0 or t == float(row[_T]):
            odom = (float(row[_X]), float(row[_Y]), float(row[_TH]))
            return odom, row[_SUMS].copy(), row[_SUMS].copy()
        prev = self._row(k - 1)
        vx, vy, wz, res = (float(v) for v in row[_VX : _RES + 1])
        t0 = float(prev[_T])
        odom = _step(float(prev[_X]), float(prev[_Y]), float(prev[_TH]), vx, vy, wz, t - t0)
        a1, b1 = self._noise(vx, vy, wz, res, t - t0)
        a2, b2 = self._noise(vx, vy, wz, res, float(row[_T]) - t)
        before = prev[_SUMS] + np.array(_place(a1, b1, odom[0], odom[1]))
        after = row[_SUMS] - np.array(_place(a2, b2, float(row[_X]), float(row[_Y])))
        return odom, before, after

    def _anchor(
        self,
        x: float,
        y: float,
        yaw: float,
        cov: FloatArray,
        odom: tuple[float, float, float],
        sums: FloatArray,
    ) -> None:
        """Make pose ``(x, y, yaw)`` with ``cov`` the estimate at odometry ``odom``.

        The transform becomes ``pose ∘ odom⁻¹``; the present estimate and covariance are
        propagated from there to the newest odometry.
        """
        yaw = wrap_angle(yaw)
        tth = wrap_angle(yaw - odom[2])
        c, s = math.cos(tth), math.sin(tth)
        self._set_transform(x - (c * odom[0] - s * odom[1]), y - (s * odom[0] + c * odom[1]), tth)
        self._anchor_odom = (odom[0], odom[1])
        self._anchor_sums = sums.copy()
        self._anchor_cov = cov.copy()
        ox, oy, oth = self._odom
        tx, ty = self._tf[0], self._tf[1]
        ex, ey = tx + c * ox - s * oy, ty + s * ox + c * oy
        self._est = (ex, ey, wrap_angle(tth + oth))
        self._cov = _six(
            _shear(cov, y - ey, ex - x) + _process_noise(sums, np.array(self._sums), ox, oy, c, s)
        )
