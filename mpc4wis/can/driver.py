"""The host side of the drive bus: arm, command and listen to the motor controllers.

:class:`DriveBus` works over any python-can bus (``socketcan`` on the robot, ``virtual``
or ``udp_multicast`` against :class:`~mpc4wis.can.sim_drives.SimulatedDrives`). It
receives through a :class:`can.Notifier` on its own thread and keeps, per axis, the newest
encoder estimate and heartbeat with the host time (``clock``, default
:func:`time.perf_counter`) at which they arrived, so that the loop can ask for the age of
every feedback. Unknown and malformed frames are counted and ignored. The transmit methods
(:meth:`DriveBus.arm`, :meth:`DriveBus.send_command`, ...) are meant for one thread, the
loop's.

Feedback ages count from the frame's receive time: when the bus stamps frames
(``msg.timestamp``, wall-clock as python-can and socketcan give it), the time the frame
waited before the receive thread handled it is subtracted. The latency probe
(:meth:`DriveBus.probe_latency`) reads an endpoint of every axis and measures the round
trip from the request to the answer's receive stamp: feedback that arrives regularly but
late shows there.

Safety latch: :meth:`DriveBus.disarm` sends ``Set_Axis_State(IDLE)`` to every axis and
then closes the transmit path; every later send is refused and counted in
``BusCounters.blocked_after_disarm`` until :meth:`DriveBus.arm` is called again.
"""

from __future__ import annotations

import collections
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import can
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mpc4wis.can.bus import frame_copy
from mpc4wis.can.config import CanSettings
from mpc4wis.can.protocol import (
    HOST_TO_DRIVE,
    AxisState,
    Cmd,
    Codec,
    ControlMode,
    InputMode,
    MalformedFrameError,
    UnknownFrameError,
)
from mpc4wis.errors import BusFaultError, ConfigurationError
from mpc4wis.geometry import FloatArray
from mpc4wis.model import WheelCommand

__all__ = ["BusCounters", "DriveBus", "FeedbackSnapshot", "FrameLog"]

Clock = Callable[[], float]


@dataclass(frozen=True)
class BusCounters:
    """Frame counters of a :class:`DriveBus`.

    Attributes
    ----------
    tx
        Frames sent.
    rx
        Protocol frames received and used.
    unknown
        Frames with an id outside the protocol, or from a node that is not configured.
    malformed
        Frames of a known command with a wrong length or non-finite values.
    ignored
        Host-to-drive commands seen on the bus (e.g. the echo of our own frames).
    error_frames
        CAN error frames.
    tx_failures
        Sends that raised :class:`can.CanError`.
    blocked_after_disarm
        Sends refused because the bus was disarmed.
    """

    tx: int = 0
    rx: int = 0
    unknown: int = 0
    malformed: int = 0
    ignored: int = 0
    error_frames: int = 0
    tx_failures: int = 0
    blocked_after_disarm: int = 0


@dataclass(frozen=True)
class FeedbackSnapshot:
    """The newest feedback of every axis at one instant.

    Axis arrays have 2N entries in :attr:`CanSettings.axes` order (steering axes, then
    drive axes); wheel arrays have N.

    Attributes
    ----------
    t_s
        Host time of the snapshot (``clock``) in [s].
    steer_rad
        (N,) steering angles from the newest encoder estimates in [rad] (0 before any).
    speed_rad_s
        (N,) wheel speeds from the newest encoder estimates in [rad/s] (0 before any).
    feedback_age_s
        (2N,) age of each axis' newest encoder estimate in [s] (inf before any).
    heartbeat_age_s
        (2N,) age of each axis' newest heartbeat in [s] (inf before any).
    latency_s
        (2N,) round trip of each axis' newest answered latency probe in [s] (NaN before
        any).
    probe_misses
        (2N,) consecutive latency probes of each axis left unanswered.
    late_probes
        (2N,) consecutive answers of each axis slower than the probe's bound.
    axis_error
        (2N,) ``Axis_Error`` of the newest heartbeat (0 before any).
    axis_state
        (2N,) ``Axis_State`` of the newest heartbeat (0 = UNDEFINED before any).
    """

    t_s: float
    steer_rad: FloatArray
    speed_rad_s: FloatArray
    feedback_age_s: FloatArray
    heartbeat_age_s: FloatArray
    axis_error: NDArray[np.int64]
    axis_state: NDArray[np.int64]
    latency_s: FloatArray | None = None
    probe_misses: NDArray[np.int64] | None = None
    late_probes: NDArray[np.int64] | None = None


class FrameLog:
    """A frame logger around :class:`can.Logger` (``.blf``, ``.log``, ``.asc`` ...).

    :meth:`write` only queues a copy of the frame; a background thread writes the file, so
    logging adds next to nothing to the real-time loop's work.

    Parameters
    ----------
    path
        Output file; the format follows the suffix (see :class:`can.Logger`).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._writer: Any = can.Logger(str(self.path))
        except ValueError as exc:
            raise ConfigurationError(
                f"log file {self.path}: {exc}; use a suffix python-can writes (.blf, .log, .asc)"
            ) from exc
        except OSError as exc:
            raise ConfigurationError(f"log file {self.path}: cannot be written ({exc})") from exc
        self._queue: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self._open = True
        self.frames = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._drain, name="frame-log", daemon=True)
        self._thread.start()

    def write(self, msg: can.Message, is_rx: bool = True) -> None:
        """Queue one frame for the file (no-op after :meth:`close`)."""
        if not self._open:
            return
        self._queue.put(frame_copy(msg, msg.timestamp or time.time(), is_rx=is_rx))

    def _drain(self) -> None:
        while True:
            entry = self._queue.get()
            if entry is None:
                break
            try:
                self._writer.on_message_received(entry)
            except Exception:
                self.errors += 1
            else:
                self.frames += 1

    def close(self) -> None:
        """Write the queued frames, then flush and close the file."""
        if self._open:
            self._open = False
            self._queue.put(None)
            self._thread.join(timeout=10.0)
            self._writer.stop()


class DriveBus:
    """Arm, disarm and command the drive axes, and receive their feedback.

    Parameters
    ----------
    bus
        Any python-can bus; the caller keeps ownership unless ``own_bus`` is True.
    settings
        Node ids, directions and gear ratios of the axes.
    clock
        Monotonic host clock in [s] used to time-stamp feedback.
    frame_log
        Optional path of a python-can log file that receives every frame sent and received.
    own_bus
        Shut ``bus`` down in :meth:`close`.
    send_timeout_s
        Timeout passed to :meth:`can.BusABC.send` in [s].
    """

    def __init__(
        self,
        bus: can.BusABC,
        settings: CanSettings,
        *,
        clock: Clock = time.perf_counter,
        frame_log: str | Path | None = None,
        own_bus: bool = False,
        send_timeout_s: float = 0.005,
    ) -> None:
        self.bus = bus
        self.settings = settings
        self.codec = Codec()
        self._clock = clock
        self._own_bus = own_bus
        self._send_timeout_s = send_timeout_s
        self._n = settings.n_wheels
        m = 2 * self._n
        # the axes as plain floats for send_command (the settings are frozen)
        self._steer_nodes = tuple(a.node_id for a in settings.steer_axes)
        self._drive_nodes = tuple(a.node_id for a in settings.drive_axes)
        self._steer_offset = tuple(float(a.offset_rad) for a in settings.steer_axes)
        self._steer_scale = tuple(float(a.rev_per_rad) for a in settings.steer_axes)
        self._drive_scale = tuple(float(a.rev_per_rad) for a in settings.drive_axes)
        self._zero_ff = [0.0] * self._n
        self._lock = threading.Lock()
        # the axis tables are rows of two blocks, so that a snapshot copies or subtracts
        # each block in one numpy call (a call on an 8-element array costs its overhead)
        self._floats = np.zeros((5, m))
        self._pos_rev, self._vel_rev_s, self._fb_time, self._hb_time, self._latency = self._floats
        self._times = self._floats[2:4]  # the receive times of estimates and heartbeats
        self._fb_time[:] = -np.inf
        self._hb_time[:] = -np.inf
        self._latency[:] = np.nan
        self._ints = np.zeros((4, m), dtype=np.int64)
        self._axis_error, self._axis_state, self._probe_misses, self._late_probes = self._ints
        self._probe_sent = np.full(m, np.nan)  # wall time of an unanswered probe
        self._every_estimate = False  # True once every axis has sent an encoder estimate
        # per axis the estimate a wheel reading comes from (a steering axis' position, a
        # drive axis' velocity) as an index into the float block, and its motor scale
        self._wheel_index = np.concatenate((np.arange(self._n), m + np.arange(self._n, m)))
        self._wheel_scale = np.array(self._steer_scale + self._drive_scale)
        self._wheel_offset = np.array(self._steer_offset)
        self._late_s = math.inf
        self._probe_endpoint: int | None = None
        self._answers: dict[tuple[int, int], tuple[int, float]] = {}
        self._answered = threading.Condition(self._lock)
        tx_keys = ("tx", "tx_failures", "blocked_after_disarm")
        self._counts: dict[str, int] = {
            k: 0 for k in BusCounters.__dataclass_fields__ if k not in tx_keys
        }
        self._tx_counts: dict[str, int] = dict.fromkeys(tx_keys, 0)
        self._error_times: collections.deque[float] = collections.deque()
        self._consecutive_failures = 0
        self._tx_closed = False
        self._armed = False
        self.log = FrameLog(frame_log) if frame_log is not None else None
        self._notifier: can.Notifier | None = None
        self._closed = False
        self.last_rx_error: str | None = None

    # -- lifecycle ----------------------------------------------------------------------------
    def start(self) -> DriveBus:
        """Start receiving (idempotent) and return ``self``."""
        if self._notifier is None:
            self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.05)
        return self

    def close(self) -> None:
        """Stop receiving, close the frame log and (when owned) shut the bus down."""
        if self._closed:
            return
        self._closed = True
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self.log is not None:
            self.log.close()
        if self._own_bus:
            self.bus.shutdown()

    def __enter__(self) -> DriveBus:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- receive --------------------------------------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        """Notifier callback: decode one frame and update the axis tables; never raises."""
        now = self._clock()
        stamp = float(msg.timestamp or 0.0)
        if stamp > 0.0:
            # the frame arrived before this thread handled it: age it from its stamp
            waited = time.time() - stamp
            if 0.0 < waited < 1.0:
                now -= waited
        try:
            self._handle(msg, now)
        except Exception as exc:
            with self._lock:
                self._counts["malformed"] += 1
                self.last_rx_error = f"{type(exc).__name__}: {exc}"
        if self.log is not None:
            self.log.write(msg, is_rx=True)

    def _handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame:
            with self._lock:
                self._counts["error_frames"] += 1
                self._error_times.append(now)
            return
        try:
            frame = self.codec.decode(msg)
        except UnknownFrameError:
            with self._lock:
                self._counts["unknown"] += 1
            return
        except MalformedFrameError as exc:
            with self._lock:
                self._counts["malformed"] += 1
                self.last_rx_error = str(exc)
            return
        index = self.settings.axis_index(frame.node_id)
        if frame.cmd in HOST_TO_DRIVE:
            with self._lock:
                self._counts["ignored"] += 1
            return
        if index is None:
            with self._lock:
                self._counts["unknown"] += 1
            return
        s = frame.signals
        with self._lock:
            if frame.cmd is Cmd.GET_ENCODER_ESTIMATES:
                self._pos_rev[index] = s["Pos_Estimate"]
                self._vel_rev_s[index] = s["Vel_Estimate"]
                self._fb_time[index] = now
                if not self._every_estimate:
                    self._every_estimate = bool(np.all(np.isfinite(self._fb_time)))
            elif frame.cmd is Cmd.HEARTBEAT:
                self._axis_error[index] = int(s["Axis_Error"])
                self._axis_state[index] = int(s["Axis_State"])
                self._hb_time[index] = now
            elif frame.cmd is Cmd.TX_SDO:
                ident = int(s["Endpoint_ID"])
                self._answers[(frame.node_id, ident)] = (int(s["Value"]), now)
                if ident == self._probe_endpoint and np.isfinite(self._probe_sent[index]):
                    stamp = frame.timestamp if frame.timestamp > 0 else time.time()
                    rtt = max(stamp - self._probe_sent[index], 0.0)
                    self._latency[index] = rtt
                    self._probe_sent[index] = np.nan
                    self._probe_misses[index] = 0
                    late = rtt > self._late_s
                    self._late_probes[index] = self._late_probes[index] + 1 if late else 0
                self._answered.notify_all()
            self._counts["rx"] += 1

    # -- queries ----------------------------------------------------------------------------------
    @property
    def counters(self) -> BusCounters:
        """The frame counters so far."""
        with self._lock:
            return BusCounters(**{**self._counts, **self._tx_counts})

    @property
    def armed(self) -> bool:
        """True between :meth:`arm` and :meth:`disarm`."""
        return self._armed

    @property
    def tx_closed(self) -> bool:
        """True after :meth:`disarm`: nothing is sent until :meth:`arm`."""
        return self._tx_closed

    @property
    def consecutive_send_failures(self) -> int:
        """Number of failed sends since the last successful one."""
        return self._consecutive_failures

    def error_frames_within(self, window_s: float, now: float | None = None) -> int:
        """Return how many error frames arrived within the last ``window_s`` seconds."""
        now = self._clock() if now is None else now
        with self._lock:
            while self._error_times and self._error_times[0] < now - window_s:
                self._error_times.popleft()
            return len(self._error_times)

    def snapshot(self, now: float | None = None) -> FeedbackSnapshot:
        """Return the newest feedback of every axis and its age at ``now`` (default: clock)."""
        now = self._clock() if now is None else now
        n = self._n
        with self._lock:
            ints = self._ints.copy()
            ages = now - self._times
            wheel = self._floats.take(self._wheel_index)
            latency = self._latency.copy()
            every_estimate = self._every_estimate
        fb = ages[0]  # rows by index: iterating a 2-D array costs more
        # the arithmetic of CanSettings.motor_rev_to_steer / motor_rev_s_to_speed
        np.divide(wheel, self._wheel_scale, out=wheel)
        wheel[:n] += self._wheel_offset
        if not (every_estimate and math.isfinite(now)):
            wheel[~np.isfinite(fb)] = 0.0  # 0 until an axis' first estimate
        return FeedbackSnapshot(
            t_s=now,
            steer_rad=wheel[:n],
            speed_rad_s=wheel[n:],
            feedback_age_s=fb,
            heartbeat_age_s=ages[1],
            axis_error=ints[0],
            axis_state=ints[1],
            latency_s=latency,
            probe_misses=ints[2],
            late_probes=ints[3],
        )

    # -- transmit ---------------------------------------------------------------------------------
    def _send(self, msg: can.Message, *, while_closed: bool = False) -> bool:
        """Send one frame unless disarmed; count failures; return True on success.

        ``while_closed`` lets a read through the disarm latch (it moves nothing).
        """
        counts = self._tx_counts  # written by the sending thread only: no lock needed
        if self._tx_closed and not while_closed:
            counts["blocked_after_disarm"] += 1
            return False
        try:
            self.bus.send(msg, timeout=self._send_timeout_s)
        except can.CanError:
            self._consecutive_failures += 1
            counts["tx_failures"] += 1
            return False
        self._consecutive_failures = 0
        counts["tx"] += 1
        if self.log is not None:
            self.log.write(msg, is_rx=False)
        return True

    def arm(self, clear_errors: bool = False) -> int:
        """Select the control modes and request closed-loop control on every axis.

        Steering axes run position control with the position filter, drive axes velocity
        control with the velocity ramp. Re-opens the transmit path closed by :meth:`disarm`.

        Parameters
        ----------
        clear_errors
            Send ``Clear_Errors`` first (an operator decision: a latched error means a drive
            stopped for a reason).

        Returns
        -------
        int
            Number of frames sent.
        """
        self._tx_closed = False
        sent = 0
        n = self._n
        for i, axis in enumerate(self.settings.axes):
            if clear_errors:
                sent += self._send(self.codec.clear_errors(axis.node_id))
            if i < n:
                mode = self.codec.set_controller_mode(
                    axis.node_id, ControlMode.POSITION_CONTROL, InputMode.POS_FILTER
                )
            else:
                mode = self.codec.set_controller_mode(
                    axis.node_id, ControlMode.VELOCITY_CONTROL, InputMode.VEL_RAMP
                )
            sent += self._send(mode)
            sent += self._send(
                self.codec.set_axis_state(axis.node_id, AxisState.CLOSED_LOOP_CONTROL)
            )
        self._armed = True
        return sent

    def disarm(self) -> int:
        """Request IDLE on every axis, then refuse every further send until :meth:`arm`.

        Returns
        -------
        int
            Number of IDLE requests sent successfully.
        """
        if self._tx_closed:
            return 0
        sent = 0
        for axis in self.settings.axes:
            sent += self._send(self.codec.set_axis_state(axis.node_id, AxisState.IDLE))
        self._tx_closed = True
        self._armed = False
        return sent

    def wait_disarmed(self, timeout_s: float = 1.0, poll_s: float = 0.01) -> bool:
        """Return True once every axis's heartbeat reports IDLE, False after ``timeout_s``.

        Confirms a :meth:`disarm`: over a network bus (UDP multicast) the IDLE requests may
        still be on their way when the caller would close the bus, leaving a drive armed.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            if bool(np.all(self.snapshot().axis_state == AxisState.IDLE)):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def estop(self, node_ids: list[int] | None = None, *, after_disarm: bool = False) -> int:
        """Send ``Estop`` (the drives latch an error) and close the transmit path.

        Parameters
        ----------
        node_ids
            The axes to stop (None: every axis).
        after_disarm
            Send even though :meth:`disarm` closed the transmit path: the escalation when
            an axis did not confirm IDLE.
        """
        if self._tx_closed and not after_disarm:
            return 0
        nodes = [a.node_id for a in self.settings.axes] if node_ids is None else node_ids
        self._tx_closed = False
        sent = sum(self._send(self.codec.estop(node)) for node in nodes)
        self._tx_closed = True
        self._armed = False
        return sent

    def read_endpoint(self, node_id: int, endpoint_id: int, timeout_s: float = 0.1) -> int | None:
        """Read one endpoint of one axis; return its raw 32-bit value (None: no answer).

        Works while disarmed (a read moves nothing). Blocks until the ``TxSdo`` answer
        arrives or ``timeout_s`` passes; meant for the checks before arming, not the loop.
        """
        return self.read_endpoints([(node_id, endpoint_id)], timeout_s)[(node_id, endpoint_id)]

    def read_endpoints(
        self, keys: Sequence[tuple[int, int]], timeout_s: float = 0.1
    ) -> dict[tuple[int, int], int | None]:
        """Read several ``(node_id, endpoint_id)`` at once; return each raw value or None.

        Every request goes out before any answer is awaited, so silent drives cost one
        ``timeout_s`` [s] in all, not one per read. Works while disarmed.
        """
        wanted = [(int(n), int(e)) for n, e in keys]
        with self._lock:
            for key in wanted:
                self._answers.pop(key, None)
        sent = [
            key for key in wanted if self._send(self.codec.read_endpoint(*key), while_closed=True)
        ]
        deadline = time.monotonic() + timeout_s
        with self._answered:
            while not all(key in self._answers for key in sent):
                left = deadline - time.monotonic()
                if left <= 0.0:
                    break
                self._answered.wait(left)
            return {
                key: (self._answers[key][0] if key in self._answers else None) for key in wanted
            }

    def write_endpoint(self, node_id: int, endpoint_id: int, raw: int) -> bool:
        """Write the raw 32-bit value of one endpoint of one axis; return True when sent."""
        return self._send(self.codec.write_endpoint(node_id, endpoint_id, raw))

    def probe_latency(self, endpoint_id: int, late_s: float = math.inf) -> int:
        """Send one latency probe (a read of ``endpoint_id``) to every axis.

        The answer's receive stamp minus the request's send time is the axis' round trip
        (:attr:`FeedbackSnapshot.latency_s`); a probe still unanswered when the next one is
        sent counts as missed (:attr:`FeedbackSnapshot.probe_misses`); answers slower than
        ``late_s`` [s] in a row are counted (:attr:`FeedbackSnapshot.late_probes`). Feeds
        the drives' watchdogs like any other frame. Returns the number of frames sent.
        """
        sent = 0
        with self._lock:
            self._probe_endpoint = int(endpoint_id)
            self._late_s = float(late_s)
            missed = np.isfinite(self._probe_sent)
            self._probe_misses[missed] += 1
        for i, axis in enumerate(self.settings.axes):
            # the send time is set before the send: an answer can come back (on the receive
            # thread) before the send returns, and must find its own probe's time, not the
            # last one's (that read a round trip of one probe period)
            with self._lock:
                self._probe_sent[i] = time.time()
            if self._send(self.codec.read_endpoint(axis.node_id, endpoint_id)):
                sent += 1
            else:
                with self._lock:
                    self._probe_sent[i] = np.nan
        return sent

    def send_command(
        self, command: WheelCommand, steer_rate_rad_s: ArrayLike | None = None
    ) -> int:
        """Send a steering position to every steering axis and a speed to every drive axis.

        Parameters
        ----------
        command
            (N,) steering angles [rad] and wheel speeds [rad/s].
        steer_rate_rad_s
            Optional (N,) steering-rate feed-forward in [rad/s].

        Returns
        -------
        int
            Number of frames sent (0 after :meth:`disarm`).

        Raises
        ------
        BusFaultError
            When the command is not finite or has the wrong shape (nothing is sent).
        """
        steer = np.asarray(command[0], dtype=np.float64)
        speed = np.asarray(command[1], dtype=np.float64)
        n = self._n
        if steer.shape != (n,) or speed.shape != (n,):
            raise BusFaultError(
                f"command: expected {n} steering angles and {n} speeds, got shapes "
                f"{steer.shape} and {speed.shape}"
            )
        # 2N values: a few float operations per frame cost less than numpy on 4 elements
        values = steer.tolist() + speed.tolist()
        if not all(map(math.isfinite, values)):
            raise BusFaultError("command: NaN or infinite set-point; nothing was sent")
        if steer_rate_rad_s is None:
            ff = self._zero_ff
        else:
            rate = np.asarray(steer_rate_rad_s, dtype=np.float64)
            ff = self.settings.steer_rate_to_motor_rev_s(
                np.where(np.isfinite(rate), rate, 0.0)
            ).tolist()
        sent = 0
        codec, send = self.codec, self._send
        # the arithmetic of CanSettings.steer_to_motor_rev / speed_to_motor_rev_s
        for node, angle, offset, scale, rate_ff in zip(
            self._steer_nodes, values[:n], self._steer_offset, self._steer_scale, ff, strict=True
        ):
            sent += send(codec.set_input_pos(node, (angle - offset) * scale, rate_ff))
        for node, wheel, scale in zip(
            self._drive_nodes, values[n:], self._drive_scale, strict=True
        ):
            sent += send(codec.set_input_vel(node, wheel * scale))
        return sent
