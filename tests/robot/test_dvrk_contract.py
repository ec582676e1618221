"""The Robot contract on the dVRK adapter, against a simulated PSM node on a real
ROS 1 master bound to 127.0.0.1 (no mocks: real processes, real topics).

The simulated PSM runs as a console does (``operating_state`` latched, published on
change) or periodically, with its clock offset from this process's. The whole contract
runs on three of those consoles (on change with the clocks agreeing, on change with the
console 10 s ahead, periodic with it 10 s behind), the behaviours that depend on how the
state is published and on the clocks (enable and home on an arm already enabled and
homed, the move handle, the age of ``measured_cp``) on every mode and offset of -10, 0,
+10 s: the full product would only repeat the clock-free tests.
"""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from tests.robot.contract import RobotContract
from tests.ros import master, stop, why_not

try:
    import rospy
except ImportError:  # the module is skipped with the reason below
    rospy = None

_WHY = why_not("rosmaster")

pytestmark = [
    pytest.mark.skipif(bool(_WHY), reason=_WHY),
    pytest.mark.filterwarnings("ignore:notifyAll:DeprecationWarning"),
]

#: Simulated consoles by id: psm_sim arguments.
CONSOLES: dict[str, list[str]] = {
    "on-change": ["--mode", "on-change"],
    "on-change-10s": ["--mode", "on-change", "--clock-offset", "-10"],
    "on-change+10s": ["--mode", "on-change", "--clock-offset", "10"],
    "periodic": ["--mode", "periodic"],
    "periodic-10s": ["--mode", "periodic", "--clock-offset", "-10"],
    "periodic+10s": ["--mode", "periodic", "--clock-offset", "10"],
    "legacy-type": ["--mode", "on-change", "--legacy-type"],
    "rounding": ["--mode", "on-change", "--setpoint-error", "3e-6"],
    "late-hold": ["--mode", "on-change", "--hold-latency", "0.15"],
}
#: The default suite runs each test on one console of each mode, one of them with an offset
#: clock; the rest of the product is the long run's (``-m long``, also run by CI).
_DEFAULT = ("on-change", "periodic-10s")


def _consoles(keys: list[str]) -> list[object]:
    return [k if k in _DEFAULT else pytest.param(k, marks=pytest.mark.long) for k in keys]


CONTRACT_CONSOLES = _consoles(["on-change", "on-change+10s", "periodic-10s"])
EVERY_MODE_AND_OFFSET = _consoles([k for k in CONSOLES if k.startswith(("on-change", "periodic"))])


@pytest.fixture(scope="module")
def ros_master(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, str]]:
    with master(tmp_path_factory.mktemp("ros_home"), adopt=True) as env:
        yield env


@pytest.fixture(scope="module", params=["on-change"])
def psm(request: pytest.FixtureRequest, ros_master: dict[str, str]) -> Iterator[str]:
    """A simulated PSM1 console (an id of :data:`CONSOLES`), one at a time."""
    key: str = request.param
    node = subprocess.Popen(
        [sys.executable, "-m", "palpate.robot.psm_sim", "PSM1", *CONSOLES[key]],
        env=ros_master,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield key
    finally:
        stop(node)
        time.sleep(0.2)  # let the master and this node drop the old connections


def _offset(key: str) -> float:
    args = CONSOLES[key]
    return float(args[args.index("--clock-offset") + 1]) if "--clock-offset" in args else 0.0


def _connect(**kw: Any) -> Any:
    from palpate.robot.dvrk import DVRKRobot

    kw.setdefault("connect_timeout", 20.0)
    return DVRKRobot("PSM1", **kw)


def _poke(hook: str) -> float:
    """Publish ``std_msgs/Empty`` on the simulated PSM's ``/PSM1/sim/<hook>``; returns the
    local monotonic time it was sent."""
    from std_msgs.msg import Empty

    pub = rospy.Publisher(f"/PSM1/sim/{hook}", Empty, queue_size=1)
    end = time.monotonic() + 5
    while pub.get_num_connections() == 0 and time.monotonic() < end:
        time.sleep(0.01)
    t0 = time.monotonic()
    pub.publish(Empty())
    time.sleep(0.05)  # let it go out before the publisher is torn down
    pub.unregister()
    return t0


def _reset(robot: Any) -> None:
    """Put the simulated PSM back to its power-on state (DISABLED, not homed)."""
    t0 = _poke("reset")
    end = time.monotonic() + 5
    while time.monotonic() < end:
        st = robot._state
        if st is not None and st.t_rx > t0 and st.msg.state == "DISABLED" and not st.msg.is_homed:
            break
        time.sleep(0.01)
    else:
        pytest.fail("the simulated PSM did not report its power-on state after a reset")


def _ready(robot: Any) -> None:
    assert robot.enable(5.0)
    assert robot.home(30.0)


@pytest.fixture
def robot(psm: str) -> Iterator[Any]:
    from palpate.robot.urls import open_robot

    r = open_robot("dvrk://PSM1", connect_timeout=20.0)
    _reset(r)
    yield r
    r.close()


@pytest.mark.parametrize("psm", CONTRACT_CONSOLES, indirect=True)
class TestDVRKContract(RobotContract):
    @pytest.fixture
    def position_tolerance(self) -> float:
        return 1e-3

    def assert_held_after_exit(self, robot) -> None:  # type: ignore[no-untyped-def,override]
        from palpate.errors import RobotError

        assert robot.closed
        with pytest.raises(RobotError, match="closed"):
            robot.measured_cp()
        # A second connection sees the arm standing still (it was held, not left moving).
        other = _connect(connect_timeout=10.0)
        try:
            p1 = other.measured_cp(max_age=1.0).position
            time.sleep(0.3)
            p2 = other.measured_cp(max_age=1.0).position
            assert np.linalg.norm(p2 - p1) < 1e-4
        finally:
            other.close()


@pytest.mark.parametrize("psm", EVERY_MODE_AND_OFFSET, indirect=True)
class TestConsoleBehaviour:
    """What a console that publishes on change, or whose clock differs, asks of the adapter."""

    def test_enable_and_home_on_an_enabled_homed_arm_return_at_once(self, robot: Any) -> None:
        _ready(robot)
        t0 = time.monotonic()
        assert robot.enable(5.0)
        assert robot.home(30.0)
        assert time.monotonic() - t0 < 0.2
        # A new connection to the ready arm learns its state from the latched (or next) message.
        other = _connect()
        try:
            t0 = time.monotonic()
            assert other.enable(5.0)
            assert other.home(30.0)
            assert time.monotonic() - t0 < 0.2
            assert other.operating_state().value == "ENABLED" and other.is_homed()
        finally:
            other.close()

    def test_move_handle_is_busy_until_a_newer_state_ends_it(self, robot: Any) -> None:
        _ready(robot)
        start = robot.measured_cp(max_age=1.0).position
        goal = start + np.array([0.0, 0.0, 10e-3])
        handle = robot.move_cp(goal)
        assert handle.is_busy(), "busy in the gap before the first state after the command"
        assert handle.wait(10.0) is True
        assert robot._last_busy_rx > handle._t_cmd and robot._state.t_rx > robot._last_busy_rx
        assert not handle.is_busy()
        assert np.linalg.norm(robot.setpoint_cp().position - goal) <= robot.goal_tolerance
        # A move to where the arm already is completes too (busy for a moment, or never).
        assert robot.move_cp(goal).wait(5.0) is True

    def test_measured_cp_age_is_taken_on_arrival_not_from_the_console_clock(self, psm: str, robot: Any) -> None:
        from std_msgs.msg import Bool

        from palpate.errors import RobotTimeout

        pose = robot.measured_cp(max_age=0.2)
        assert abs(pose.timestamp - (time.time() + _offset(psm))) < 1.0, "timestamps are the console's"
        pub = rospy.Publisher("/PSM1/sim/freeze", Bool, queue_size=1)
        try:
            end = time.monotonic() + 5
            while pub.get_num_connections() == 0 and time.monotonic() < end:
                time.sleep(0.01)
            pub.publish(Bool(data=True))
            time.sleep(0.4)
            with pytest.raises(RobotTimeout, match="stale"):
                robot.measured_cp(max_age=0.2)
        finally:
            pub.publish(Bool(data=False))
            time.sleep(0.05)
            pub.unregister()
        robot.sleep(0.1)
        robot.measured_cp(max_age=0.2)


@pytest.mark.parametrize("psm", ["on-change", "periodic"], indirect=True)
def test_pause_resume_unhome_disable(robot: Any) -> None:
    _ready(robot)
    here = robot.measured_cp(max_age=1.0).position
    assert robot.pause(2.0) and robot.operating_state().value == "PAUSED"
    assert robot.move_cp(here + np.array([0.0, 5e-3, 0.0])).wait(1.0) is False, "moves are dropped while paused"
    assert robot.resume(2.0) and robot.operating_state().value == "ENABLED"
    assert robot.unhome(2.0) and not robot.is_homed()
    assert robot.home(30.0) and robot.is_homed()
    assert robot.disable(2.0) and robot.operating_state().value == "DISABLED"


@pytest.mark.parametrize("psm", ["legacy-type", "on-change"], indirect=True)
def test_operating_state_of_either_type_name_is_understood(psm: str, robot: Any) -> None:
    from palpate.robot.crtk_msgs import LegacyOperatingState, OperatingState

    assert OperatingState._type == "crtk_msgs/OperatingState"
    assert LegacyOperatingState._type == "crtk_msgs/operating_state"
    assert OperatingState._md5sum == LegacyOperatingState._md5sum == "b1bd4021639d9d9c5fbfff78d6ff3158"
    expected = LegacyOperatingState._type if psm == "legacy-type" else OperatingState._type
    assert robot.state_type == expected
    _ready(robot)
    assert robot.is_homed()


@pytest.mark.parametrize("psm", ["on-change", "periodic"], indirect=True)
def test_a_fault_during_a_move_ends_its_wait_with_false(robot: Any) -> None:
    _ready(robot)
    handle = robot.move_cp(robot.measured_cp(max_age=1.0).position + np.array([0.03, 0.0, 0.0]))
    time.sleep(0.1)
    t0 = time.monotonic()
    _poke("fault")
    assert handle.wait(5.0) is False
    assert time.monotonic() - t0 < 1.0
    assert robot.operating_state().value == "FAULT" and not handle.is_busy()


@pytest.mark.long  # a console of its own, and two arms opened on it
@pytest.mark.parametrize("psm", ["late-hold"], indirect=True)
def test_a_retract_sent_right_after_a_hold_is_not_stopped_by_it(psm: str) -> None:
    """The safe stop's hold-then-retract against a console that gets each hold 0.15 s late
    (its own connection): with a hold settle longer than that the retract reaches its
    goal; without one the late hold stops the retract it had just started."""
    from palpate.robot.urls import open_robot

    for settle, expect in ((0.25, True), (0.0, False)):
        r = open_robot("dvrk://PSM1", connect_timeout=20.0, hold_settle=settle)
        try:
            _reset(r)
            _ready(r)
            start = r.measured_cp().position
            h = r.move_cp(start + [0.0, 0.0, 0.02])  # a move of 0.4 s, stopped by the hold
            time.sleep(0.1)
            r.hold()
            goal = r.measured_cp().position + [0.0, 0.0, 0.02]  # the retract (0.4 s), sent at once
            assert r.move_cp(goal).wait(10.0) is expect, f"hold_settle={settle}"
            assert not h.is_busy()
        finally:
            r.close()
        time.sleep(0.2)


@pytest.mark.parametrize("psm", ["rounding"], indirect=True)
def test_a_setpoint_rounded_near_the_goal_completes_the_move(robot: Any) -> None:
    """A real arm's setpoint ends a few micrometres off the goal: within ``goal_tolerance``
    (default 10 um) the move completed; with a tolerance tighter than the rounding it did not."""
    _ready(robot)
    goal = robot.measured_cp(max_age=1.0).position + np.array([0.0, 5e-3, 0.0])
    assert robot.move_cp(goal).wait(10.0) is True
    strict = _connect(goal_tolerance=1e-6)
    try:
        assert strict.move_cp(goal + np.array([0.0, -5e-3, 0.0])).wait(10.0) is False
    finally:
        strict.close()


def test_adapter_connect_timeout_names_the_arm(psm: str) -> None:
    from palpate.errors import RobotTimeout
    from palpate.robot.dvrk import DVRKRobot

    with pytest.raises(RobotTimeout, match="PSM9"):
        DVRKRobot("PSM9", connect_timeout=0.5)


def test_goal_tolerance_is_validated(psm: str) -> None:
    from palpate.errors import ConfigError
    from palpate.robot.dvrk import DVRKRobot

    with pytest.raises(ConfigError, match="goal_tolerance"):
        DVRKRobot("PSM1", goal_tolerance=0.0)
