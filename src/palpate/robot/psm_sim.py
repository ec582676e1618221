"""A simulated dVRK PSM as a ROS 1 node, for testing the dVRK adapter against a real master.

``python -m palpate.robot.psm_sim PSM1 [--rate 200]`` publishes ``measured_cp``,
``setpoint_cp`` and ``operating_state`` and follows ``move_cp``, ``servo_cp``, ``hold`` and
``state_command`` (``enable``, ``home``, ``disable``) the way a dVRK console does, with
the kinematics of :class:`~palpate.robot.sim.SimulatedRobot` run on the wall clock
(positioning error 0 by default). Commands arriving while DISABLED, unhomed or in FAULT
are dropped. Test hooks: ``/ARM/sim/reset`` (``std_msgs/Empty``: power-on state) and
``/ARM/sim/freeze`` (``std_msgs/Bool``: stop publishing measured_cp, for stale-state tests).
"""

from __future__ import annotations

import argparse
import threading
import time
from typing import Any

import numpy as np


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("arm", nargs="?", default="PSM1")
    ap.add_argument("--rate", type=float, default=200.0, help="publishing rate, Hz")
    ap.add_argument("--move-speed", type=float, default=0.05, help="move_cp speed, m/s")
    ap.add_argument("--position-error", type=float, default=0.0, help="RMS positioning error, m")
    args = ap.parse_args(argv)

    import rospy
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Bool, Empty

    from palpate.errors import SafetyError
    from palpate.robot.crtk_msgs import StringStamped, operating_state
    from palpate.robot.dvrk import pose_to_msg
    from palpate.robot.interface import OperatingState, Pose
    from palpate.robot.sim import SimulatedRobot

    rospy.init_node(f"psm_sim_{args.arm}", anonymous=False, disable_signals=True)
    ns = "/" + args.arm
    lock = threading.Lock()

    def fresh() -> SimulatedRobot:
        return SimulatedRobot(
            name=args.arm,
            position_error=args.position_error,
            move_speed=args.move_speed,
            max_speed=max(0.1, args.move_speed),
            max_acceleration=2.0,
            start_time=time.time(),
        )

    state: dict[str, Any] = {"robot": fresh(), "handle": None, "frozen": False, "homing": False}

    def advance() -> SimulatedRobot:
        r: SimulatedRobot = state["robot"]
        now = time.time()
        if now > r.now():
            r.sleep(now - r.now())
        return r

    def on_move(m: PoseStamped) -> None:
        with lock:
            r = advance()
            p = m.pose.position
            try:
                state["handle"] = r.move_cp([p.x, p.y, p.z])
            except SafetyError as exc:
                rospy.logwarn(f"move_cp refused: {exc}")

    def on_servo(m: PoseStamped) -> None:
        with lock:
            r = advance()
            p = m.pose.position
            try:
                r.servo_cp([p.x, p.y, p.z])
            except SafetyError as exc:
                rospy.logwarn(f"servo_cp refused: {exc}")
            state["handle"] = None

    def on_hold(_: Empty) -> None:
        with lock:
            advance().hold()
            state["handle"] = None

    def on_state(m: StringStamped) -> None:
        with lock:
            r = advance()
            cmd = m.string
            if cmd == "enable":
                r.enable()
            elif cmd == "disable":
                r._state = OperatingState.DISABLED
            elif cmd == "home":
                # Homing is a motion: start it and let the loop report busy until done.
                if r.operating_state() is OperatingState.ENABLED:
                    r._log("home")
                    state["handle"] = r._start_move(r.home_position)
                    state["homing"] = True

    def on_reset(_: Empty) -> None:
        with lock:
            state["robot"] = fresh()
            state["handle"] = None
            state["homing"] = False
            state["frozen"] = False

    def on_freeze(m: Bool) -> None:
        state["frozen"] = bool(m.data)

    pub_m = rospy.Publisher(ns + "/measured_cp", PoseStamped, queue_size=1)
    pub_s = rospy.Publisher(ns + "/setpoint_cp", PoseStamped, queue_size=1)
    pub_o = rospy.Publisher(ns + "/operating_state", operating_state, queue_size=1)
    rospy.Subscriber(ns + "/move_cp", PoseStamped, on_move, queue_size=10)
    rospy.Subscriber(ns + "/servo_cp", PoseStamped, on_servo, queue_size=10)
    rospy.Subscriber(ns + "/hold", Empty, on_hold, queue_size=10)
    rospy.Subscriber(ns + "/state_command", StringStamped, on_state, queue_size=10)
    rospy.Subscriber(ns + "/sim/reset", Empty, on_reset, queue_size=10)
    rospy.Subscriber(ns + "/sim/freeze", Bool, on_freeze, queue_size=10)

    period = 1.0 / args.rate
    while not rospy.is_shutdown():
        with lock:
            r = advance()
            h = state["handle"]
            busy = bool(h is not None and h.is_busy())
            if state.get("homing") and not busy:
                r._homed = True
                state["homing"] = False
            st = operating_state()
            st.header.stamp = rospy.Time.now()
            st.state = r.operating_state().value
            st.is_homed = r.is_homed()
            st.is_busy = busy
            meas = Pose(r.true_position(), timestamp=r.now())
            sp = Pose(r._commanded_now(), timestamp=r.now())
        if not state["frozen"]:
            pub_m.publish(pose_to_msg(meas))
        pub_s.publish(pose_to_msg(sp))
        pub_o.publish(st)
        time.sleep(period)
    _ = np


if __name__ == "__main__":
    main()
