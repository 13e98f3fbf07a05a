"""Types shared by the simulator, the planners and the real-time loop.

A local planner (the DWA reference, the MPC tracker, the simple follower) sees the world
through a :class:`PlannerContext` and answers with a :class:`PlannerOutput`; the runner and
the CAN loop call every planner through the :class:`LocalPlanner` protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from mpc4wis.errors import check_finite, check_flags, check_positive
from mpc4wis.footprint import Footprint
from mpc4wis.geometry import FloatArray

if TYPE_CHECKING:
    from mpc4wis.model import Robot

__all__ = ["CostmapLike", "Goal", "LocalPlanner", "PlannerContext", "PlannerOutput"]


@dataclass(frozen=True)
class Goal:
    """One waypoint of a scenario.

    Attributes
    ----------
    x_m, y_m
        Position in the world frame in [m].
    yaw_rad
        Required heading in [rad], or None when the heading is free.
    xy_tolerance_m
        The goal counts as reached within this distance in [m].
    yaw_tolerance_rad
        ... and within this heading error in [rad] (ignored when ``yaw_rad`` is None).
    stop
        True when the robot must come to rest at this goal (the last goal always does).
    """

    x_m: float
    y_m: float
    yaw_rad: float | None = None
    xy_tolerance_m: float = 0.25
    yaw_tolerance_rad: float = 0.35
    stop: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "x_m", check_finite(self.x_m, "goal x_m"))
        set_(self, "y_m", check_finite(self.y_m, "goal y_m"))
        if self.yaw_rad is not None:
            set_(self, "yaw_rad", check_finite(self.yaw_rad, "goal yaw_rad"))
        set_(self, "xy_tolerance_m", check_positive(self.xy_tolerance_m, "goal xy_tolerance_m"))
        set_(
            self,
            "yaw_tolerance_rad",
            check_positive(self.yaw_tolerance_rad, "goal yaw_tolerance_rad"),
        )
        check_flags(self, ("stop",), prefix="goal ")

    @property
    def xy(self) -> FloatArray:
        """The position ``(x, y)`` in [m]."""
        return np.array([self.x_m, self.y_m])


@runtime_checkable
class CostmapLike(Protocol):
    """What a local planner needs of a costmap (see :class:`mpc4wis.planning.costmap.Costmap`)."""

    def clearance_at(
        self, xy_m: FloatArray, interpolation: Literal["nearest", "bilinear"] | None = None
    ) -> FloatArray:
        """Return the distance [m] from each point (..., 2) to the nearest obstacle cell.

        ``interpolation`` picks how a grid map reads between cells (None: its default);
        a map with exact distances may ignore it.
        """
        ...

    def cost_at(self, xy_m: FloatArray) -> FloatArray:
        """Return the inflated cost in [0, 1] at each point (..., 2); 1 = lethal, NaN never."""
        ...


#: A circle of 0.3 m: the footprint of a context built without one.
_DEFAULT_FOOTPRINT = Footprint.circle(0.3)


@dataclass(frozen=True)
class PlannerContext:
    """Everything a local planner may read in one planning cycle.

    Attributes
    ----------
    t_s
        Simulation or wall time in [s].
    pose
        Estimated world pose ``(x, y, yaw)`` in [m, m, rad] (noisy, as from localisation).
    velocity
        Body velocity ``(vx, vy, wz)`` from odometry in [m/s, m/s, rad/s].
    last_command
        The previous body-velocity command in [m/s, m/s, rad/s].
    path
        (M, 2) global path in the world frame in [m], from the robot towards ``goal``.
    goal
        The active goal.
    costmap
        The inflated costmap (world frame).
    robot
        The drive.
    branches
        (N,) present branch per wheel, +1 forward / -1 reversed.
    footprint
        The robot's collision footprint (the planners check their predictions with it).
    upcoming
        The goals after ``goal``, in order (empty where the mission is not known ahead):
        planners may prepare for the legs that follow (e.g. pick branches at rest that
        hold them).
    """

    t_s: float
    pose: FloatArray
    velocity: FloatArray
    last_command: FloatArray
    path: FloatArray
    goal: Goal
    costmap: CostmapLike
    robot: Robot
    branches: NDArray[np.int8]
    footprint: Footprint = _DEFAULT_FOOTPRINT
    upcoming: tuple[Goal, ...] = ()

    @property
    def footprint_radius_m(self) -> float:
        """Radius [m] of the smallest circle around the body origin that holds the robot."""
        return self.footprint.circumscribed_radius_m


@dataclass(frozen=True)
class PlannerOutput:
    """A local planner's answer.

    Attributes
    ----------
    velocity
        Commanded body velocity ``(vx, vy, wz)`` in [m/s, m/s, rad/s]; never NaN.
    horizon
        (K, 3) planned velocities over the horizon, or None.
    branches
        Requested branch vector (N,) when the planner wants a flip, else None.
    solve_time_s
        Wall time the planner spent in this cycle in [s].
    info
        Planner-specific diagnostics (costs, piece used, status, ...).
    """

    velocity: FloatArray
    horizon: FloatArray | None = None
    branches: NDArray[np.int8] | None = None
    solve_time_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class LocalPlanner(Protocol):
    """A local planner run by the closed-loop runner at its planning rate."""

    name: str

    def reset(self, robot: Robot) -> None:
        """Forget all state before a new run."""
        ...

    def plan(self, context: PlannerContext) -> PlannerOutput:
        """Return the velocity command for this cycle."""
        ...
