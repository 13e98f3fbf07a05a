"""Simulated motor controllers on a python-can bus, backed by the simulator's plant.

:class:`SimulatedDrives` plays the 2N controllers of the robot (eight for the paper
robot) on any python-can bus. Each axis behaves like an ODrive axis in CAN Simple mode:

* **state machine**: IDLE until ``Set_Axis_State(CLOSED_LOOP_CONTROL)``; a request is
  refused while an error is latched; ``Set_Axis_State(IDLE)`` disarms; ``Estop`` latches
  ``ESTOP_REQUESTED`` and disarms; ``Clear_Errors`` clears the latch (the axis stays IDLE).
  On entering closed loop a steering axis holds its present position and a drive axis
  speed 0;
* **command watchdog** as on an ODrive: off unless configured (``watchdog_s``, or a write
  of ``axis0.config.enable_watchdog`` / ``watchdog_timeout`` through ``RxSdo``); fed by any
  frame addressed to the axis; an armed axis that receives nothing for the timeout latches
  ``WATCHDOG_TIMER_EXPIRED`` and disarms;
* **endpoint access**: ``RxSdo`` reads and writes of the endpoints of
  :meth:`~mpc4wis.can.endpoints.EndpointTable.simulated`, answered with ``TxSdo``;
* **heartbeat** every ``CanSettings.heartbeat_period_s`` and at once when the state or the
  error changes (the real drives only send it periodically: on the robot add one heartbeat
  period to the reaction bounds of an axis error);
* **encoder estimates** every ``CanSettings.encoder_period_s``: steering position and
  velocity, wheel position (integrated) and velocity, in motor revolutions through the
  axis' direction and gear ratio;
* **physics**: every encoder period the set-points of the armed axes are handed to the
  physics source (by default :class:`mpc4wis.sim.plant.Plant`) for one period; an IDLE
  steering axis holds its angle; an IDLE drive axis **coasts** as a de-energised ODrive
  motor does (its wheel slows by rolling friction only, ``coast_decel_m_s2``), or with
  ``idle="hold"`` is commanded to speed 0.

Injectable faults (thread-safe, at any time): dropped frames (a probability per node),
delayed frames (a fixed latency per node), an axis error, a silent node (it stops
transmitting but still obeys commands, like a broken transmitter), and bus errors (error
frames). Every injection is time-stamped in :attr:`SimulatedDrives.fault_log` with the
same clock as the host's :class:`~mpc4wis.can.driver.DriveBus`.
"""

from __future__ import annotations

import heapq
import itertools
import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Protocol

import can
import numpy as np
from numpy.typing import ArrayLike

from mpc4wis.can.config import CanSettings
from mpc4wis.can.endpoints import WATCHDOG_ENABLE, WATCHDOG_TIMEOUT, EndpointTable
from mpc4wis.can.protocol import (
    HOST_TO_DRIVE,
    AxisError,
    AxisState,
    Cmd,
    Codec,
    FrameError,
    UnknownFrameError,
)
from mpc4wis.errors import ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import Robot, WheelCommand

__all__ = ["Physics", "PhysicsState", "SimCounters", "SimulatedDrives"]

Clock = Callable[[], float]


class PhysicsState(Protocol):
    """What the simulated drives read from the physics (``mpc4wis.sim.plant.PlantState``)."""

    @property
    def t_s(self) -> float:
        """Simulation time in [s]."""
        ...

    @property
    def pose(self) -> FloatArray:
        """(3,) world pose in [m, m, rad]."""
        ...

    @property
    def steer_rad(self) -> FloatArray:
        """(N,) steering angles in [rad]."""
        ...

    @property
    def speed_rad_s(self) -> FloatArray:
        """(N,) wheel speeds in [rad/s]."""
        ...


class Physics(Protocol):
    """A physics source (``mpc4wis.sim.plant.Plant`` implements it)."""

    @property
    def state(self) -> PhysicsState:
        """The present state."""
        ...

    def step(self, command: WheelCommand, dt_s: float) -> PhysicsState:
        """Hold ``command`` for ``dt_s`` seconds and return the new state."""
        ...


@dataclass(frozen=True)
class SimCounters:
    """Frame counters of the simulated drives.

    Attributes
    ----------
    tx
        Frames put on the bus.
    rx
        Commands received and applied.
    ignored
        Drive-to-host frames seen (the echo of our own frames on a multicast bus).
    unknown
        Frames outside the protocol or for nodes that are not simulated.
    malformed
        Frames of a known command with a bad payload.
    rejected
        Commands that do not fit the axis (e.g. a velocity set-point for a steering axis).
    dropped
        Frames dropped by the injected drop probability.
    silenced
        Frames not sent because their node is silent.
    delayed
        Frames held back by the injected delay.
    error_frames
        Error frames injected.
    overruns
        Physics ticks that started more than one period late.
    """

    tx: int = 0
    rx: int = 0
    ignored: int = 0
    unknown: int = 0
    malformed: int = 0
    rejected: int = 0
    dropped: int = 0
    silenced: int = 0
    delayed: int = 0
    error_frames: int = 0
    overruns: int = 0


@dataclass
class _Axis:
    node_id: int
    index: int
    steer: bool
    state: AxisState = AxisState.IDLE
    error: int = 0
    setpoint: float = 0.0  # rev (steering) or rev/s (drive)
    last_input_s: float = -np.inf
    position_rev: float = 0.0
    velocity_rev_s: float = 0.0
    control_mode: int = 0
    input_mode: int = 0
    drop_probability: float = 0.0
    drop_cmds: frozenset[int] | None = None
    delay_s: float = 0.0
    silent: bool = False
    velocity_override: float | None = None
    watchdog_on: bool = False
    watchdog_s: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)


class SimulatedDrives:
    """2N simulated drive controllers on a python-can bus.

    Parameters
    ----------
    bus
        The bus the drives sit on (the other end of the host's virtual channel, or a
        ``udp_multicast`` bus in another process).
    robot
        The drive, for the default plant.
    settings
        Node ids, directions, gear ratios, rates and the watchdog (default: the paper layout).
    physics
        The physics source; default ``mpc4wis.sim.plant.Plant(robot, plant_settings, seed,
        initial_pose)``.
    seed
        Seed of the plant and of the frame-drop generator.
    plant_settings
        ``mpc4wis.sim.plant.PlantSettings`` of the default plant.
    initial_pose
        World pose of the default plant at start.
    clock
        Monotonic clock in [s] (the same as the host's for comparable fault times).
    own_bus
        Shut ``bus`` down in :meth:`close`.
    watchdog_s
        The drives' configured command watchdog in [s]; None = off, as ODrive ships
        (``watchdog_timeout = 0``). The host can read and change it through ``RxSdo``.
    idle
        ``"coast"`` (an IDLE drive axis is de-energised: the wheel rolls on, as on an
        ODrive) or ``"hold"`` (an IDLE drive axis is commanded to speed 0).
    coast_decel_m_s2
        Rim deceleration of a coasting wheel in [m/s²] (rolling friction).
    """

    def __init__(
        self,
        bus: can.BusABC,
        robot: Robot,
        settings: CanSettings | None = None,
        physics: Physics | None = None,
        *,
        seed: int = 0,
        plant_settings: Any = None,
        initial_pose: ArrayLike = (0.0, 0.0, 0.0),
        clock: Clock = time.perf_counter,
        own_bus: bool = False,
        watchdog_s: float | None = None,
        idle: str = "coast",
        coast_decel_m_s2: float = 0.3,
    ) -> None:
        if idle not in ("coast", "hold"):
            raise ConfigurationError(f"idle: expected 'coast' or 'hold', got {idle!r}")
        if watchdog_s is not None and not (math.isfinite(watchdog_s) and watchdog_s > 0):
            raise ConfigurationError(
                f"watchdog_s: expected a positive timeout or None (off), got {watchdog_s!r}"
            )
        if not (math.isfinite(coast_decel_m_s2) and coast_decel_m_s2 >= 0):
            raise ConfigurationError(
                f"coast_decel_m_s2: must be a finite number >= 0, got {coast_decel_m_s2!r}"
            )
        self.idle = idle
        self._coast_rad_s2 = coast_decel_m_s2 / robot.wheel_radius_m
        self.endpoints = EndpointTable.simulated()
        self.bus = bus
        self.robot = robot
        self.settings = CanSettings.default(robot) if settings is None else settings
        if self.settings.n_wheels != robot.n_wheels:
            raise ConfigurationError(
                f"settings: {self.settings.n_wheels} wheels configured for a robot with "
                f"{robot.n_wheels}; give one steering and one drive axis per wheel"
            )
        if physics is None:
            physics = _default_plant(robot, plant_settings, seed, initial_pose)
        self.physics: Physics = physics
        self.codec = Codec()
        self._clock = clock
        self._own_bus = own_bus
        n = robot.n_wheels
        self._n = n
        self._axes = [
            _Axis(node_id=a.node_id, index=i, steer=i < n)
            for i, a in enumerate(self.settings.axes)
        ]
        self._by_node = {a.node_id: a for a in self._axes}
        for axis in self._axes:
            axis.watchdog_on = watchdog_s is not None
            axis.watchdog_s = 0.0 if watchdog_s is None else float(watchdog_s)
        state = self.physics.state
        steer_rev = self.settings.steer_to_motor_rev(state.steer_rad)
        for i in range(n):
            self._axes[i].position_rev = float(steer_rev[i])
            self._axes[i].setpoint = float(steer_rev[i])
        self._rng = np.random.default_rng(seed)
        self._lock = threading.RLock()
        self._heap: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()
        self._counts: dict[str, int] = dict.fromkeys(SimCounters.__dataclass_fields__, 0)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._notifier: can.Notifier | None = None
        self.fault_log: list[tuple[float, str]] = []
        self.physics_error: BaseException | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> SimulatedDrives:
        """Start listening and the physics thread; return ``self``."""
        if self._thread is None:
            self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.05)
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="sim-drives", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the physics thread and the listener (the bus stays open)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None

    def close(self) -> None:
        """Stop and (when owned) shut the bus down."""
        self.stop()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> SimulatedDrives:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- queries -------------------------------------------------------------------------------
    @property
    def counters(self) -> SimCounters:
        """The frame counters so far."""
        with self._lock:
            return SimCounters(**self._counts)

    def axis_states(self) -> dict[int, AxisState]:
        """Return the state of every node."""
        with self._lock:
            return {a.node_id: a.state for a in self._axes}

    def axis_errors(self) -> dict[int, int]:
        """Return the latched error bits of every node."""
        with self._lock:
            return {a.node_id: a.error for a in self._axes}

    def axis_events(self, node_id: int) -> list[tuple[float, str]]:
        """Return the time-stamped state changes of one node."""
        with self._lock:
            return list(self._by_node[node_id].events)

    @property
    def pose(self) -> FloatArray:
        """The physics' world pose ``(x, y, yaw)``."""
        with self._lock:
            return np.array(self.physics.state.pose, dtype=np.float64)

    # -- fault injection ---------------------------------------------------------------------
    def _nodes(self, nodes: Iterable[int] | None) -> list[_Axis]:
        if nodes is None:
            return list(self._axes)
        out = []
        for node in nodes:
            if node not in self._by_node:
                raise ConfigurationError(f"nodes: {node} is not a simulated node")
            out.append(self._by_node[node])
        return out

    def _note(self, text: str) -> float:
        now = self._clock()
        self.fault_log.append((now, text))
        return now

    def set_drop_probability(
        self,
        probability: float,
        nodes: Iterable[int] | None = None,
        cmds: Iterable[Cmd] | None = None,
    ) -> float:
        """Drop each frame sent by ``nodes`` (default all) with ``probability``.

        ``cmds`` restricts the drops to some commands (e.g. only ``Cmd.HEARTBEAT``).
        Returns the time of the injection.
        """
        if not 0.0 <= probability <= 1.0:
            raise ConfigurationError(f"probability: must lie in [0, 1], got {probability!r}")
        only = None if cmds is None else frozenset(int(c) for c in cmds)
        with self._lock:
            for axis in self._nodes(nodes):
                axis.drop_probability = float(probability)
                axis.drop_cmds = only
            return self._note(f"drop p={probability} nodes={nodes} cmds={cmds}")

    def set_delay(self, delay_s: float, nodes: Iterable[int] | None = None) -> float:
        """Delay every frame sent by ``nodes`` (default all) by ``delay_s`` seconds.

        Returns the time of the injection.
        """
        if not delay_s >= 0.0:
            raise ConfigurationError(f"delay_s: must be >= 0, got {delay_s!r}")
        with self._lock:
            for axis in self._nodes(nodes):
                axis.delay_s = float(delay_s)
            return self._note(f"delay {delay_s}s nodes={nodes}")

    def set_silent(self, node_id: int, silent: bool = True) -> float:
        """Stop (or resume) every transmission of one node; return the time."""
        with self._lock:
            self._nodes([node_id])[0].silent = silent
            return self._note(f"silent={silent} node={node_id}")

    def set_encoder_velocity(self, node_id: int, velocity_rev_s: float | None) -> float:
        """Report ``velocity_rev_s`` as one node's encoder velocity (a broken encoder).

        None restores the true value. Returns the time of the injection.
        """
        if velocity_rev_s is not None and not math.isfinite(velocity_rev_s):
            raise ConfigurationError(
                f"velocity_rev_s: a finite value or None, got {velocity_rev_s!r} (a non-finite "
                "one is refused by the encoder already)"
            )
        with self._lock:
            self._nodes([node_id])[0].velocity_override = velocity_rev_s
            return self._note(f"encoder velocity {velocity_rev_s} node={node_id}")

    def inject_axis_error(self, node_id: int, error: int = AxisError.DRV_FAULT) -> float:
        """Latch ``error`` on one axis (it disarms and reports at once); return the time."""
        with self._lock:
            axis = self._nodes([node_id])[0]
            now = self._note(f"axis error {int(error):#x} node={node_id}")
            self._latch(axis, int(error), now)
            frame = self._heartbeat(axis)
        self._emit(axis, frame, now)
        return now

    def emit_error_frames(self, count: int = 1) -> float:
        """Put ``count`` CAN error frames on the bus; return the time of the first."""
        now = self._note(f"{count} error frames")
        for _ in range(count):
            frame = can.Message(is_error_frame=True, arbitration_id=0, dlc=0)
            try:
                self.bus.send(frame)
            except can.CanError:
                continue
            with self._lock:
                self._counts["error_frames"] += 1
        return now

    def clear_faults(self) -> None:
        """Remove drops, delays and silence (latched axis errors stay until Clear_Errors)."""
        with self._lock:
            for axis in self._axes:
                axis.drop_probability = 0.0
                axis.drop_cmds = None
                axis.delay_s = 0.0
                axis.silent = False
            self._note("clear faults")

    # -- receive ------------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        """Notifier callback: apply one host command; never raises."""
        now = self._clock()
        try:
            self._handle(msg, now)
        except Exception:
            with self._lock:
                self._counts["malformed"] += 1

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            return
        try:
            frame = self.codec.decode(msg)
        except FrameError as exc:
            key = "unknown" if isinstance(exc, UnknownFrameError) else "malformed"
            with self._lock:
                self._counts[key] += 1
            return
        if frame.cmd not in HOST_TO_DRIVE:
            with self._lock:
                self._counts["ignored"] += 1
            return
        axis = self._by_node.get(frame.node_id)
        if axis is None:
            with self._lock:
                self._counts["unknown"] += 1
            return
        reply: can.Message | None = None
        s = frame.signals
        with self._lock:
            self._counts["rx"] += 1
            axis.last_input_s = now  # ODrive: any frame to the axis feeds its watchdog
            before = (axis.state, axis.error)
            if frame.cmd is Cmd.RX_SDO:
                reply = self._endpoint_access(axis, s)
            elif frame.cmd is Cmd.SET_AXIS_STATE:
                self._request_state(axis, int(s["Axis_Requested_State"]), now)
            elif frame.cmd is Cmd.ESTOP:
                self._latch(axis, AxisError.ESTOP_REQUESTED, now)
            elif frame.cmd is Cmd.CLEAR_ERRORS:
                axis.error = 0
                axis.events.append((now, "clear errors"))
            elif frame.cmd is Cmd.SET_CONTROLLER_MODE:
                axis.control_mode = int(s["Control_Mode"])
                axis.input_mode = int(s["Input_Mode"])
            elif frame.cmd is Cmd.SET_INPUT_POS and axis.steer:
                axis.setpoint = float(s["Input_Pos"])
            elif frame.cmd is Cmd.SET_INPUT_VEL and not axis.steer:
                axis.setpoint = float(s["Input_Vel"])
            else:
                self._counts["rejected"] += 1
            if (axis.state, axis.error) != before:
                reply = self._heartbeat(axis)
        if reply is not None:
            self._emit(axis, reply, now)

    def _endpoint_access(self, axis: _Axis, signals: Any) -> can.Message | None:
        """Apply an ``RxSdo`` read or write; return the ``TxSdo`` answer (None: unknown id)."""
        ident = int(signals["Endpoint_ID"])
        for name in (WATCHDOG_ENABLE, WATCHDOG_TIMEOUT):
            endpoint = self.endpoints[name]
            if endpoint.id != ident:
                continue
            if int(signals["Opcode"]) == 1:
                value = endpoint.from_raw(int(signals["Value"]))
                if name == WATCHDOG_ENABLE:
                    axis.watchdog_on = bool(value)
                elif math.isfinite(value) and value >= 0.0:
                    axis.watchdog_s = float(value)
            current = axis.watchdog_on if name == WATCHDOG_ENABLE else axis.watchdog_s
            return self.codec.endpoint_value(axis.node_id, ident, endpoint.to_raw(current))
        self._counts["rejected"] += 1
        return None

    def _request_state(self, axis: _Axis, requested: int, now: float) -> None:
        if requested == AxisState.IDLE:
            if axis.state != AxisState.IDLE:
                axis.state = AxisState.IDLE
                axis.events.append((now, "idle"))
        elif requested == AxisState.CLOSED_LOOP_CONTROL:
            if axis.error:
                axis.events.append((now, f"arm refused, error {axis.error:#x}"))
            elif axis.state != AxisState.CLOSED_LOOP_CONTROL:
                axis.state = AxisState.CLOSED_LOOP_CONTROL
                axis.setpoint = axis.position_rev if axis.steer else 0.0
                axis.last_input_s = now
                axis.events.append((now, "closed loop"))
        else:
            self._counts["rejected"] += 1

    def _latch(self, axis: _Axis, error: int, now: float) -> None:
        axis.error |= int(error)
        axis.state = AxisState.IDLE
        axis.events.append((now, f"error {axis.error:#x}"))

    def _heartbeat(self, axis: _Axis) -> can.Message:
        return self.codec.heartbeat(axis.node_id, axis.error, axis.state)

    # -- transmit ------------------------------------------------------------------------------
    def _emit(self, axis: _Axis, frame: can.Message, now: float) -> None:
        with self._lock:
            if axis.silent:
                self._counts["silenced"] += 1
                return
            if (
                axis.drop_probability > 0.0
                and (axis.drop_cmds is None or (frame.arbitration_id & 0x1F) in axis.drop_cmds)
                and self._rng.random() < axis.drop_probability
            ):
                self._counts["dropped"] += 1
                return
            if axis.delay_s > 0.0:
                # From the moment the frame leaves, not from its tick's scheduled time: a
                # physics thread catching up runs ticks stamped before the wall clock, and
                # their frames would otherwise come out sooner than the delay.
                sent = max(now, self._clock())
                heapq.heappush(self._heap, (sent + axis.delay_s, next(self._seq), frame))
                self._counts["delayed"] += 1
                self._wake.set()
                return
        self._put(frame)

    def _put(self, frame: can.Message) -> None:
        try:
            self.bus.send(frame, timeout=0.005)
        except can.CanError:
            return
        with self._lock:
            self._counts["tx"] += 1

    def _release_due(self, now: float) -> float:
        """Send the delayed frames that are due; return the next release time (inf if none)."""
        due: list[can.Message] = []
        with self._lock:
            while self._heap and self._heap[0][0] <= now:
                due.append(heapq.heappop(self._heap)[2])
            upcoming = self._heap[0][0] if self._heap else np.inf
        for frame in due:
            self._put(frame)
        return float(upcoming)

    # -- physics thread ------------------------------------------------------------------------
    def _run(self) -> None:
        period = self.settings.encoder_period_s
        hb_period = self.settings.heartbeat_period_s
        next_tick = self._clock()
        next_hb = next_tick
        try:
            while not self._stop.is_set():
                now = self._clock()
                if now >= next_tick:
                    ticks = 0
                    while now >= next_tick and ticks < 5:
                        self._tick(next_tick, period)
                        next_tick += period
                        ticks += 1
                    if ticks > 1:
                        with self._lock:
                            self._counts["overruns"] += 1
                    if now >= next_tick:
                        next_tick = now + period
                    self._publish_encoders(now)
                    if now >= next_hb:
                        self._publish_heartbeats(now)
                        next_hb += hb_period
                        if now >= next_hb:
                            next_hb = now + hb_period
                upcoming = self._release_due(self._clock())
                wait = min(next_tick, upcoming) - self._clock()
                if wait > 0:
                    self._wake.wait(timeout=wait)
                self._wake.clear()
        except BaseException as exc:  # pragma: no cover - surfaced through physics_error
            self.physics_error = exc
            raise

    def _tick(self, now: float, dt_s: float) -> None:
        """Advance the watchdogs and the physics by one encoder period."""
        n = self._n
        replies: list[tuple[_Axis, can.Message]] = []
        with self._lock:
            for axis in self._axes:
                if (
                    axis.state == AxisState.CLOSED_LOOP_CONTROL
                    and axis.watchdog_on
                    and axis.watchdog_s > 0.0
                    and now - axis.last_input_s > axis.watchdog_s
                ):
                    self._latch(axis, AxisError.WATCHDOG_TIMER_EXPIRED, now)
                    replies.append((axis, self._heartbeat(axis)))
            state = self.physics.state
            armed = np.array([a.state == AxisState.CLOSED_LOOP_CONTROL for a in self._axes])
            setpoints = np.array([a.setpoint for a in self._axes])
            steer_cmd = np.where(
                armed[:n], self.settings.motor_rev_to_steer(setpoints[:n]), state.steer_rad
            )
            if self.idle == "coast":
                # a de-energised motor: the wheel rolls on and slows by friction only
                now_speed = np.asarray(state.speed_rad_s, dtype=np.float64)
                slower = np.maximum(np.abs(now_speed) - self._coast_rad_s2 * dt_s, 0.0)
                idle_speed = np.sign(now_speed) * slower
            else:
                idle_speed = np.zeros(n)
            speed_cmd = np.where(
                armed[n:], self.settings.motor_rev_s_to_speed(setpoints[n:]), idle_speed
            )
            new = self.physics.step(WheelCommand(steer_cmd, speed_cmd), dt_s)
            steer_rev = self.settings.steer_to_motor_rev(new.steer_rad)
            drive_rev_s = self.settings.speed_to_motor_rev_s(new.speed_rad_s)
            for i in range(n):
                steer_axis, drive_axis = self._axes[i], self._axes[n + i]
                steer_axis.velocity_rev_s = (float(steer_rev[i]) - steer_axis.position_rev) / dt_s
                steer_axis.position_rev = float(steer_rev[i])
                drive_axis.velocity_rev_s = float(drive_rev_s[i])
                drive_axis.position_rev += float(drive_rev_s[i]) * dt_s
        for axis, frame in replies:
            self._emit(axis, frame, now)

    def _publish_encoders(self, now: float) -> None:
        with self._lock:
            frames = [
                (
                    a,
                    self.codec.encoder_estimates(
                        a.node_id,
                        a.position_rev,
                        a.velocity_rev_s if a.velocity_override is None else a.velocity_override,
                    ),
                )
                for a in self._axes
            ]
        for axis, frame in frames:
            self._emit(axis, frame, now)

    def _publish_heartbeats(self, now: float) -> None:
        with self._lock:
            frames = [(a, self._heartbeat(a)) for a in self._axes]
        for axis, frame in frames:
            self._emit(axis, frame, now)


def _default_plant(
    robot: Robot, plant_settings: Any, seed: int, initial_pose: ArrayLike
) -> Physics:
    """Return the simulator's kinematic plant (imported here so the CAN layer loads without it)."""
    try:
        from mpc4wis.sim.plants import make_plant
    except ImportError as exc:  # pragma: no cover - the plant ships with the package
        raise ConfigurationError(
            "physics: mpc4wis.sim.plants is not available; pass a physics source"
        ) from exc
    plant: Physics = make_plant(
        "kinematic", robot, seed=seed, initial_pose=initial_pose, settings=plant_settings
    )
    return plant
