"""The dVRK adapter: CRTK topics over ROS 1 (``dvrk://PSM1``).

Talks to a dVRK console (or anything that speaks its CRTK interface, such as
``python -m palpate.robot.psm_sim``) through rospy, which only this module imports:

=========================  ===============================  =========================
topic                      type                             direction
=========================  ===============================  =========================
``/PSM1/measured_cp``      ``geometry_msgs/PoseStamped``    subscribed
``/PSM1/setpoint_cp``      ``geometry_msgs/PoseStamped``    subscribed
``/PSM1/operating_state``  ``crtk_msgs/operating_state``    subscribed
``/PSM1/move_cp``          ``geometry_msgs/PoseStamped``    published
``/PSM1/servo_cp``         ``geometry_msgs/PoseStamped``    published
``/PSM1/hold``             ``std_msgs/Empty``               published
``/PSM1/state_command``    ``crtk_msgs/StringStamped``      published (enable, home)
=========================  ===============================  =========================

The master is the one in ``ROS_MASTER_URI`` (set ``ROS_HOSTNAME`` or ``ROS_IP`` to an
address the console can reach; docs/robot.md). ``measured_cp(max_age=...)`` raises
``RobotTimeout`` on stale or invalid data, like the CRTK client. ``move_cp`` returns a
handle whose ``wait`` follows the CRTK wait-move semantics: wait for ``is_busy`` to rise
after the command, then to fall.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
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

    from palpate.robot.crtk_msgs import StringStamped, operating_state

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


def pose_to_msg(pose: Pose, frame_id: str = "") -> Any:
    """A ``geometry_msgs/PoseStamped`` for a :class:`Pose` (stamped now)."""
    m = PoseStamped()
    m.header.stamp = rospy.Time.now()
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


class _Handle:
    def __init__(self, robot: DVRKRobot, t_cmd: float, goal: F64) -> None:
        self._robot = robot
        self._t_cmd = t_cmd
        self._goal = goal

    def is_busy(self) -> bool:
        st = self._robot._state_msg
        return bool(st is not None and st.is_busy and st.header.stamp.to_sec() >= self._t_cmd)

    def wait(self, timeout: float = 30.0, *, watch: Callable[[], object] | None = None, watch_period: float = 0.01) -> bool:
        r = self._robot
        end = time.monotonic() + timeout
        start_deadline = time.monotonic() + min(timeout, r.busy_start_timeout)
        started = False
        next_watch = time.monotonic() + watch_period
        while time.monotonic() < end:
            if watch is not None and time.monotonic() >= next_watch:
                watch()  # may raise: the move is left to the caller's hold()
                next_watch = time.monotonic() + watch_period
            st = r._state_msg
            if st is not None and st.header.stamp.to_sec() >= self._t_cmd:
                if st.state == OperatingState.FAULT.value:
                    return False
                if st.is_busy:
                    started = True
                elif started:
                    return True
            if not started and time.monotonic() > start_deadline:
                # Never became busy: rejected, or a zero-length move already done.
                try:
                    sp = r.setpoint_cp().position
                except RobotError:
                    return False
                return bool(np.linalg.norm(sp - self._goal) < 1e-6 and r.operating_state() is OperatingState.ENABLED)
            time.sleep(0.002)
        return False


class DVRKRobot:
    """A dVRK arm (``PSM1``, ``PSM2``, ``ECM``...) over ROS 1 CRTK topics; see the module docstring.

    Parameters (after ``arm``, keyword-only)
    ----------
    namespace:
        Prefix before the arm name (``""`` for ``/PSM1/...``).
    connect_timeout:
        Seconds to wait for the first ``measured_cp`` and ``operating_state``.
    busy_start_timeout:
        Seconds a ``move_cp`` may take to report ``is_busy`` before it counts as rejected.
    """

    def __init__(self, arm: str = "PSM1", *, namespace: str = "", connect_timeout: float = 10.0, busy_start_timeout: float = 0.5, node_name: str = "palpate") -> None:
        if not arm or "/" in arm.strip("/"):
            raise ConfigError(f"dVRK arm name must be like 'PSM1'; got {arm!r}")
        init_node(node_name)
        self.name = arm.strip("/")
        self.busy_start_timeout = float(busy_start_timeout)
        ns = "/" + "/".join(p for p in (namespace.strip("/"), self.name) if p)
        self._ns = ns
        self._lock = threading.Lock()
        self._measured: Pose | None = None
        self._setpoint: Pose | None = None
        self._state_msg: Any = None
        self._subs = [
            rospy.Subscriber(ns + "/measured_cp", PoseStamped, self._on_measured, queue_size=1),
            rospy.Subscriber(ns + "/setpoint_cp", PoseStamped, self._on_setpoint, queue_size=1),
            rospy.Subscriber(ns + "/operating_state", operating_state, self._on_state, queue_size=1),
        ]
        self._pub_move = rospy.Publisher(ns + "/move_cp", PoseStamped, queue_size=1, latch=False)
        self._pub_servo = rospy.Publisher(ns + "/servo_cp", PoseStamped, queue_size=1, latch=False)
        self._pub_hold = rospy.Publisher(ns + "/hold", Empty, queue_size=1, latch=False)
        self._pub_state = rospy.Publisher(ns + "/state_command", StringStamped, queue_size=1, latch=False)
        self.closed = False
        end = time.monotonic() + connect_timeout
        pubs = (self._pub_move, self._pub_servo, self._pub_hold, self._pub_state)
        while time.monotonic() < end:
            if self._measured is not None and self._state_msg is not None and all(p.get_num_connections() > 0 for p in pubs):
                break
            time.sleep(0.01)
        else:
            self.close()
            raise RobotTimeout(
                f"no dVRK arm {ns} answered within {connect_timeout:.1f} s (measured_cp/operating_state topics, "
                "command subscribers); is the console running and ROS_MASTER_URI right?"
            )

    # --- callbacks -------------------------------------------------------------
    def _on_measured(self, m: Any) -> None:
        try:
            self._measured = msg_to_pose(m)
        except Exception:  # invalid data: keep it out, measured_cp goes stale
            pass

    def _on_setpoint(self, m: Any) -> None:
        try:
            self._setpoint = msg_to_pose(m)
        except Exception:
            pass

    def _on_state(self, m: Any) -> None:
        self._state_msg = m

    # --- CRTK --------------------------------------------------------------------
    def now(self) -> float:
        return float(rospy.Time.now().to_sec())

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def operating_state(self) -> OperatingState:
        st = self._state_msg
        if st is None:
            return OperatingState.DISABLED
        try:
            return OperatingState(st.state)
        except ValueError:
            return OperatingState.FAULT

    def is_homed(self) -> bool:
        st = self._state_msg
        return bool(st is not None and st.is_homed)

    def _state_command(self, cmd: str) -> float:
        self._check_open()
        m = StringStamped()
        m.header.stamp = rospy.Time.now()
        m.string = cmd
        self._pub_state.publish(m)
        return float(m.header.stamp.to_sec())

    def enable(self, timeout: float = 5.0) -> bool:
        t = self._state_command("enable")
        return self._wait_state(lambda s: s.state == "ENABLED", t, timeout)

    def home(self, timeout: float = 30.0) -> bool:
        t = self._state_command("home")
        return self._wait_state(lambda s: s.state == "ENABLED" and s.is_homed and not s.is_busy, t, timeout)

    def _wait_state(self, ok: Any, t_cmd: float, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            st = self._state_msg
            if st is not None and st.header.stamp.to_sec() > t_cmd and ok(st):
                return True
            time.sleep(0.005)
        return False

    def measured_cp(self, *, max_age: float | None = None) -> Pose:
        self._check_open()
        pose = self._measured
        if pose is None or not pose.valid:
            raise RobotTimeout(f"{self._ns}/measured_cp is invalid (no data or timestamp 0)")
        if max_age is not None:
            age = self.now() - pose.timestamp
            if age > max_age:
                raise RobotTimeout(f"{self._ns}/measured_cp is stale: {age:.3f} s old, limit {max_age:.3f} s")
        return pose

    def setpoint_cp(self) -> Pose:
        self._check_open()
        pose = self._setpoint
        if pose is None:
            raise RobotTimeout(f"{self._ns}/setpoint_cp has not been received")
        return pose

    def _goal_pose(self, goal: Pose | ArrayLike) -> Pose:
        if isinstance(goal, Pose):
            return goal
        pos = _as_position(goal, name="goal")
        rot = self._measured.rotation if self._measured is not None else np.eye(3)
        return Pose(pos, rot, 0.0)

    def move_cp(self, goal: Pose | ArrayLike) -> _Handle:
        g = self._goal_pose(goal)
        self._check_open()
        m = pose_to_msg(g)
        self._pub_move.publish(m)
        return _Handle(self, float(m.header.stamp.to_sec()), g.position.copy())

    def servo_cp(self, goal: Pose | ArrayLike) -> None:
        g = self._goal_pose(goal)
        self._check_open()
        self._pub_servo.publish(pose_to_msg(g))

    def hold(self) -> None:
        if self.closed:
            return
        self._pub_hold.publish(Empty())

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
