"""Safety limits and the guarded controller every routine moves the robot through.

Limits are refused, never clamped: a target outside the registered workspace, an
indentation beyond ``max_indentation``, a speed beyond ``max_speed`` or stale robot
state raises :class:`~palpate.errors.SafetyError` / :class:`~palpate.errors.RobotTimeout`
naming the limit, and puts the :class:`PalpationController` into its terminal FAULT
state (requirement R1-R8).

The safe stop depends on which side faulted (:class:`SafeStop` records what was done):

* **robot faults** (the arm in FAULT, tracking error, stale or invalid state, a rejected
  or unfinished move) and refused commands: ``hold()`` once, and no command after (R7);
* **probe-side faults** (the probe silent, lost or faulted, the tip at its hard stop, no
  contact where contact was commanded): ``hold()``, then one retract (``move_cp``) along
  the registered surface's normal to ``safe_height`` above the surface, and nothing
  after (P4, R2, R8). A retract only reduces the hazard (requirement R1), so it is sent
  although the controller is in FAULT, but it has checks of its own: it is not sent to
  an arm that is not ENABLED or whose state is stale, and a retract that fails is
  reported in :attr:`PalpationController.safe_stop`, followed by one more ``hold()``,
  never retried;
* a store that cannot commit: ``hold()`` once (the log is the run's record; L3).

A sensor with ``poll()`` (the PALP probe's :class:`~palpate.probe.sensor.PalpSensor`)
is polled before every servo command while sliding and, through the move handle's
``watch`` callback, every ``servo_period`` while a ``move_cp`` transit runs, so a probe
lost mid-transit stops it within the probe's silence deadline too (P4).
Measurements taken before the fault stay with the caller (the store commits each one
before it counts).

The module is longer than most on purpose: :class:`PalpationController` is the one place
every command to the robot passes through, and keeping its checks, its fault path and its
safe stop in one class is what makes "no motion after a fault" checkable in one reading.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, ProbeError, ProbeLost, RobotError, RobotTimeout, SafetyError
from palpate.geometry import Workspace
from palpate.paths import sample_path
from palpate.probe.sensor import CONTACT_THRESHOLD, ProbeReading, Sensor
from palpate.probe.spec import HARD_STOP_M, SPRING_RATE_N_PER_M
from palpate.robot.interface import MoveHandle, OperatingState, Pose, Robot
from palpate.tissue.plane import TissuePlane

__all__ = ["SafetyLimits", "max_contact_force", "PalpationController", "SafeStop", "Sample", "slide_points", "HARD_STOP", "SPEED_CEILING"]

F64 = NDArray[np.float64]

#: The PALP probe's hard stop (maximum linear displacement), metres (thesis Table 2.1).
HARD_STOP = HARD_STOP_M
#: Margin kept below the hard stop, metres.
HARD_STOP_MARGIN = 1e-3
#: Fastest sliding speed the thesis characterised, m/s (21 mm/s): the ceiling on max_speed.
SPEED_CEILING = 21e-3


@dataclass(frozen=True)
class SafetyLimits:
    """The limits a palpation run must state (no implicit defaults: requirement C2).

    All keyword-only, SI units: ``max_indentation`` metres below the registered surface
    (< 12 mm hard stop - 1 mm margin); ``max_speed`` m/s (<= 21 mm/s);
    ``state_timeout`` seconds a ``measured_cp`` may be old; ``goal_tolerance`` metres a
    reached pose may differ from its goal; ``tracking_tolerance`` metres the measured
    pose may differ from the setpoint for longer than ``tracking_latency`` seconds;
    ``safe_height`` metres above the surface for transits, the height a probe-side safe
    stop retracts to, and the highest target allowed; ``contact_threshold`` metres of deflection that means contact (4 sigma).
    ``boundary_tolerance`` metres: targets this close outside the workspace still count
    as on its boundary (floating-point slack only). ``allow_over_ceiling`` accepts
    limits above the built-in ceilings (recorded with the run). ``max_force`` newtons:
    the most contact force a reading may show (``F_max``, :func:`max_contact_force`;
    None: only the hard stop is checked); more is a probe-side fault (hold, retract).
    """

    max_indentation: float
    max_speed: float
    state_timeout: float
    goal_tolerance: float
    tracking_tolerance: float
    tracking_latency: float
    safe_height: float
    contact_threshold: float = CONTACT_THRESHOLD
    boundary_tolerance: float = 1e-9
    allow_over_ceiling: bool = False
    max_force: float | None = None

    def __post_init__(self) -> None:
        for name in (
            "max_indentation",
            "max_speed",
            "state_timeout",
            "goal_tolerance",
            "tracking_tolerance",
            "tracking_latency",
            "safe_height",
            "contact_threshold",
        ):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise ConfigError(f"SafetyLimits.{name} must be a positive finite number (SI units); got {v!r}")
        if self.max_force is not None and not (
            isinstance(self.max_force, int | float) and not isinstance(self.max_force, bool)
            and math.isfinite(self.max_force) and self.max_force > 0
        ):
            raise ConfigError(f"SafetyLimits.max_force must be a positive finite number of newtons or None; got {self.max_force!r}")
        if not (0 <= self.boundary_tolerance < 1e-3):
            raise ConfigError(f"SafetyLimits.boundary_tolerance must be in [0, 1 mm); got {self.boundary_tolerance!r}")
        if not self.allow_over_ceiling:
            if self.max_indentation > HARD_STOP - HARD_STOP_MARGIN:
                raise ConfigError(
                    f"max_indentation {self.max_indentation * 1e3:.2f} mm is beyond the probe's 12 mm hard stop "
                    f"minus a {HARD_STOP_MARGIN * 1e3:.0f} mm margin; refused (allow_over_ceiling overrides)"
                )
            if self.max_speed > SPEED_CEILING:
                raise ConfigError(
                    f"max_speed {self.max_speed * 1e3:.1f} mm/s is above the {SPEED_CEILING * 1e3:.0f} mm/s ceiling; "
                    "refused (allow_over_ceiling overrides)"
                )

    @classmethod
    def thesis(cls, **changes: Any) -> SafetyLimits:
        """The limits of the thesis's dVRK runs, stated explicitly: 8 mm indentation,
        21 mm/s, 0.1 s state timeout, 3 mm goal and tracking tolerance, 0.1 s tracking
        latency, 1 cm safe height."""
        d: dict[str, Any] = dict(
            max_indentation=8e-3,
            max_speed=SPEED_CEILING,
            state_timeout=0.1,
            goal_tolerance=3e-3,
            tracking_tolerance=3e-3,
            tracking_latency=0.1,
            safe_height=10e-3,
        )
        d.update(changes)
        return cls(**d)

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        if d["max_force"] is None:  # runs recorded before the force limit read back the same
            del d["max_force"]
        return d


def max_contact_force(spring_rate_n_per_m: float = SPRING_RATE_N_PER_M, max_deflection: float = HARD_STOP - HARD_STOP_MARGIN) -> float:
    """``F_max`` newtons: the force of the probe's spring (``spring_rate_n_per_m`` N/m) at
    its largest usable deflection ``max_deflection`` m (the hard stop less its margin)."""
    for name, v in (("spring_rate_n_per_m", spring_rate_n_per_m), ("max_deflection", max_deflection)):
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise ConfigError(f"max_contact_force: {name} must be a positive finite number (SI units); got {v!r}")
    return float(spring_rate_n_per_m * max_deflection)


@dataclass(frozen=True)
class Sample:
    """One measurement taken while sliding.

    ``seq`` its index within the run, ``t`` seconds (robot clock), ``position`` (3,)
    metres (measured, robot frame), ``uv`` (2,) metres in the registered tissue plane,
    ``depth`` metres below the surface, ``value`` the reading, ``raw`` the raw sample if
    any, ``deflection`` metres, ``target`` (2,) the commanded tissue point, ``waypoint``
    the index of the planned point this sample reached (-1 along the path).
    """

    seq: int
    t: float
    position: F64
    uv: F64
    depth: float
    value: float
    deflection: float
    target: F64
    waypoint: int = -1
    raw: float | None = None
    meta: dict[str, Any] = field(default_factory=dict)


SampleSink = Callable[[Sample], None]

#: How a safe stop ended its retract: ``"none"`` (robot fault, refusal or store: hold
#: only, by design), ``"done"``, ``"not_needed"`` (already at or above the safe height),
#: ``"refused"`` (the retract's own checks: arm not ENABLED, stale state; nothing sent)
#: or ``"failed"`` (sent, did not complete; reported, never retried).
RetractOutcome = Literal["none", "done", "not_needed", "refused", "failed"]
#: Which side faulted (see :class:`SafeStop`).
FaultKind = Literal["robot", "probe", "refused", "store"]


@dataclass(frozen=True)
class SafeStop:
    """What :class:`PalpationController` did when it faulted.

    ``reason`` the fault; ``kind`` ``"robot"`` (R5-R8: arm FAULT, tracking, stale state,
    a failed move), ``"probe"`` (P4, P6, P7, R2, R8: probe lost or faulted, hard stop,
    contact mismatch), ``"refused"`` (a command refused by a limit, R1-R4) or
    ``"store"`` (a commit failed, L3). ``t_hold`` seconds (robot clock) when ``hold()``
    was sent, ``t_end`` when the safe stop was over (the retract finished, failed or was
    skipped). ``retract`` the :data:`RetractOutcome` and ``detail`` why;
    ``retract_goal`` (3,) metres and ``height`` metres above the registered surface
    where the tip ended (measured; None when unknown).
    """

    reason: str
    kind: FaultKind
    t_hold: float
    t_end: float
    retract: RetractOutcome
    detail: str = ""
    retract_goal: F64 | None = None
    height: float | None = None


class PalpationController:
    """Moves ``robot`` over ``plane`` within ``workspace`` and ``limits``; reads ``sensor``.

    States: ``"ready"`` and the terminal ``"fault"`` (``fault_reason`` says why). Once in
    fault, every motion method raises ``RobotError`` before talking to the robot.
    """

    def __init__(
        self,
        robot: Robot,
        sensor: Sensor,
        plane: TissuePlane,
        workspace: Workspace,
        limits: SafetyLimits,
        *,
        servo_period: float = 0.01,
        stop_request: Callable[[], str | None] | None = None,
    ) -> None:
        if not (math.isfinite(servo_period) and 0 < servo_period <= 0.1):
            raise ConfigError(f"servo_period must be in (0, 0.1] s; got {servo_period!r}")
        self.robot = robot
        self.sensor = sensor
        self.plane = plane
        self.workspace = workspace
        self.limits = limits
        self.servo_period = float(servo_period)
        #: Returns an operator's stop reason (or None); checked before every motion command.
        self.stop_request = stop_request
        self.state = "ready"
        self.fault_reason = ""
        self.fault_time: float | None = None
        self.events: list[tuple[float, str, str]] = []
        self._last_pose: Pose | None = None
        self._off_track_since: float | None = None
        self._no_contact_since: float | None = None
        self._commanded: F64 | None = None  # last commanded tissue point (2,)
        self._last_servo: F64 | None = None  # the last servo_cp goal (3,), until a move_cp follows
        self.path_length = 0.0
        #: What the safe stop did (None until a fault).
        self.safe_stop: SafeStop | None = None
        poll = getattr(sensor, "poll", None)
        self._poll: Callable[[], object] | None = poll if callable(poll) else None

    # --- faults ---------------------------------------------------------------
    def fault(self, reason: str, *, kind: FaultKind = "robot", retract: bool = False) -> None:
        """Enter the terminal FAULT state (idempotent): ``hold()`` once and log; with
        ``retract`` (probe-side faults) then one retract to ``safe_height`` along the
        surface normal (:meth:`_retract`; a failed retract is followed by one more
        ``hold()``). Nothing else is ever sent; :attr:`safe_stop` records what was."""
        if self.state == "fault":
            return
        self.state = "fault"
        self.fault_reason = reason
        self.fault_time = self.robot.now()
        self.events.append((self.fault_time, "fault", reason))
        try:
            self.robot.hold()
        except Exception as exc:  # the robot may be gone; the fault stands
            self.events.append((self.robot.now(), "hold_failed", repr(exc)))
        outcome: RetractOutcome = "none"
        detail, goal, height = "hold only", None, None
        if retract:
            outcome, detail, goal, height = self._retract()
            self.events.append((self.robot.now(), f"retract_{outcome}", detail))
        self.safe_stop = SafeStop(reason, kind, self.fault_time, self.robot.now(), outcome, detail, goal, height)

    def _retract(self) -> tuple[RetractOutcome, str, F64 | None, float | None]:
        """One retract after a probe-side fault: from the held setpoint along the
        registered plane's outward normal to ``safe_height`` above the surface.

        Checked first (nothing is sent if a check fails: ``"refused"``): the arm is
        ENABLED and homed, and ``measured_cp`` is fresh and valid. The move is
        ``move_cp`` to ``setpoint + (depth + safe_height) * normal``; it is not checked
        against the workspace (moving away from the tissue reduces any violation: R1).
        A move that raises, does not complete in time, or ends farther than
        ``goal_tolerance`` from its goal is ``"failed"``: one more ``hold()`` stops what
        may still be moving, and it is not retried."""
        r, lim = self.robot, self.limits
        try:
            st = r.operating_state()
            if st is not OperatingState.ENABLED:
                return "refused", f"arm is {st.value}{_robot_msg(r)}: no command is sent to it", None, None
            if not r.is_homed():
                return "refused", "arm is not homed", None, None
            pose = r.measured_cp(max_age=lim.state_timeout)
            if not pose.valid:
                return "refused", "measured_cp is invalid (timestamp 0)", None, None
            sp = r.setpoint_cp().position
        except RobotError as exc:
            return "refused", f"robot state unusable ({exc})", None, None
        _, d_sp = self.plane.to_tissue(sp)
        _, d_m = self.plane.to_tissue(pose.position)
        h = lim.safe_height
        if float(d_sp[0]) <= -h + 1e-9:  # commanded at or above the safe height already
            return "not_needed", f"setpoint already {-float(d_sp[0]) * 1e3:.2f} mm above the surface", None, -float(d_m[0])
        dist = float(d_sp[0]) + h
        goal = sp + dist * self.plane.normal
        timeout = 2.0 * dist / lim.max_speed + 5.0
        t0 = r.now()
        try:
            ok = r.move_cp(goal).wait(timeout)
        except (RobotError, ValueError) as exc:
            self._hold_again()
            return "failed", f"retract move_cp raised: {exc}", goal, None
        try:
            end = r.measured_cp(max_age=lim.state_timeout).position
            height = -float(self.plane.to_tissue(end)[1][0])
        except RobotError:
            end, height = None, None
        if not ok:
            st = r.operating_state()
            why = f"arm is {st.value}{_robot_msg(r)}" if st is not OperatingState.ENABLED else f"not completed within {timeout:.2f} s"
            self._hold_again()
            return "failed", f"retract to {h * 1e3:.1f} mm above the surface {why}", goal, height
        miss = math.inf if end is None else float(np.linalg.norm(end - goal))
        if miss > lim.goal_tolerance:
            self._hold_again()
            return "failed", f"retract ended {miss * 1e3:.2f} mm from its goal (goal_tolerance {lim.goal_tolerance * 1e3:.2f} mm)", goal, height
        return (
            "done",
            f"retracted {dist * 1e3:.2f} mm along the surface normal to {h * 1e3:.1f} mm above the surface in {r.now() - t0:.3f} s",
            goal,
            height,
        )

    def _hold_again(self) -> None:
        try:
            self.robot.hold()
        except Exception as exc:  # noqa: BLE001 - reported, the fault stands
            self.events.append((self.robot.now(), "hold_failed", repr(exc)))

    def _probe_fail(self, exc: ProbeError) -> None:
        """Safe stop on a probe that is silent, gone or faulted (requirement P4): FAULT,
        hold, retract to the safe height, then raise :class:`~palpate.errors.ProbeLost`."""
        msg = str(exc)
        reason = msg if msg.startswith(("probe_lost", "probe_fault", "probe_force")) else f"probe_lost: {type(exc).__name__}: {msg}"
        self.fault(reason, kind="probe", retract=True)
        raise ProbeLost(reason) from exc

    def _poll_sensor(self) -> None:
        """Check a streaming sensor between servo steps: a sensor with ``poll()`` (e.g.
        :class:`~palpate.probe.sensor.PalpSensor`) drains its stream there and raises on
        silence, loss or a fault flag, so a lost probe stops the slide within its silence
        deadline instead of at the next sample point. Sensors without ``poll`` are read
        at sample points only."""
        poll = self._poll
        if poll is None:
            return
        try:
            poll()
        except ProbeError as exc:
            self._probe_fail(exc)

    def _settle_servo(self, *, patience: float = 0.5) -> None:
        """Before a ``move_cp`` after a ``servo_cp`` stream: wait (at most ``patience`` s,
        in ``servo_period`` steps) until the robot's setpoint is the last servo goal. A
        console takes the two commands on different topics and may handle them out of
        order; a servo goal handled after the move would cancel it. Nothing waits when
        the setpoint is already there (the simulated robot: at once)."""
        last, self._last_servo = self._last_servo, None
        if last is None:
            return
        t_end = self.robot.now() + patience
        while float(np.linalg.norm(self.robot.setpoint_cp().position - last)) > 2e-5 and self.robot.now() < t_end:
            self.robot.sleep(self.servo_period)

    def _watch(self) -> None:
        """What a running transit checks every ``servo_period``: the probe's stream and the
        operator's stop (``OperatorStop``, raised to :meth:`move_to`)."""
        if self._poll is not None:
            self._poll()
        why = None if self.stop_request is None else self.stop_request()
        if why:
            raise _OperatorStop(why)

    def _wait(self, handle: MoveHandle, timeout: float) -> bool:
        """``handle.wait(timeout)``, watching the probe and the operator's stop every
        ``servo_period`` while the move runs when the sensor can be polled or a stop can
        be requested and the handle takes a ``watch`` callback (both backends do). A
        ``ProbeError`` or an operator stop from the watch propagates."""
        if self._poll is None and self.stop_request is None:
            return handle.wait(timeout)
        wait = handle.wait
        try:
            watched = "watch" in inspect.signature(wait).parameters
        except (TypeError, ValueError):
            watched = False
        if not watched:
            self.events.append((self.robot.now(), "transit_unwatched", f"{type(handle).__name__}.wait takes no watch"))
            return handle.wait(timeout)
        return bool(wait(timeout, watch=self._watch, watch_period=self.servo_period))

    def _read_sensor(self, key: int) -> ProbeReading:
        try:
            return self.sensor.read(key=key)
        except ProbeError as exc:
            self._probe_fail(exc)
            raise  # unreachable: _probe_fail raises

    def _require_ready(self) -> None:
        if self.state == "fault":
            raise RobotError(f"controller is in FAULT ({self.fault_reason}); no motion is sent")
        why = None if self.stop_request is None else self.stop_request()
        if why:  # an operator's stop: the probe-side safe stop (hold, retract)
            self._fail(RobotError(f"operator_stop: {why}"), kind="probe")
        st = self.robot.operating_state()
        if st is not OperatingState.ENABLED:
            self._fail(RobotError(f"robot_fault: arm is {st.value}" + _robot_msg(self.robot)))
        if not self.robot.is_homed():
            self._fail(RobotError("robot_state: arm is not homed"))

    def _fail(self, exc: Exception, *, kind: FaultKind = "robot") -> None:
        """Fault and raise ``exc``: a ``SafetyError`` is a refusal (hold only), a
        probe-side fault retracts, anything else is a robot fault (hold only)."""
        self.fault(str(exc), kind="refused" if isinstance(exc, SafetyError) else kind, retract=kind == "probe")
        raise exc

    # --- checks ------------------------------------------------------------------
    def check_targets(self, uv: ArrayLike, depth: ArrayLike | float) -> None:
        """Refuse (SafetyError, FAULT) tissue targets outside the limits; sends nothing."""
        p = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        d = np.broadcast_to(np.asarray(depth, dtype=np.float64), (len(p),))
        if not np.all(np.isfinite(p)) or not np.all(np.isfinite(d)):
            i = int(np.argmax(~(np.isfinite(p).all(axis=1) & np.isfinite(d))))
            self._fail(SafetyError(f"target {i} is not finite ({p[i].tolist()} m, depth {d[i]!r} m); refused"))
        inside = self.workspace.contains(p, tol=self.limits.boundary_tolerance)
        if not inside.all():
            i = int(np.argmin(inside))
            x0, y0, x1, y1 = self.workspace.bounds
            self._fail(
                SafetyError(
                    f"target {p[i].tolist()} m is outside the registered workspace "
                    f"[{x0:.4f}, {x1:.4f}] x [{y0:.4f}, {y1:.4f}] m (limit: workspace; units are metres); refused"
                )
            )
        deep = d > self.limits.max_indentation
        if deep.any():
            i = int(np.argmax(deep))
            self._fail(
                SafetyError(
                    f"indentation {d[i] * 1e3:.3f} mm exceeds max_indentation {self.limits.max_indentation * 1e3:.3f} mm; refused"
                )
            )
        high = d < -self.limits.safe_height - 1e-12
        if high.any():
            i = int(np.argmax(high))
            self._fail(
                SafetyError(
                    f"target {-d[i] * 1e3:.3f} mm above the surface exceeds safe_height {self.limits.safe_height * 1e3:.3f} mm; refused"
                )
            )

    def check_speed(self, speed: float) -> None:
        if not (isinstance(speed, int | float) and math.isfinite(speed) and speed > 0):
            self._fail(SafetyError(f"speed must be a positive finite m/s; got {speed!r}; refused"))
        if speed > self.limits.max_speed:
            self._fail(
                SafetyError(f"speed {speed * 1e3:.3f} mm/s exceeds max_speed {self.limits.max_speed * 1e3:.3f} mm/s; refused")
            )

    def pose(self, *, check_jump: bool = True) -> Pose:
        """A fresh measured pose, checked for staleness, validity and (when planning a
        segment from it, ``check_jump``) for a jump larger than the speed limit allows (R5)."""
        try:
            pose = self.robot.measured_cp(max_age=self.limits.state_timeout)
        except RobotTimeout as exc:
            self._fail(RobotTimeout(f"robot_state: {exc}"))
        if not pose.valid:
            self._fail(RobotTimeout("robot_state: measured_cp timestamp is 0 (invalid data)"))
        last = self._last_pose
        if check_jump and last is not None and pose.timestamp >= last.timestamp:
            dt = pose.timestamp - last.timestamp
            jump = float(np.linalg.norm(pose.position - last.position))
            allowed = self.limits.max_speed * 2.0 * dt + self.limits.goal_tolerance
            if jump > allowed:
                self._fail(
                    RobotError(
                        f"robot_state: pose jumped {jump * 1e3:.2f} mm in {dt:.3f} s (more than the speed limit allows)"
                    )
                )
        self._last_pose = pose
        return pose

    def _track(self, t: float, sent: F64) -> None:
        """Debounced tracking check (R8): the robot's setpoint must follow what was sent
        (a dropped command shows here), and the measured pose the setpoint, each within
        ``tracking_tolerance``; a deviation longer than ``tracking_latency`` trips."""
        sp = self.robot.setpoint_cp().position
        m = self.pose(check_jump=False).position
        dropped = float(np.linalg.norm(sp - sent))
        err = max(float(np.linalg.norm(sp - m)), dropped)
        if err > self.limits.tracking_tolerance:
            if self._off_track_since is None:
                self._off_track_since = t
            elif t - self._off_track_since > self.limits.tracking_latency:
                if dropped > self.limits.tracking_tolerance:
                    note = getattr(self.robot, "last_rejection", "")
                    self._fail(
                        RobotError(
                            f"robot_fault: the setpoint does not follow servo_cp ({dropped * 1e3:.2f} mm behind "
                            f"for {t - self._off_track_since:.3f} s): commands dropped" + (f" ({note})" if note else "")
                        )
                    )
                self._fail(
                    RobotError(
                        f"robot_fault: tracking error {err * 1e3:.2f} mm above {self.limits.tracking_tolerance * 1e3:.2f} mm "
                        f"for {t - self._off_track_since:.3f} s (latency {self.limits.tracking_latency:.3f} s)"
                    )
                )
        else:
            self._off_track_since = None

    def _contact(self, reading: ProbeReading, depth: float, t: float) -> None:
        """No-contact check (R8): commanded into the tissue but no deflection."""
        if depth > 2 * self.limits.goal_tolerance and not (reading.deflection > self.limits.contact_threshold):
            if self._no_contact_since is None:
                self._no_contact_since = t
            elif t - self._no_contact_since > self.limits.tracking_latency:
                self._fail(
                    RobotError(
                        f"contact: commanded {depth * 1e3:.2f} mm deep but deflection {reading.deflection * 1e6:.1f} um "
                        f"< {self.limits.contact_threshold * 1e6:.1f} um for {t - self._no_contact_since:.3f} s "
                        "(no contact or a bad registration)"
                    ),
                    kind="probe",
                )
        else:
            self._no_contact_since = None
        if reading.deflection > HARD_STOP - HARD_STOP_MARGIN:
            self._fail(RobotError(f"probe_fault: tip near its hard stop: deflection {reading.deflection * 1e3:.2f} mm"), kind="probe")
        self._check_force(reading)

    def _check_force(self, reading: ProbeReading) -> None:
        """``F_max`` (``limits.max_force``) on one reading: more is a probe-side fault."""
        f_max = self.limits.max_force
        if f_max is None:
            return
        force = reading.force if reading.force is not None else reading.deflection * SPRING_RATE_N_PER_M
        if math.isfinite(force) and force > f_max:
            self._fail(
                RobotError(f"probe_force: contact force {force:.3f} N above F_max {f_max:.3f} N (deflection {reading.deflection * 1e3:.3f} mm)"),
                kind="probe",
            )

    def descend_to_contact(
        self, start: ArrayLike, direction: ArrayLike, *, step: float, speed: float, max_distance: float, threshold: float, key: int = 0
    ) -> Pose | None:
        """Step (``servo_cp``) from ``start`` (3,) m along unit ``direction`` (3,) by ``step``
        m at ``speed`` m/s until the probe's deflection exceeds ``threshold`` m (return
        the measured pose there) or ``max_distance`` m is covered (None): the corner
        contact of the plane registration. Every step goes through this controller's
        checks (operator stop, arm state, the probe's stream, ``F_max``) and any fault
        ends in its safe stop. ``key`` numbers the readings (``key + k``)."""
        self._require_ready()
        p0 = np.asarray(start, dtype=np.float64).reshape(3)
        n = np.asarray(direction, dtype=np.float64).reshape(3)
        n = n / np.linalg.norm(n)
        for name, v in (("step", step), ("speed", speed), ("max_distance", max_distance), ("threshold", threshold)):
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"descend_to_contact: {name} must be > 0 (SI units); got {v!r}")
        self.check_speed(speed)
        for k in range(1, int(math.ceil(max_distance / step)) + 1):
            self.robot.sleep(step / speed)
            self._require_ready()
            self._poll_sensor()
            try:
                self.robot.servo_cp(p0 + k * step * n)
            except RobotError as exc:
                self._fail(RobotError(f"servo_cp refused: {exc}"))
            self._last_servo = p0 + k * step * n
            reading = self._read_sensor(key + k)
            if reading.deflection > HARD_STOP - HARD_STOP_MARGIN:
                self._fail(RobotError(f"probe_fault: tip near its hard stop: deflection {reading.deflection * 1e3:.2f} mm"), kind="probe")
            self._check_force(reading)
            if reading.deflection > threshold:
                return self.pose(check_jump=False)
        return None

    # --- motion ------------------------------------------------------------------------
    def move_to(self, point: ArrayLike, *, timeout: float | None = None, check: bool = True) -> Pose:
        """Interpolated move (``move_cp``) to a robot-frame point (3,) m; waits and checks
        the reached pose against ``goal_tolerance`` (R6)."""
        self._require_ready()
        goal = np.asarray(point, dtype=np.float64).reshape(3)
        if check:
            uv, d = self.plane.to_tissue(goal)
            self.check_targets(uv, d)
        start = self.pose().position
        dist = float(np.linalg.norm(goal - start))
        if timeout is None:
            timeout = 2.0 * dist / self.limits.max_speed + 5.0
        self._settle_servo()
        try:
            handle = self.robot.move_cp(goal)
            ok = self._wait(handle, timeout)
        except ProbeError as exc:  # the watchdog during the transit (P4)
            self._probe_fail(exc)
        except _OperatorStop as stop:  # an operator's stop during the transit
            self._fail(RobotError(f"operator_stop: {stop}"), kind="probe")
        except RobotError as exc:
            self._fail(RobotError(f"move_cp failed: {exc}"))
        if not ok:
            st = self.robot.operating_state()
            why = f"arm is {st.value}{_robot_msg(self.robot)}" if st is not OperatingState.ENABLED else f"not completed within {timeout:.2f} s (rejected or timed out)"
            self._fail(RobotError(f"move_cp to {goal.tolist()} m {why}"))
        self._require_ready()
        pose = self.pose()
        miss = float(np.linalg.norm(pose.position - goal))
        if miss > self.limits.goal_tolerance:
            self._fail(
                RobotError(f"goal not reached: {miss * 1e3:.2f} mm from the goal (goal_tolerance {self.limits.goal_tolerance * 1e3:.2f} mm)")
            )
        return pose

    def transit(self, uv: ArrayLike, depth: float) -> Pose:
        """Lift to ``safe_height``, move above tissue point ``uv`` (2,), descend to ``depth``."""
        self._require_ready()
        target = np.asarray(uv, dtype=np.float64).reshape(2)
        self.check_targets(target, depth)
        here = self.pose().position
        huv, hd = self.plane.to_tissue(here)
        h = self.limits.safe_height
        if self.workspace.contains(huv, tol=self.limits.boundary_tolerance)[0] and hd[0] > -h:
            self.move_to(self.plane.to_robot(huv, -h)[0])
        self.move_to(self.plane.to_robot(target, -h)[0])
        pose = self.move_to(self.plane.to_robot(target, depth)[0])
        self._commanded = target.copy()
        self._last_pose = pose
        return pose

    def slide_points(self, waypoints: ArrayLike, *, spacing: float, start: ArrayLike | None = None) -> tuple[F64, NDArray[np.intp]]:
        """See :func:`slide_points`."""
        return slide_points(waypoints, spacing=spacing, start=start)

    def slide(
        self,
        points: ArrayLike,
        *,
        depth: float,
        speed: float,
        tags: ArrayLike | None = None,
        first_seq: int = 0,
        sink: SampleSink | None = None,
    ) -> list[Sample]:
        """Slide in contact through commanded tissue points (m, 2) at ``speed`` m/s and
        ``depth`` m, streaming ``servo_cp`` every ``servo_period`` s, and take one sample
        at each point (seq ``first_seq``, ``first_seq + 1``, ...). ``sink(sample)`` is
        called for each sample before the next motion (the store commits there).

        The probe must be in contact at the start (after :meth:`transit`). Every target is
        checked before the first command; any fault stops the slide (the samples already
        passed to ``sink`` are kept) and raises.
        """
        self._require_ready()
        self.pose()  # fresh, valid and no jump before planning the slide from it (R5)
        self._poll_sensor()  # the probe must be alive before the first servo command (P4)
        P = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        tg = np.full(len(P), -1, dtype=np.intp) if tags is None else np.asarray(tags, dtype=np.intp)
        self.check_speed(speed)
        self.check_targets(P, depth)
        if self._commanded is None:
            here, _ = self.plane.to_tissue(self.robot.setpoint_cp().position)
            self._commanded = here[0]
        out: list[Sample] = []
        prev = self._commanded.copy()
        step_len = speed * self.servo_period
        for k, q in enumerate(P):
            seg = float(np.linalg.norm(q - prev))
            n = max(1, math.ceil(seg / step_len - 1e-9)) if seg > 0 else 0
            for i in range(1, n + 1):
                sub = q if i == n else prev + (q - prev) * (i / n)
                self.robot.sleep(seg / n / speed)
                self._require_ready()
                self._poll_sensor()
                goal = self.plane.to_robot(sub, depth)[0]
                try:
                    self.robot.servo_cp(goal)
                except RobotError as exc:
                    self._fail(RobotError(f"servo_cp refused: {exc}"))
                self._last_servo = goal
                self._track(self.robot.now(), goal)
            self.path_length += seg
            prev = q
            self._commanded = q.copy()
            self._require_ready()
            pose = self.pose(check_jump=False)
            reading = self._read_sensor(first_seq + k)
            uv, d = self.plane.to_tissue(pose.position)
            self._contact(reading, depth, pose.timestamp)
            s = Sample(
                seq=first_seq + k,
                t=pose.timestamp,
                position=pose.position,
                uv=uv[0],
                depth=float(d[0]),
                value=reading.value,
                deflection=reading.deflection,
                target=q.copy(),
                waypoint=int(tg[k]),
                raw=reading.raw,
            )
            if sink is not None:
                try:
                    sink(s)
                except Exception as exc:
                    self.fault(f"store: {exc}", kind="store")
                    raise
            out.append(s)
        return out


def slide_points(
    waypoints: ArrayLike, *, spacing: float, start: ArrayLike | None = None) -> tuple[F64, NDArray[np.intp]]:
    """Commanded sample points (m, 2) every ``spacing`` m along the polyline from
    ``start`` through ``waypoints`` (k, 2), each waypoint included, and for each the
    waypoint index it reaches (-1 along the way)."""
    w = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    s = None if start is None else np.asarray(start, dtype=np.float64).reshape(2)
    pts: list[F64] = []
    tags: list[int] = []
    prev = s
    for j, q in enumerate(w):
        if prev is None:
            seg = q[None, :]
        else:
            seg = sample_path(np.vstack([prev, q]), spacing, include_start=False)
            if len(seg) == 0:
                seg = q[None, :]
        seg = seg.copy()
        seg[-1] = q
        pts.append(seg)
        tags.extend([-1] * (len(seg) - 1) + [j])
        prev = q
    if not pts:
        return np.empty((0, 2)), np.empty(0, dtype=np.intp)
    return np.vstack(pts), np.asarray(tags, dtype=np.intp)


class _OperatorStop(Exception):
    """An operator's stop seen while a transit runs (turned into the safe stop)."""


def _robot_msg(robot: Robot) -> str:
    msg = getattr(robot, "fault_message", "")
    return f" ({msg})" if msg else ""
