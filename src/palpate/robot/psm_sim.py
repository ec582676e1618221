"""A simulated dVRK PSM as a ROS 1 node, for testing the dVRK adapter against a real master.

``python -m palpate.robot.psm_sim PSM1 [--mode on-change|periodic] [--clock-offset S]``
publishes ``measured_cp`` and ``setpoint_cp`` at ``--rate`` Hz and ``operating_state``,
and follows ``move_cp``, ``servo_cp``, ``hold`` and ``state_command`` (``enable``,
``disable``, ``home``, ``unhome``, ``pause``, ``resume``) the way a dVRK console does, with
the kinematics of :class:`~palpate.robot.sim.SimulatedRobot` run on the wall clock
(positioning error 0 by default). Motion commands arriving while DISABLED, PAUSED,
unhomed or in FAULT are dropped.

``operating_state`` is published the way the console publishes it: latched, and only
when the state, ``is_homed`` or ``is_busy`` changes (``--mode on-change``, the default);
``--mode periodic`` publishes it with every pose instead. ``--clock-offset`` adds seconds
to every header stamp, a console whose clock disagrees with the client's, and
``--legacy-type`` publishes ``operating_state`` under its name before ``crtk_msgs`` 1.1.
``--setpoint-error`` offsets the reported ``setpoint_cp`` from the commanded one, as the
rounding of a real arm's setpoint through joint space does. ``--hold-latency`` delays
every ``hold``, as a hold that reaches the console after a move sent after it on another
connection.

``--palp-port-file FILE`` also runs a simulated PALP probe on a pseudo-terminal
(:class:`palpate.probe.links.PtyPalp`) and writes its path to FILE: the probe is on this
arm's tip, pressing a simulated phantom (``--palp-phantom disk|horseshoe`` of
``--palp-area-cm2``, a ``--palp-region-mm W,H`` region whose first corner is
``--palp-origin-mm X,Y,Z`` in the robot frame, ``--palp-tilt-deg``, ``--palp-yaw-deg``):
below the surface the tip deflects by the indentation times a compliance that grows from
0.05 in soft tissue to 0.7 over the tumor (the tissue's sigmoid, plus ``--palp-noise``
per sample; soft tissue barely deflects the tip, as the simulated tissue's stiffness is
near 0 there), the PALP adding its own 12.9 um noise,
so a lab's whole stack (the dVRK adapter, the serial reader) runs on one computer.

Test hooks: ``/ARM/sim/palp_unplug`` (``std_msgs/Empty``: close the PALP's
pseudo-terminal, a pulled cable), ``/ARM/sim/reset`` (``std_msgs/Empty``: power-on state, its operating state
published again), ``/ARM/sim/freeze`` (``std_msgs/Bool``: stop publishing measured_cp,
for stale-state tests) and ``/ARM/sim/fault`` (``std_msgs/Empty``: enter FAULT).
"""

from __future__ import annotations

import argparse
import collections
import math
import threading
import time
from typing import Any

import numpy as np

MODES = ("on-change", "periodic")
#: The simulated PALP's compliance (deflection per indentation) in soft tissue and over the tumor.
SOFT, HARD = 0.05, 0.7
#: Time constant of the tip's contact with the tissue, s: the simulated tip follows the arm
#: smoothly (a servo step that arrives late moves the arm at once, never the tissue under it).
TIP_LAG_S = 0.02


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("arm", nargs="?", default="PSM1")
    ap.add_argument("--rate", type=float, default=200.0, help="pose publishing rate, Hz")
    ap.add_argument("--mode", choices=MODES, default="on-change", help="how operating_state is published")
    ap.add_argument("--clock-offset", type=float, default=0.0, help="seconds added to every header stamp")
    ap.add_argument("--legacy-type", action="store_true", help="publish operating_state as crtk_msgs/operating_state")
    ap.add_argument("--move-speed", type=float, default=0.05, help="move_cp speed, m/s")
    ap.add_argument("--position-error", type=float, default=0.0, help="RMS positioning error, m")
    ap.add_argument("--setpoint-error", type=float, default=0.0, help="offset along x of the reported setpoint_cp, m")
    ap.add_argument("--hold-latency", type=float, default=0.0,
                    help="seconds a hold takes to arrive (its own connection, later than a move sent after it)")
    ap.add_argument("--palp-port-file", default=None, help="run a simulated PALP on a pty; write its path here")
    ap.add_argument("--palp-phantom", default="disk", help="the phantom's tumor (disk, horseshoe)")
    ap.add_argument("--palp-area-cm2", type=float, default=None, help="the tumor's area, cm^2 (default: the phantom's)")
    ap.add_argument("--palp-region-mm", default="54,49", help="the region W,H, mm")
    ap.add_argument("--palp-origin-mm", default="-27,-24.5,-100", help="the region's first corner X,Y,Z, mm, robot frame")
    ap.add_argument("--palp-tilt-deg", type=float, default=0.0)
    ap.add_argument("--palp-yaw-deg", type=float, default=0.0)
    ap.add_argument("--palp-noise", type=float, default=0.0,
                    help="noise added to the tissue's stiffness in each PALP sample, a fraction of its range (default 0: "
                         "the probe's own 12.9 um noise only)")
    ap.add_argument("--palp-seed", type=int, default=0)
    args = ap.parse_args(argv)
    if not args.rate > 0:
        ap.error(f"--rate must be positive Hz; got {args.rate}")

    import rospy
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import Bool, Empty

    from palpate.errors import SafetyError
    from palpate.robot.crtk_msgs import LegacyOperatingState, StringStamped
    from palpate.robot.crtk_msgs import OperatingState as OperatingStateMsg
    from palpate.robot.dvrk import pose_to_msg
    from palpate.robot.interface import OperatingState, Pose
    from palpate.robot.sim import SimulatedRobot

    rospy.init_node(f"psm_sim_{args.arm}", anonymous=False, disable_signals=True)
    ns = "/" + args.arm
    lock = threading.Lock()
    on_change = args.mode == "on-change"
    state_cls = LegacyOperatingState if args.legacy_type else OperatingStateMsg

    def stamp() -> float:
        """The console's clock: the wall clock plus the offset, seconds."""
        return time.time() + args.clock_offset

    def fresh() -> SimulatedRobot:
        return SimulatedRobot(
            name=args.arm,
            position_error=args.position_error,
            move_speed=args.move_speed,
            max_speed=max(0.1, args.move_speed),
            max_acceleration=2.0,
            start_time=time.time(),
        )

    state: dict[str, Any] = {"robot": fresh(), "handle": None, "frozen": False, "homing": False, "republish": True}

    def advance() -> SimulatedRobot:
        r: SimulatedRobot = state["robot"]
        now = time.time()
        if now > r.now():
            r.sleep(now - r.now())
        return r

    def stop(r: SimulatedRobot) -> None:
        r.hold()
        state["handle"] = None
        state["homing"] = False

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
        if args.hold_latency > 0:  # rospy runs each subscription's callbacks in a thread of its own
            time.sleep(args.hold_latency)
        with lock:
            stop(advance())

    def on_state(m: StringStamped) -> None:
        with lock:
            r = advance()
            cmd, now = m.string, r.operating_state()
            if cmd == "enable":
                if now is OperatingState.PAUSED:
                    r._state = OperatingState.ENABLED
                else:
                    r.enable()
            elif cmd == "disable":
                stop(r)
                r._state = OperatingState.DISABLED
            elif cmd == "home":
                # Homing is a motion: start it and let the loop report busy until done.
                if now is OperatingState.ENABLED:
                    r._log("home")
                    state["handle"] = r._start_move(r.home_position)
                    state["homing"] = True
            elif cmd == "unhome":
                if now is not OperatingState.FAULT:
                    stop(r)
                    r._homed = False
            elif cmd == "pause":
                if now is OperatingState.ENABLED:
                    stop(r)
                    r._state = OperatingState.PAUSED
            elif cmd == "resume":
                if now is OperatingState.PAUSED:
                    r._state = OperatingState.ENABLED
            else:
                rospy.logwarn(f"unknown state_command {cmd!r} ignored")

    def on_reset(_: Empty) -> None:
        with lock:
            state.update(robot=fresh(), handle=None, homing=False, frozen=False, republish=True)

    def on_fault(_: Empty) -> None:
        with lock:
            advance()._enter_fault("fault injected through sim/fault")
            state["handle"] = None
            state["homing"] = False

    def on_freeze(m: Bool) -> None:
        state["frozen"] = bool(m.data)

    palp = None
    track: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=int(2 * args.rate) + 2)
    if args.palp_port_file:
        palp = _start_palp(args, lambda times: _tip_at(lock, advance, track, times))
        rospy.Subscriber(ns + "/sim/palp_unplug", Empty, lambda _: palp.unplug(), queue_size=1)

    pub_m = rospy.Publisher(ns + "/measured_cp", PoseStamped, queue_size=1)
    pub_s = rospy.Publisher(ns + "/setpoint_cp", PoseStamped, queue_size=1)
    pub_o = rospy.Publisher(ns + "/operating_state", state_cls, queue_size=10, latch=on_change)
    rospy.Subscriber(ns + "/move_cp", PoseStamped, on_move, queue_size=10)
    rospy.Subscriber(ns + "/servo_cp", PoseStamped, on_servo, queue_size=10)
    rospy.Subscriber(ns + "/hold", Empty, on_hold, queue_size=10)
    rospy.Subscriber(ns + "/state_command", StringStamped, on_state, queue_size=10)
    rospy.Subscriber(ns + "/sim/reset", Empty, on_reset, queue_size=10)
    rospy.Subscriber(ns + "/sim/freeze", Bool, on_freeze, queue_size=10)
    rospy.Subscriber(ns + "/sim/fault", Empty, on_fault, queue_size=10)

    sp_offset = np.array([args.setpoint_error, 0.0, 0.0])
    period = 1.0 / args.rate
    last: tuple[str, bool, bool] | None = None
    while not rospy.is_shutdown():
        with lock:
            r = advance()
            h = state["handle"]
            busy = bool(h is not None and h.is_busy())
            if state["homing"] and not busy:
                r._homed = True
                state["homing"] = False
            key = (r.operating_state().value, r.is_homed(), busy)
            send_state = not on_change or key != last or state["republish"]
            state["republish"] = False
            t = stamp()
            meas = Pose(r.true_position())
            track.append((time.time(), meas.position.copy()))
            sp = Pose(r._commanded_now() + sp_offset)
        if not state["frozen"]:
            pub_m.publish(pose_to_msg(meas, stamp=t))
        pub_s.publish(pose_to_msg(sp, stamp=t))
        if send_state:
            st = state_cls()
            st.header.stamp = rospy.Time.from_sec(t)
            st.state, st.is_homed, st.is_busy = key
            pub_o.publish(st)
            last = key
        time.sleep(period)
    if palp is not None:
        palp.close()


def _tip_at(lock: threading.Lock, advance: Any, track: collections.deque[tuple[float, np.ndarray]], times: Any) -> Any:
    """The tip's positions (n, 3) at wall-clock ``times`` (n,): interpolated in the poses
    the loop published, the latest one now (a block of PALP samples sent late still
    follows the tip as it moved)."""
    with lock:
        now, here = time.time(), advance().true_position()
        hist = [*track, (now, here)]
    ts = np.array([t for t, _ in hist])
    ps = np.array([p for _, p in hist])
    t = np.clip(np.asarray(times, dtype=np.float64), ts[0], ts[-1])
    return np.column_stack([np.interp(t, ts, ps[:, k]) for k in range(3)])


def _numbers(text: str, n: int, what: str) -> list[float]:
    v = [float(x) for x in text.split(",")]
    if len(v) != n:
        raise SystemExit(f"{what} needs {n} comma-separated numbers; got {text!r}")
    return v


def _start_palp(args: argparse.Namespace, tip: Any) -> Any:
    """The simulated PALP on a pty, its deflection that of the tip pressing the phantom."""
    from pathlib import Path

    from palpate.geometry import Workspace
    from palpate.probe.links import PtyPalp
    from palpate.probe.simulated import PalpModel, SimulatedPalp
    from palpate.probe.spec import HARD_STOP_M
    from palpate.tissue.model import SigmoidTissue
    from palpate.tissue.phantoms import physical_phantom
    from palpate.tissue.plane import TissuePlane

    w, h = (v * 1e-3 for v in _numbers(args.palp_region_mm, 2, "--palp-region-mm"))
    origin = [v * 1e-3 for v in _numbers(args.palp_origin_mm, 3, "--palp-origin-mm")]
    ws = Workspace(w, h, (0.0, 0.0), 50, 50)
    area = None if args.palp_area_cm2 is None else args.palp_area_cm2 * 1e-4
    tissue = SigmoidTissue(physical_phantom(args.palp_phantom).shape(ws, area=area), ws, noise=args.palp_noise)
    plane = TissuePlane.tilted(origin, tilt_deg=args.palp_tilt_deg, yaw_deg=args.palp_yaw_deg)
    rng = np.random.default_rng(args.palp_seed)

    lag: dict[str, Any] = {"p": None}
    rate_hz = PalpModel().rate_hz
    keep = math.exp(-1.0 / (rate_hz * TIP_LAG_S))

    def deflection(t: Any) -> Any:
        n = len(np.atleast_1d(t))
        now = time.time()
        pos = tip(now - (n - 1 - np.arange(n)) / rate_hz)  # the block's samples, 1/rate apart
        for i in range(n):  # the tissue and the tip follow the arm through a first-order lag
            lag["p"] = pos[i] if lag["p"] is None else keep * lag["p"] + (1.0 - keep) * pos[i]
            pos[i] = lag["p"]
        uv, depth = plane.to_tissue(pos)
        compliance = np.clip(SOFT + (HARD - SOFT) * tissue.measure(uv, rng), 0.0, 1.0)  # noise never lifts the tip
        return np.minimum(np.maximum(depth, 0.0) * compliance, HARD_STOP_M)

    palp = PtyPalp(SimulatedPalp(deflection, rng=args.palp_seed))
    palp.start()
    tmp = Path(args.palp_port_file + ".tmp")
    tmp.write_text(palp.port)
    tmp.replace(args.palp_port_file)
    return palp


if __name__ == "__main__":
    main()
