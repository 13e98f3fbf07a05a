"""The DWA local planner: sample, roll out, score with the critic chain, choose."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot
from mpc4wis.planning.dwa.context import DwaContext
from mpc4wis.planning.dwa.core import DwaSettings, Trajectories, sample_velocities
from mpc4wis.planning.dwa.critics import Critic, stock_critics
from mpc4wis.planning.interfaces import PlannerContext, PlannerOutput

__all__ = ["DwaPlanner"]


class DwaPlanner:
    """A holonomic dynamic-window planner with a DWB-style critic chain.

    Each cycle samples ``(vx, vy, wz)`` on a grid over the dynamic window around the
    present velocity, rolls every sample out at once for ``sim_time_s`` with constant body
    velocity, lets every critic score every rollout and returns the admissible sample of
    least ``Σ scale · cost``. Implements :class:`~mpc4wis.planning.interfaces.LocalPlanner`.

    Parameters
    ----------
    robot
        The drive (its velocity and acceleration limits bound the window).
    settings
        Sampling, rollout and local-plan settings.
    critics
        The critic chain; None = :func:`~mpc4wis.planning.dwa.critics.stock_critics`.
    name
        Planner label (the configuration name in experiments).
    """

    def __init__(
        self,
        robot: Robot,
        settings: DwaSettings | None = None,
        critics: Sequence[Critic] | None = None,
        name: str = "dwa",
    ) -> None:
        if not isinstance(robot, Robot):
            raise ConfigurationError(f"robot: expected a Robot, got {type(robot)!r}")
        self.robot = robot
        self.settings = settings or DwaSettings()
        chain: list[Critic] = list(stock_critics() if critics is None else critics)
        for k, critic in enumerate(chain):
            if not isinstance(critic, Critic):
                raise ConfigurationError(
                    f"critics[{k}]: {critic!r} lacks the Critic interface (name, scale, reset, "
                    "prepare, score, debrief)"
                )
        self.critics = chain
        self.name = name
        self._times = self.settings.times_s

    def reset(self, robot: Robot) -> None:
        """Forget all state before a new run (and switch to ``robot``)."""
        self.robot = robot
        for critic in self.critics:
            critic.reset()

    def evaluate(
        self, context: PlannerContext
    ) -> tuple[Trajectories, FloatArray, dict[str, FloatArray], DwaContext]:
        """Sample, roll out and score one cycle without choosing or debriefing.

        Returns
        -------
        tuple
            The trajectories, the total cost (S,) (inf = inadmissible), each critic's
            weighted cost (S,) by name, and the cycle's context.
        """
        s = self.settings
        center = context.velocity if s.window_center == "odometry" else context.last_command
        center = np.nan_to_num(np.asarray(center, dtype=np.float64).reshape(3))
        velocities, lo, hi = sample_velocities(s, self.robot, center)
        traj = Trajectories.simulate(context.pose, velocities, self._times)
        dctx = DwaContext.build(context, s, (lo, hi))
        total = np.zeros(traj.n_samples)
        parts: dict[str, FloatArray] = {}
        for critic in self.critics:
            if critic.scale == 0.0:
                continue
            critic.prepare(dctx)
            cost = np.asarray(critic.score(traj), dtype=np.float64)
            bad = ~(cost >= 0.0) | ~np.isfinite(cost)
            weighted = np.where(bad, np.inf, critic.scale * np.where(bad, 0.0, cost))
            parts[critic.name] = weighted
            total += weighted
        return traj, total, parts, dctx

    def plan(self, context: PlannerContext) -> PlannerOutput:
        """Return the velocity command of this cycle."""
        t0 = time.perf_counter()
        traj, total, parts, dctx = self.evaluate(context)
        admissible = np.isfinite(total)
        info: dict[str, Any] = {
            "n_samples": traj.n_samples,
            "n_admissible": int(np.count_nonzero(admissible)),
            "window_lo": dctx.window[0],
            "window_hi": dctx.window[1],
        }
        if not np.any(admissible):
            velocity = np.zeros(3)
            info["status"] = "no_admissible"
            horizon = None
        else:
            best = int(np.argmin(np.where(admissible, total, np.inf)))
            velocity = traj.velocities[best].copy()
            info["status"] = "ok"
            info["cost"] = float(total[best])
            info["critic_costs"] = {name: float(c[best]) for name, c in parts.items()}
            info["index"] = best
            horizon = np.tile(velocity, (traj.times_s.size, 1))
        for critic in self.critics:
            critic.debrief(velocity)
        return PlannerOutput(
            velocity=velocity,
            horizon=horizon,
            branches=None,
            solve_time_s=time.perf_counter() - t0,
            info=info,
        )

    def __repr__(self) -> str:
        names = ", ".join(c.name for c in self.critics)
        return f"DwaPlanner(name={self.name!r}, critics=[{names}])"
