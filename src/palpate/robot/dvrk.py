"""The dVRK adapter: CRTK topics over ROS 1 (``dvrk://PSM1``).

Talks to a dVRK console (or anything that speaks its CRTK interface, such as
``python -m palpate.robot.psm_sim``) through rospy, which only this module imports:

=========================  ===============================  =========================
topic                      type                             direction
=========================  ===============================  =========================
``/PSM1/measured_cp``      ``geometry_msgs/PoseStamped``    subscribed
``/PSM1/setpoint_cp``      ``geometry_msgs/PoseStamped``    subscribed
``/PSM1/operating_state``  ``crtk_msgs/OperatingState``     subscribed (or the older
                                                            ``operating_state``)
``/PSM1/move_cp``          ``geometry_msgs/PoseStamped``    published
``/PSM1/servo_cp``         ``geometry_msgs/PoseStamped``    published
``/PSM1/hold``             ``std_msgs/Empty``               published
``/PSM1/state_command``    ``crtk_msgs/StringStamped``      published (enable, home...)
=========================  ===============================  =========================

The master is the one in ``ROS_MASTER_URI`` (set ``ROS_HOSTNAME`` or ``ROS_IP`` to an
address the console can reach; docs/robot.md).

A dVRK console publishes ``operating_state`` latched and only when it changes, and its
clock need not agree with this computer's. So every event is timed by this process's
monotonic clock when it arrives, never by the console's header stamps:

* ``measured_cp(max_age=...)`` raises ``RobotTimeout`` when the last pose arrived more
  than ``max_age`` seconds ago, or is invalid (stamp 0), like the CRTK client;
* ``enable()`` and ``home()`` return True at once when the last state received already
  satisfies them, else send the command and wait for a state received after it;
* ``move_cp`` returns a handle that is busy from the command until a state received after
  it says the move ended (the CRTK wait-move semantics: ``is_busy`` rises after the
  command, then falls) and completed with the setpoint within ``goal_tolerance`` of the
  goal. A move that never reports busy within ``busy_start_timeout`` counts as done when
  the setpoint is already at the goal, else as rejected.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, RobotError, RobotTimeout
from palpate.robot.interface import OperatingState, Pose, _as_position

__all__ = ["DVRKRobot", "pose_to_msg", "msg_to_pose"]

F64 = NDArray[np.float64]

try:  # rospy is optional (Debian python3-rospy; see .ci/install-ros.sh)
    import rospy
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Empty

    from palpate.robot.crtk_msgs import OPERATING_STATE_TYPES, StringStamped
    from palpate.robot.crtk_msgs import OperatingState as OperatingStateMsg

    _IMPORT_ERROR: Exception | None = None
except ImportError as _exc:  # pragma: no cover - depends on the install
    _IMPORT_ERROR = _exc

_NODE_LOCK = threading.Lock()


def _rot_to_quat(R: F64) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return float(x), float(y), float(z), float(w)


def _quat_to_rot(x: float, y: float, z: float, w: float) -> F64:
    from scipy.spatial.transform import Rotation

    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not n > 0:
        return np.eye(3)
    return np.asarray(Rotation.from_quat([x, y, z, w]).as_matrix(), dtype=np.float64)


def pose_to_msg(pose: Pose, frame_id: str = "", *, stamp: float | None = None) -> Any:
    """A ``geometry_msgs/PoseStamped`` for a :class:`Pose`, stamped ``stamp`` (s) or now."""
    m = PoseStamped()
    m.header.stamp = rospy.Time.now() if stamp is None else rospy.Time.from_sec(stamp)
    m.header.frame_id = frame_id
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in pose.position)
    q = _rot_to_quat(pose.rotation)
    m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = q
    return m


def msg_to_pose(m: Any) -> Pose:
    """A :class:`Pose` from a ``geometry_msgs/PoseStamped`` (timestamp: header stamp, s)."""
    p, o = m.pose.position, m.pose.orientation
    return Pose(np.array([p.x, p.y, p.z]), _quat_to_rot(o.x, o.y, o.z, o.w), m.header.stamp.to_sec())


def init_node(name: str = "palpate") -> None:
    """Start this process's ROS node once (anonymous, without signal handlers)."""
    if _IMPORT_ERROR is not None:
        raise RobotError(
            f"the dVRK backend needs rospy ({_IMPORT_ERROR}); install ROS 1 with .ci/install-ros.sh "
            "(Debian python3-rospy, python3-geometry-msgs, ...)"
        )
    with _NODE_LOCK:
        if not rospy.core.is_initialized():
            rospy.init_node(name, anonymous=True, disable_signals=True)


@dataclass(frozen=True)
class Received:
    """A message as it arrived: ``msg`` and ``t_rx``, this process's ``time.monotonic()``
    at arrival (seconds; never compared with the console's header stamps)."""

    msg: Any
    t_rx: float


class _Handle:
    """The ``move_cp`` handle; ``t_cmd``: local monotonic time the command was sent (s)."""

    def __init__(self, robot: DVRKRobot, t_cmd: float, goal: F64) -> None:
        self._robot = robot
        self._t_cmd = t_cmd
        self._goal = goal

    def _outcome(self) -> bool | None:
        """None while the move runs (or may still start), else whether it completed."""
        r = self._robot
        st = r._state
        if st is None:
            return None if time.monotonic() - self._t_cmd < r.busy_start_timeout else False
        if st.t_rx > self._t_cmd and st.msg.state == OperatingState.FAULT.value:
            return False
        if st.msg.is_busy:
            return None  # this move, or one it replaced, is running
        if r._last_busy_rx > self._t_cmd:  # it rose after the command and has fallen since
            return self._ended_at_goal(st.t_rx)
        if time.monotonic() - self._t_cmd < r.busy_start_timeout:
            return None  # not started yet: the gap before the first state update
        # Never became busy: rejected, or a zero-length move already done.
        return self._ended_at_goal(self._t_cmd)

    def _ended_at_goal(self, t_end: float) -> bool | None:
        """Whether the setpoint is at the goal and the arm ENABLED; waits (None) a moment
        for a setpoint that arrived after ``t_end``, the setpoint travelling on its own topic."""
        r = self._robot
        sp = r._setpoint
        if sp is None or sp.t_rx <= t_end:
            if time.monotonic() - t_end < r.busy_start_timeout:
                return None
            if sp is None:
                return False
        at_goal = float(np.linalg.norm(sp.msg.position - self._goal)) <= r.goal_tolerance
        return bool(at_goal and r.operating_state() is OperatingState.ENABLED)

    def is_busy(self) -> bool:
        """True from the command until a state received after it ends the move."""
        return self._outcome() is None

    def wait(self, timeout: float = 30.0, *, watch: Callable[[], object] | None = None, watch_period: float = 0.01) -> bool:
        r = self._robot
        end = time.monotonic() + timeout
        next_watch = time.monotonic() + watch_period
        with r._cond:
            while True:
                done = self._outcome()
                if done is not None:
                    return done
                now = time.monotonic()
                if now >= end:
                    return False
                if watch is not None and now >= next_watch:
                    r._cond.release()
                    try:
                        watch()  # may raise: the move is left to the caller's hold()
                    finally:
                        r._cond.acquire()
                    next_watch = time.monotonic() + watch_period
                wake = min(end, next_watch) if watch is not None else end
                r._cond.wait(max(0.0, min(wake - time.monotonic(), 0.05)))


class DVRKRobot:
    """A dVRK arm (``PSM1``, ``PSM2``, ``ECM``...) over ROS 1 CRTK topics; see the module docstring.

    Parameters (after ``arm``, keyword-only)
    ----------
    namespace:
        Prefix before the arm name (``""`` for ``/PSM1/...``).
    connect_timeout:
        Seconds to wait for the first ``measured_cp`` and ``operating_state``.
    busy_start_timeout:
        Seconds a ``move_cp`` may take to report ``is_busy`` before it counts as done (setpoint
        at the goal) or rejected.
    goal_tolerance:
        Metres: how far the setpoint may end from a ``move_cp`` goal for the move to count
        as completed (a real arm's setpoint is rounded on its way through joint space).
    hold_settle:
        Seconds a motion command waits after a ``hold``. ROS 1 keeps the order of the
        messages of one topic only: a hold and the retract sent right after it travel on two
        connections, and a console that got the hold last would stop the retract it had
        just started. The controller's safe stop is hold, then retract.
    """

    def __init__(
        self,
        arm: str = "PSM1",
        *,
        namespace: str = "",
        connect_timeout: float = 10.0,
        busy_start_timeout: float = 0.5,
        goal_tolerance: float = 1e-5,
        hold_settle: float = 0.05,
        node_name: str = "palpate",
    ) -> None:
        if not arm or "/" in arm.strip("/"):
            raise ConfigError(f"dVRK arm name must be like 'PSM1'; got {arm!r}")
        if not (float(goal_tolerance) > 0 and math.isfinite(float(goal_tolerance))):
            raise ConfigError(f"goal_tolerance must be a positive number of metres; got {goal_tolerance!r}")
        if not float(busy_start_timeout) > 0:
            raise ConfigError(f"busy_start_timeout must be positive seconds; got {busy_start_timeout!r}")
        if not (0 <= float(hold_settle) <= 1.0):
            raise ConfigError(f"hold_settle must be seconds in [0, 1]; got {hold_settle!r}")
        init_node(node_name)
        self.name = arm.strip("/")
        self.busy_start_timeout = float(busy_start_timeout)
        self.goal_tolerance = float(goal_tolerance)
        self.hold_settle = float(hold_settle)
        self._hold_t = -math.inf
        ns = "/" + "/".join(p for p in (namespace.strip("/"), self.name) if p)
        self._ns = ns
        self._cond = threading.Condition()
        self._measured: Received | None = None
        self._setpoint: Received | None = None
        self._state: Received | None = None
        self._last_busy_rx = -math.inf
        #: The type name the console publishes ``operating_state`` as (current or legacy).
        self.state_type: str | None = None
        self._warned_types: set[str] = set()
        self._subs = [
            rospy.Subscriber(ns + "/measured_cp", PoseStamped, self._on_measured, queue_size=1),
            rospy.Subscriber(ns + "/setpoint_cp", PoseStamped, self._on_setpoint, queue_size=1),
            rospy.Subscriber(ns + "/operating_state", rospy.AnyMsg, self._on_state, queue_size=10),
        ]
        self._pub_move = rospy.Publisher(ns + "/move_cp", PoseStamped, queue_size=1, latch=False)
        self._pub_servo = rospy.Publisher(ns + "/servo_cp", PoseStamped, queue_size=1, latch=False)
        self._pub_hold = rospy.Publisher(ns + "/hold", Empty, queue_size=1, latch=False)
        self._pub_state = rospy.Publisher(ns + "/state_command", StringStamped, queue_size=1, latch=False)
        self.closed = False
        end = time.monotonic() + connect_timeout
        pubs = (self._pub_move, self._pub_servo, self._pub_hold, self._pub_state)
        while time.monotonic() < end:
            if self._measured is not None and self._state is not None and all(p.get_num_connections() > 0 for p in pubs):
                break
            time.sleep(0.01)
        else:
            self.close()
            odd = f"; operating_state came as {sorted(self._warned_types)}, not crtk_msgs/OperatingState" if self._warned_types else ""
            raise RobotTimeout(
                f"no dVRK arm {ns} answered within {connect_timeout:.1f} s (measured_cp/operating_state topics, "
                f"command subscribers){odd}; is the console running and ROS_MASTER_URI right?"
            )

    # --- callbacks (rospy threads): stamp the local arrival time ------------------
    def _on_measured(self, m: Any) -> None:
        t = time.monotonic()
        try:
            pose = msg_to_pose(m)
        except Exception:  # invalid data: keep it out, measured_cp goes stale
            return
        with self._cond:
            self._measured = Received(pose, t)

    def _on_setpoint(self, m: Any) -> None:
        t = time.monotonic()
        try:
            pose = msg_to_pose(m)
        except Exception:
            return
        with self._cond:
            self._setpoint = Received(pose, t)
            self._cond.notify_all()

    def _on_state(self, raw: Any) -> None:
        """An ``operating_state`` of the current or the legacy type name (same md5 sum)."""
        t = time.monotonic()
        header = getattr(raw, "_connection_header", None) or {}
        type_name, md5 = header.get("type", ""), header.get("md5sum", "")
        if type_name not in OPERATING_STATE_TYPES or md5 not in ("*", OperatingStateMsg._md5sum):
            if type_name not in self._warned_types:
                self._warned_types.add(type_name)
                rospy.logwarn(
                    f"{self._ns}/operating_state has type {type_name!r} (md5 {md5}); expected one of "
                    f"{OPERATING_STATE_TYPES} with md5 {OperatingStateMsg._md5sum}: ignored"
                )
            return
        try:
            msg = OperatingStateMsg().deserialize(raw._buff)
        except Exception:
            return
        with self._cond:
            self.state_type = type_name
            self._state = Received(msg, t)
            if msg.is_busy:
                self._last_busy_rx = t
            self._cond.notify_all()

    # --- CRTK --------------------------------------------------------------------
    def now(self) -> float:
        return float(rospy.Time.now().to_sec())

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def operating_state(self) -> OperatingState:
        st = self._state
        if st is None:
            return OperatingState.DISABLED
        try:
            return OperatingState(st.msg.state)
        except ValueError:
            return OperatingState.FAULT

    def is_homed(self) -> bool:
        st = self._state
        return bool(st is not None and st.msg.is_homed)

    def _state_command(self, cmd: str) -> float:
        """Publish a ``state_command``; returns the local monotonic time it was sent (s)."""
        self._check_open()
        m = StringStamped()
        m.header.stamp = rospy.Time.now()
        m.string = cmd
        t = time.monotonic()
        self._pub_state.publish(m)
        return t

    def _command_state(self, cmd: str, ok: Callable[[Any], bool], timeout: float) -> bool:
        """True at once if the last state satisfies ``ok``; else send ``cmd`` and wait up to
        ``timeout`` s for a state received after it that does."""
        self._check_open()
        with self._cond:
            st = self._state
            if st is not None and ok(st.msg):
                return True
        t = self._state_command(cmd)
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                st = self._state
                if st is not None and st.t_rx > t and ok(st.msg):
                    return True
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))

    def enable(self, timeout: float = 5.0) -> bool:
        return self._command_state("enable", lambda s: s.state == "ENABLED", timeout)

    def home(self, timeout: float = 30.0) -> bool:
        return self._command_state("home", lambda s: s.state == "ENABLED" and s.is_homed and not s.is_busy, timeout)

    def disable(self, timeout: float = 5.0) -> bool:
        """Request DISABLED (power off); True once reached within ``timeout`` seconds."""
        return self._command_state("disable", lambda s: s.state == "DISABLED", timeout)

    def unhome(self, timeout: float = 5.0) -> bool:
        """Forget the homing; True once the arm reports not homed within ``timeout`` seconds."""
        return self._command_state("unhome", lambda s: not s.is_homed and not s.is_busy, timeout)

    def pause(self, timeout: float = 5.0) -> bool:
        """Pause the arm (it stops and drops motion commands); True once PAUSED."""
        return self._command_state("pause", lambda s: s.state == "PAUSED", timeout)

    def resume(self, timeout: float = 5.0) -> bool:
        """Leave PAUSED; True once ENABLED again within ``timeout`` seconds."""
        return self._command_state("resume", lambda s: s.state == "ENABLED", timeout)

    def measured_cp(self, *, max_age: float | None = None) -> Pose:
        """The last measured pose (timestamp: the console's header stamp); ``max_age`` is
        measured from its arrival on this computer."""
        self._check_open()
        rx = self._measured
        if rx is None or not rx.msg.valid:
            raise RobotTimeout(f"{self._ns}/measured_cp is invalid (no data or timestamp 0)")
        if max_age is not None:
            age = time.monotonic() - rx.t_rx
            if age > max_age:
                raise RobotTimeout(f"{self._ns}/measured_cp is stale: {age:.3f} s old, limit {max_age:.3f} s")
        pose: Pose = rx.msg
        return pose

    def setpoint_cp(self) -> Pose:
        self._check_open()
        rx = self._setpoint
        if rx is None:
            raise RobotTimeout(f"{self._ns}/setpoint_cp has not been received")
        pose: Pose = rx.msg
        return pose

    def _goal_pose(self, goal: Pose | ArrayLike) -> Pose:
        if isinstance(goal, Pose):
            return goal
        pos = _as_position(goal, name="goal")
        rx = self._measured
        rot = rx.msg.rotation if rx is not None else np.eye(3)
        return Pose(pos, rot, 0.0)

    def move_cp(self, goal: Pose | ArrayLike) -> _Handle:
        g = self._goal_pose(goal)
        self._check_open()
        m = pose_to_msg(g)
        self._settle_hold()
        t = time.monotonic()
        self._pub_move.publish(m)
        return _Handle(self, t, g.position.copy())

    def servo_cp(self, goal: Pose | ArrayLike) -> None:
        g = self._goal_pose(goal)
        self._check_open()
        self._settle_hold()
        self._pub_servo.publish(pose_to_msg(g))

    def hold(self) -> None:
        if self.closed:
            return
        self._pub_hold.publish(Empty())
        self._hold_t = time.monotonic()

    def _settle_hold(self) -> None:
        """Wait until ``hold_settle`` seconds have passed since the last hold was sent."""
        wait = self._hold_t + self.hold_settle - time.monotonic()
        if wait > 0:
            time.sleep(wait)

    def _check_open(self) -> None:
        if self.closed:
            raise RobotError(f"the connection to {self._ns} is closed")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for s in self._subs:
            s.unregister()
        for p in (self._pub_move, self._pub_servo, self._pub_hold, self._pub_state):
            p.unregister()

    def __enter__(self) -> DVRKRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.hold()
            time.sleep(0.05)  # let the hold go out before the publisher is torn down
        finally:
            self.close()
