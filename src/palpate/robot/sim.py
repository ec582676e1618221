"""A simulated dVRK arm: tool-tip kinematics on a simulated clock, with injectable faults.

:class:`SimulatedRobot` follows the CRTK interface of :class:`~palpate.robot.Robot`:

* ``move_cp`` interpolates a straight line with a trapezoidal speed profile
  (``move_speed``, ``max_acceleration``); the travel time is path length over speed
  (plus the ramps), counted on a simulated clock that only :meth:`sleep` and
  ``MoveHandle.wait`` advance, so tests never sleep for real.
* ``servo_cp`` sets the setpoint directly; a step faster than ``max_speed`` over the
  time since the previous setpoint is refused (``SafetyError``), as a dVRK would fault
  on the tracking error such a jump causes.
* Positioning error: the arm settles at ``goal + e(goal)``, where ``e`` is a smooth,
  seeded error field (a sum of plane waves, wavelengths 3-8 cm) whose RMS length is
  ``position_error`` metres (1 mm by default, the dVRK's mm-level accuracy).
  ``measured_cp`` reports where the tip really is (``goal + e(goal)``), so the error
  shows as targets not being reached exactly. Because ``e`` is a function of the goal,
  a resumed session re-commanding the same goals lands on the same positions.
* Faults (:class:`Faults`): FAULT at a time or after N motion commands, stale or
  invalid ``measured_cp`` (timestamp frozen or 0), moves that never finish, rejected
  motion commands, tracking lag and a stuck joint. In FAULT every motion command is
  dropped (as the dVRK does) and logged; there is no automatic re-enable.
* :attr:`commands` logs every command received (:class:`~palpate.robot.Command`), so a
  test can assert that nothing moved the arm after a fault.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, RobotTimeout, SafetyError
from palpate.robot.interface import Command, OperatingState, Pose, _as_position

__all__ = ["Faults", "SimulatedRobot", "ErrorField"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Faults:
    """Faults to inject into a :class:`SimulatedRobot` (times in simulated seconds).

    ``fault_at`` / ``fault_after``: enter FAULT at that clock time, or once that many
    motion commands were accepted, with ``fault_message``. ``stale_after``:
    ``measured_cp`` stops updating (its timestamp freezes). ``invalid_after``: its
    timestamp becomes 0 (invalid data). ``hang_after``: the k-th ``move_cp`` (0-based)
    and later never finish. ``reject_after``: the k-th motion command (0-based) and later
    are dropped with ``reject_message``. ``tracking_lag``: time constant, seconds, of a
    first-order lag of the tip behind the ``servo_cp`` setpoint from ``lag_after`` until
    ``lag_until`` (at speed v the tip trails by about v * lag). ``stuck_after``: the tip
    stops moving (a stuck joint) while setpoints keep arriving. ``glitch`` (3,) metres:
    an offset added to ``measured_cp`` between ``glitch_after`` and ``glitch_until`` (a
    reading dropout, as the dVRK's pots check sees).
    """

    fault_at: float | None = None
    fault_after: int | None = None
    fault_message: str = "tracking error (injected)"
    stale_after: float | None = None
    invalid_after: float | None = None
    hang_after: int | None = None
    reject_after: int | None = None
    reject_message: str = "IK failed: too close to RCM (injected)"
    tracking_lag: float = 0.0
    lag_after: float | None = None
    lag_until: float | None = None
    stuck_after: float | None = None
    glitch: tuple[float, float, float] = (0.0, 0.0, 0.0)
    glitch_after: float | None = None
    glitch_until: float | None = None

    def __post_init__(self) -> None:
        for name in ("fault_at", "stale_after", "invalid_after", "lag_after", "lag_until", "stuck_after", "glitch_after", "glitch_until"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"Faults.{name} must be a time >= 0 s or None; got {v!r}")
        for name in ("fault_after", "hang_after", "reject_after"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int) and v >= 0):
                raise ConfigError(f"Faults.{name} must be an integer >= 0 or None; got {v!r}")
        if not (math.isfinite(self.tracking_lag) and self.tracking_lag >= 0):
            raise ConfigError(f"Faults.tracking_lag must be >= 0 s; got {self.tracking_lag!r}")


class ErrorField:
    """A smooth, seeded 3D error field ``e(p)`` with RMS length ``rms`` metres.

    ``e_i(p) = A sum_k c_ik sin(w_ik . p + phi_ik)`` with 4 waves per axis, random
    directions, wavelengths uniform in [3, 8] cm and ``sum_k c_ik^2 = 1``, so that
    ``E|e|^2 = 3 A^2 / 2 = rms^2``.
    """

    def __init__(self, rms: float, seed: int) -> None:
        if not (math.isfinite(rms) and rms >= 0):
            raise ConfigError(f"position_error must be >= 0 metres; got {rms!r}")
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0xE770]))
        k = 4
        dirs = rng.normal(size=(3, k, 3))
        dirs /= np.linalg.norm(dirs, axis=2, keepdims=True)
        lam = rng.uniform(0.03, 0.08, size=(3, k, 1))
        self._w = dirs * (2 * math.pi / lam)
        self._phi = rng.uniform(0, 2 * math.pi, size=(3, k))
        c = rng.normal(size=(3, k))
        self._c = c / np.linalg.norm(c, axis=1, keepdims=True)
        self._amp = rms * math.sqrt(2.0 / 3.0)
        self.rms = float(rms)

    def __call__(self, p: F64) -> F64:
        if self._amp == 0.0:
            return np.zeros(3)
        phase = np.einsum("akj,j->ak", self._w, p) + self._phi
        return np.asarray(self._amp * np.sum(self._c * np.sin(phase), axis=1), dtype=np.float64)


@dataclass
class _Move:
    start: F64
    goal: F64
    t0: float
    duration: float
    hangs: bool
    rejected: str = ""
    stopped_at: float | None = None


class _Handle:
    """Move handle for the simulated arm: ``wait`` advances the simulated clock."""

    def __init__(self, robot: SimulatedRobot, move: _Move | None) -> None:
        self._robot = robot
        self._move = move

    def is_busy(self) -> bool:
        m = self._move
        if m is None or m.rejected or m.stopped_at is not None:
            return False
        return m.hangs or self._robot.now() < m.t0 + m.duration

    def wait(self, timeout: float = 30.0, *, watch: Callable[[], object] | None = None, watch_period: float = 0.01) -> bool:
        """Advance the simulated clock until the move ends (True) or ``timeout`` s pass,
        the move is rejected, stopped or the arm faults (False). With ``watch``, the
        clock advances in steps of at most ``watch_period`` s and ``watch()`` is called
        after each step while the move runs; an exception from it propagates (the move
        is left running: the caller holds)."""
        m = self._move
        if m is None or m.rejected:
            return False
        if m.stopped_at is not None:
            return False
        if watch is not None:
            return self._watched(m, timeout, watch, watch_period)
        if m.hangs:
            self._robot.sleep(timeout)
            return False
        end = m.t0 + m.duration
        remaining = end - self._robot.now()
        if remaining > timeout:
            self._robot.sleep(timeout)
            return False
        if remaining > 0:
            self._robot.sleep(remaining)
        return self._completed(m)

    def _completed(self, m: _Move) -> bool:
        # A fault or a hold during the move stops it.
        return self._robot._move is m and m.stopped_at is None and self._robot.operating_state() is not OperatingState.FAULT

    def _watched(self, m: _Move, timeout: float, watch: Callable[[], object], period: float) -> bool:
        if not (math.isfinite(period) and period > 0):
            raise ConfigError(f"watch_period must be > 0 s; got {period!r}")
        robot = self._robot
        stop = robot.now() + timeout
        end = math.inf if m.hangs else m.t0 + m.duration
        while True:
            now = robot.now()
            if now >= end:
                return self._completed(m)
            if now >= stop:
                return False
            robot.sleep(min(period, end - now, stop - now))
            if m.stopped_at is not None or robot.operating_state() is OperatingState.FAULT:
                return False
            if robot.now() < end:
                watch()


class SimulatedRobot:
    """A simulated PSM tool tip (see the module docstring). All lengths in metres.

    Parameters (keyword-only)
    ----------
    name:
        Arm name (``PSM1``).
    position_error:
        RMS length, metres, of the seeded error between a goal and where the tip settles.
    seed:
        Seed of the error field.
    max_speed, max_acceleration:
        Limits, m/s and m/s^2; ``servo_cp`` steps faster than ``max_speed`` are refused.
    move_speed:
        Cruise speed of ``move_cp`` trajectories, m/s (<= ``max_speed``).
    home_position:
        Where ``home()`` goes, (3,) metres.
    reach_min, reach_max:
        Corners of the reachable box, (3,) metres; a goal outside is rejected ("IK").
    faults:
        :class:`Faults` to inject (or a dict of its fields, as a URL or run spec gives).
    """

    def __init__(
        self,
        *,
        name: str = "PSM1",
        position_error: float = 1e-3,
        seed: int = 0,
        max_speed: float = 0.05,
        max_acceleration: float = 0.5,
        move_speed: float = 0.02,
        home_position: ArrayLike = (0.0, 0.0, -0.05),
        reach_min: ArrayLike = (-0.25, -0.25, -0.25),
        reach_max: ArrayLike = (0.25, 0.25, 0.05),
        faults: Faults | dict[str, Any] | None = None,
        start_time: float = 1.0,
    ) -> None:
        for nm, v in (("max_speed", max_speed), ("max_acceleration", max_acceleration), ("move_speed", move_speed)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"SimulatedRobot.{nm} must be > 0; got {v!r}")
        if move_speed > max_speed:
            raise ConfigError(f"move_speed {move_speed} m/s exceeds max_speed {max_speed} m/s")
        self.name = name
        self.position_error = float(position_error)
        self.seed = int(seed)
        self.max_speed = float(max_speed)
        self.max_acceleration = float(max_acceleration)
        self.move_speed = float(move_speed)
        self.home_position = _as_position(home_position, name="home_position")
        self.reach_min = np.asarray(reach_min, dtype=np.float64)
        self.reach_max = np.asarray(reach_max, dtype=np.float64)
        self.faults = Faults(**faults) if isinstance(faults, dict) else (faults or Faults())
        self.error = ErrorField(self.position_error, self.seed)
        self._t = float(start_time)
        self._state = OperatingState.DISABLED
        self._homed = False
        self._fault_message = ""
        # Power-on pose: somewhere above home, not yet homed.
        self._sp = self.home_position + np.array([0.0, 0.0, 0.01])
        self._sp_time = self._t
        self._lag_pos: F64 | None = None
        self._lag_t = self._t
        self._lag_sp = self._sp.copy()
        self.last_rejection = ""
        self._move: _Move | None = None
        self._n_motion = 0
        self._n_moves = 0
        self._stuck_pos: F64 | None = None
        self._stale_pose: Pose | None = None
        self.commands: list[Command] = []
        self.closed = False

    # --- clock and faults -------------------------------------------------------
    def now(self) -> float:
        return self._t

    def sleep(self, seconds: float) -> None:
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ConfigError(f"sleep needs a time >= 0 s; got {seconds!r}")
        f = self.faults
        t1 = self._t + seconds
        if f.fault_at is not None and self._t < f.fault_at <= t1 and self._state is not OperatingState.FAULT:
            self._t = f.fault_at
            self._enter_fault(f.fault_message)
        self._t = t1
        self._check_faults()

    def _check_faults(self) -> None:
        f = self.faults
        if self._state is OperatingState.FAULT:
            return
        if f.fault_at is not None and self._t >= f.fault_at:
            self._enter_fault(f.fault_message)
        elif f.fault_after is not None and self._n_motion >= f.fault_after:
            self._enter_fault(f.fault_message)

    def _stop_here(self) -> None:
        """End any move and hold the setpoint wherever the tip is now."""
        pos = self._commanded_now()
        if self._move is not None:
            self._move.stopped_at = self._t
            self._move = None
        self._sp = pos
        self._sp_time = self._t

    def _enter_fault(self, message: str) -> None:
        self._stop_here()
        self._state = OperatingState.FAULT
        self._fault_message = message

    @property
    def fault_message(self) -> str:
        return self._fault_message

    # --- kinematics -------------------------------------------------------------
    def _profile(self, distance: float) -> float:
        v, a = self.move_speed, self.max_acceleration
        if distance <= 0:
            return 0.0
        d_ramp = v * v / a  # both ramps together
        if distance >= d_ramp:
            return distance / v + v / a
        return 2.0 * math.sqrt(distance / a)

    def _fraction(self, m: _Move, t: float) -> float:
        D = float(np.linalg.norm(m.goal - m.start))
        if D == 0 or m.duration == 0:
            return 1.0
        tau = min(max(t - m.t0, 0.0), m.duration)
        v, a = self.move_speed, self.max_acceleration
        if D >= v * v / a:
            ta = v / a
            if tau < ta:
                s = 0.5 * a * tau * tau
            elif tau < m.duration - ta:
                s = 0.5 * a * ta * ta + v * (tau - ta)
            else:
                r = m.duration - tau
                s = D - 0.5 * a * r * r
        else:
            th = m.duration / 2
            s = 0.5 * a * tau * tau if tau < th else D - 0.5 * a * (m.duration - tau) ** 2
        return min(max(s / D, 0.0), 1.0)

    def _commanded_now(self) -> F64:
        """The setpoint being tracked at the current time (m)."""
        m = self._move
        if m is None:
            return self._sp.copy()
        if m.hangs:
            return m.start.copy()
        fr = self._fraction(m, self._t)
        p = m.start + fr * (m.goal - m.start)
        if self._t >= m.t0 + m.duration:
            self._sp = m.goal.copy()
            self._sp_time = m.t0 + m.duration
            self._move = None
            return self._sp.copy()
        return p

    def _lagging(self) -> bool:
        f = self.faults
        return (
            f.tracking_lag > 0
            and (f.lag_after is None or self._t >= f.lag_after)
            and (f.lag_until is None or self._t < f.lag_until)
        )

    def _tracked_setpoint(self) -> F64:
        """The setpoint the tip follows, after the (optional) first-order tracking lag."""
        sp = self._commanded_now()
        if not self._lagging():
            self._lag_pos = None
            return sp
        if self._lag_pos is None:
            self._lag_pos, self._lag_t = sp.copy(), self._t
        dt = self._t - self._lag_t
        if dt > 0:
            self._lag_pos = self._lag_pos + (self._lag_sp - self._lag_pos) * (1.0 - math.exp(-dt / self.faults.tracking_lag))
            self._lag_t = self._t
        self._lag_sp = sp.copy()
        return self._lag_pos.copy()

    def true_position(self) -> F64:
        """Where the tool tip really is (m), for simulated sensors."""
        f = self.faults
        if f.stuck_after is not None and self._t >= f.stuck_after:
            if self._stuck_pos is None:
                sp = self._tracked_setpoint()
                self._stuck_pos = sp + self.error(sp)
            return self._stuck_pos.copy()
        sp = self._tracked_setpoint()
        return sp + self.error(sp)

    # --- CRTK interface ---------------------------------------------------------------
    def _log(self, name: str, args: tuple[Any, ...] = (), *, accepted: bool = True, note: str = "") -> None:
        self.commands.append(Command(self._t, name, args, accepted, note))
        if not accepted:
            self.last_rejection = note

    def operating_state(self) -> OperatingState:
        self._check_faults()
        return self._state

    def is_homed(self) -> bool:
        return self._homed

    def enable(self, timeout: float = 5.0) -> bool:
        self._check_faults()
        if self._state is OperatingState.FAULT:
            self._log("enable", accepted=False, note=f"in FAULT ({self._fault_message})")
            return False
        self._log("enable")
        self._state = OperatingState.ENABLED
        return True

    def home(self, timeout: float = 30.0) -> bool:
        self._check_faults()
        if self._state is not OperatingState.ENABLED:
            self._log("home", accepted=False, note=f"arm not ready ({self._state.value})")
            return False
        self._log("home")
        self._n_motion += 1
        h = self._start_move(self.home_position)
        ok = h.wait(timeout)
        if ok:
            self._homed = True
        return ok

    def measured_cp(self, *, max_age: float | None = None) -> Pose:
        self._check_faults()
        f = self.faults
        if f.invalid_after is not None and self._t >= f.invalid_after:
            raise RobotTimeout(f"{self.name} measured_cp is invalid (timestamp 0: no tool?)")
        if f.stale_after is not None and self._t >= f.stale_after:
            if self._stale_pose is None:
                save = self._t
                self._t = f.stale_after
                self._stale_pose = Pose(self.true_position(), timestamp=self._t)
                self._t = save
            pose = self._stale_pose
        else:
            pos = self.true_position()
            if f.glitch_after is not None and self._t >= f.glitch_after and (f.glitch_until is None or self._t < f.glitch_until):
                pos = pos + np.asarray(f.glitch, dtype=np.float64)
            pose = Pose(pos, timestamp=self._t)
        if max_age is not None and self._t - pose.timestamp > max_age:
            raise RobotTimeout(
                f"{self.name} measured_cp is stale: {self._t - pose.timestamp:.3f} s old, limit {max_age:.3f} s"
            )
        return pose

    def setpoint_cp(self) -> Pose:
        return Pose(self._commanded_now(), timestamp=self._t)

    def _goal(self, goal: Pose | ArrayLike) -> F64:
        if isinstance(goal, Pose):
            return goal.position.copy()
        return _as_position(goal, name="goal")

    def _refuse_reason(self, g: F64, *, needs_home: bool = True) -> str:
        self._check_faults()
        if self._state is OperatingState.FAULT:
            return f"in FAULT ({self._fault_message})"
        if self._state is not OperatingState.ENABLED:
            return f"arm not ready ({self._state.value})"
        if needs_home and not self._homed:
            return "arm not ready (not homed)"
        f = self.faults
        if f.reject_after is not None and self._n_motion >= f.reject_after:
            return f.reject_message
        if np.any(g < self.reach_min) or np.any(g > self.reach_max):
            return f"IK failed: goal {g.tolist()} m outside the reachable box"
        return ""

    def _start_move(self, g: F64) -> _Handle:
        start = self._commanded_now()
        hangs = self.faults.hang_after is not None and self._n_moves >= self.faults.hang_after
        self._n_moves += 1
        m = _Move(start, g, self._t, self._profile(float(np.linalg.norm(g - start))), hangs)
        self._move = m
        return _Handle(self, m)

    def move_cp(self, goal: Pose | ArrayLike) -> _Handle:
        g = self._goal(goal)
        why = self._refuse_reason(g)
        if why:
            self._log("move_cp", (g.tolist(),), accepted=False, note=why)
            return _Handle(self, _Move(g, g, self._t, 0.0, False, rejected=why))
        self._log("move_cp", (g.tolist(),))
        self._n_motion += 1
        h = self._start_move(g)
        self._check_faults()
        return h

    def servo_cp(self, goal: Pose | ArrayLike) -> None:
        g = self._goal(goal)
        why = self._refuse_reason(g)
        if why:
            self._log("servo_cp", (g.tolist(),), accepted=False, note=why)
            return
        if self._lagging():
            self._tracked_setpoint()  # integrate the lag up to now before the setpoint changes
        cur = self._commanded_now()
        dt = self._t - self._sp_time
        step = float(np.linalg.norm(g - cur))
        if step > 0 and (dt <= 0 or step / dt > self.max_speed * (1 + 1e-9)):
            speed = math.inf if dt <= 0 else step / dt
            note = f"servo_cp step {step * 1e3:.3f} mm in {dt:.4f} s is {speed * 1e3:.1f} mm/s > max_speed {self.max_speed * 1e3:.1f} mm/s"
            self._log("servo_cp", (g.tolist(),), accepted=False, note=note)
            raise SafetyError(note + "; refused")
        self._log("servo_cp", (g.tolist(),))
        self._n_motion += 1
        if self._move is not None:
            self._move.stopped_at = self._t
            self._move = None
        self._sp = g.copy()
        self._sp_time = self._t
        self._check_faults()

    def hold(self) -> None:
        self._log("hold")
        self._stop_here()

    def motion_commands_after(self, t: float) -> list[Command]:
        """Accepted motion commands received at or after time ``t`` (for tests)."""
        return [c for c in self.commands if c.is_motion and c.accepted and c.t >= t]

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> SimulatedRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.hold()
        finally:
            self.close()
