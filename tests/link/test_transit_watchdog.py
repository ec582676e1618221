"""P4 during transits, and probe-side faults mid-slide: the probe is watched while a
``move_cp`` transit runs, and a probe-side fault ends in hold, retract, nothing after.

The probe is the in-process ``sim://`` PALP (:class:`palpate.probe.simulated.SimulatedProbe`
with ``realtime=False`` and ``block=3``: every poll returns 3 samples, 10 ms of the 300 Hz
stream, the same as the controller's 10 ms watch period, so device time and the simulated
robot's clock advance together) behind :class:`~palpate.probe.sensor.PalpSensor`; the
robot is :class:`~palpate.robot.SimulatedRobot`. Times are simulated seconds.
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ProbeLost
from palpate.probe.sensor import PalpSensor
from palpate.probe.simulated import SimulatedPalp, SimulatedProbe
from palpate.robot import PalpationController, SafetyLimits
from tests.robot.world import H, W, World, make_world, safe_stop_commands

DEPTH = 4e-3
PROBE_SILENCE = 0.1  # s, the documented deadline (probe_silence_ms = 100)
START, GOAL = (2e-3, 2e-3), (W - 2e-3, H - 2e-3)


def _device(deflection=lambda t: np.full_like(np.asarray(t, dtype=float), 1e-3)) -> SimulatedPalp:  # type: ignore[no-untyped-def]
    return SimulatedPalp(deflection, rng=7)


def _controller(w: World, probe: SimulatedProbe) -> tuple[PalpationController, PalpSensor]:
    sensor = PalpSensor(probe, clock=w.robot.now, silence_timeout_s=PROBE_SILENCE)
    return PalpationController(w.robot, sensor, w.registration.plane, w.workspace, SafetyLimits.thesis()), sensor


def _transit_phases() -> tuple[float, list[float]]:
    """A dry run of the transit START -> GOAL: its start time and the times its three
    moves (lift, traverse at the safe height, descent) begin, plus its end."""
    w = make_world()
    with SimulatedProbe(_device(), realtime=False, block=3) as probe:
        ctrl, _ = _controller(w, probe)
        ctrl.transit(START, DEPTH)
        n0 = len(w.robot.commands)
        t0 = w.robot.now()
        ctrl.transit(GOAL, DEPTH)
    moves = [c.t for c in w.robot.commands[n0:] if c.name == "move_cp"]
    assert len(moves) == 3
    return t0, [*moves, w.robot.now()]


@pytest.mark.parametrize("phase, retract", [(0, "done"), (1, "not_needed"), (2, "done")], ids=["lift", "traverse", "descent"])
def test_probe_lost_mid_transit_stops_within_the_deadline(phase: int, retract: str) -> None:
    t0, marks = _transit_phases()
    t_loss = 0.5 * (marks[phase] + marks[phase + 1])  # the middle of that move
    w = make_world()
    with SimulatedProbe(_device(), realtime=False, block=3) as probe:
        ctrl, sensor = _controller(w, probe)
        ctrl.transit(START, DEPTH)
        assert w.robot.now() == pytest.approx(t0)
        probe.fail_after = ("disconnect", probe.device.index + 3 * round((t_loss - t0) / ctrl.servo_period))
        with pytest.raises(ProbeLost, match="probe_lost: ProbeError: simulated probe disconnected"):
            ctrl.transit(GOAL, DEPTH)
    assert ctrl.fault_time is not None and sensor.last_sample_clock_t is not None
    # Stopped in the move it was lost in, within one watch period of the last sample.
    assert marks[phase] < ctrl.fault_time < marks[phase + 1]
    assert abs(ctrl.fault_time - t_loss) <= 0.05
    assert 0 < ctrl.fault_time - sensor.last_sample_clock_t <= ctrl.servo_period + 1e-9 <= PROBE_SILENCE
    stop = ctrl.safe_stop
    assert stop is not None and stop.kind == "probe" and stop.retract == retract, stop
    assert safe_stop_commands(w.robot, ctrl) == (["hold", "move_cp"] if retract == "done" else ["hold"])
    assert stop.height == pytest.approx(ctrl.limits.safe_height, abs=ctrl.limits.goal_tolerance)


def test_without_the_watch_a_transit_runs_blind() -> None:
    """The control: the same loss with the old one-shot wait is seen only after the move."""
    t0, marks = _transit_phases()
    w = make_world()
    with SimulatedProbe(_device(), realtime=False, block=3) as probe:
        ctrl, sensor = _controller(w, probe)
        ctrl.transit(START, DEPTH)
        ctrl._poll = None  # what the controller did before: no watch during move_cp
        probe.fail_after = ("disconnect", probe.device.index + 3 * 20)
        ctrl.transit(GOAL, DEPTH)  # completes: nobody looked at the probe
    assert w.robot.now() == pytest.approx(marks[-1])
    assert sensor.last_sample_clock_t is not None and w.robot.now() - sensor.last_sample_clock_t > 10 * PROBE_SILENCE


def test_hard_stop_mid_slide_holds_and_retracts_within_one_control_period() -> None:
    """The tip driven to its 12 mm hard stop (H1, R2): SATURATED -> hold, retract."""
    t_hit = 2.5  # s of device time: the tip ramps from 1 mm to 12.5 mm at 20 mm/s from here

    def deflection(t):  # type: ignore[no-untyped-def]
        t = np.asarray(t, dtype=float)
        return np.clip(1e-3 + 20e-3 * (t - t_hit), 1e-3, 12.5e-3)

    w = make_world()
    with SimulatedProbe(_device(deflection), realtime=False, block=3) as probe:
        ctrl, sensor = _controller(w, probe)
        ctrl.transit(START, DEPTH)
        pts, _ = ctrl.slide_points([(W - 2e-3, 2e-3)], spacing=0.5e-3, start=START)
        got: list = []
        with pytest.raises(ProbeLost, match="probe_fault: .*SATURATED"):
            ctrl.slide(pts, depth=DEPTH, speed=5e-3, sink=got.append)
    assert got and ctrl.fault_time is not None and sensor.last_sample_clock_t is not None
    # The poll that saw the first saturated sample is the one that stopped the arm.
    assert ctrl.fault_time == sensor.last_sample_clock_t
    assert safe_stop_commands(w.robot, ctrl) == ["hold", "move_cp"]
    stop = ctrl.safe_stop
    assert stop is not None and stop.retract == "done" and "probe_fault" in stop.reason
    assert stop.height == pytest.approx(ctrl.limits.safe_height, abs=ctrl.limits.goal_tolerance)
