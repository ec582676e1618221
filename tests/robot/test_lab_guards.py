"""The guards a run on a real arm adds: F_max on every reading and every streamed sample,
the plane registration through the controller and its safe stop, the operator's stop
inside a long transit."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError, ProbeError, RobotError
from palpate.geometry import Shape, Workspace
from palpate.probe.sensor import PalpSensor, TissueProbe
from palpate.robot import PalpationController, SafetyLimits, SimulatedRobot
from palpate.robot.routines import register_tissue_plane
from palpate.robot.safety import max_contact_force
from palpate.tissue import SigmoidTissue
from palpate.tissue.plane import TissuePlane
from tests.robot.world import H, W, make_world, safe_stop_commands


def test_f_max_is_the_spring_at_its_largest_usable_deflection() -> None:
    assert max_contact_force() == pytest.approx(80.0 * 11e-3)
    assert max_contact_force(100.0, 5e-3) == pytest.approx(0.5)
    with pytest.raises(ConfigError, match="spring_rate"):
        max_contact_force(-1.0)
    with pytest.raises(ConfigError, match="max_force"):
        SafetyLimits.thesis(max_force=0.0)
    assert "max_force" not in SafetyLimits.thesis().to_dict()  # runs recorded before it read back the same
    assert SafetyLimits(**SafetyLimits.thesis(max_force=0.3).to_dict()).max_force == 0.3


def test_over_force_in_a_slide_is_a_probe_fault_with_hold_and_retract() -> None:
    # The simulated probe deflects 0.5 x 4 mm = 2 mm at 4 mm: 0.16 N with the PALP's spring.
    w = make_world(limits=SafetyLimits.thesis(max_force=0.1))
    ctrl = w.controller
    taken: list[int] = []
    with pytest.raises(RobotError, match="probe_force: contact force 0.1[0-9]+ N above F_max 0.100 N"):
        ctrl.transit((W * 0.3, H * 0.5), 4e-3)
        ctrl.slide(np.array([[W * 0.4, H * 0.5], [W * 0.5, H * 0.5]]), depth=4e-3, speed=5e-3, sink=lambda s: taken.append(s.seq))
    assert taken == []  # the first reading over F_max is not a measurement
    assert ctrl.safe_stop is not None and ctrl.safe_stop.kind == "probe" and ctrl.safe_stop.retract == "done"
    assert safe_stop_commands(w.robot, ctrl) == ["hold", "move_cp"]


def test_a_force_under_f_max_changes_nothing() -> None:
    pts = np.column_stack([np.linspace(W * 0.2, W * 0.8, 8), np.full(8, H * 0.5)])
    out = []
    for lim in (SafetyLimits.thesis(), SafetyLimits.thesis(max_force=0.5)):
        w = make_world(limits=lim)
        w.controller.transit((W * 0.2, H * 0.5), 4e-3)
        out.append([s.value for s in w.controller.slide(pts, depth=4e-3, speed=5e-3)])
    assert out[0] == out[1]


def _bare(*, limits: SafetyLimits | None = None, stop: object = None) -> tuple[SimulatedRobot, TissueProbe, PalpationController, np.ndarray, TissuePlane]:
    phantom = TissuePlane.tilted((-0.01, -0.01, -0.1), tilt_deg=3.0, yaw_deg=10.0)
    ws = Workspace(W, H, (0.0, 0.0), 20, 20)
    tissue = SigmoidTissue(Shape.disk((W / 2, H / 2), area=0.5e-4), ws, noise=0.02)
    robot = SimulatedRobot(seed=0, position_error=1e-3)
    probe = TissueProbe(robot, phantom, tissue, seed=0)
    assert robot.enable() and robot.home()
    ctrl = PalpationController(robot, probe, phantom, ws, limits or SafetyLimits.thesis(), stop_request=stop)  # type: ignore[arg-type]
    corners = phantom.to_robot(np.array([(0, 0), (W, 0), (W, H), (0, H)]), 0.0)
    return robot, probe, ctrl, corners, phantom


def test_registration_through_the_controller_finds_the_same_plane() -> None:
    robot, probe, ctrl, corners, phantom = _bare()
    reg = register_tissue_plane(robot, probe, corners, approach=phantom.normal, controller=ctrl)
    robot2, probe2, _, _, _ = _bare()
    ref = register_tissue_plane(robot2, probe2, corners, approach=phantom.normal)
    np.testing.assert_allclose(reg.contacts, ref.contacts, atol=1e-9)
    assert ctrl.state == "ready"


def test_an_operator_stop_during_registration_is_the_safe_stop() -> None:
    calls = {"n": 0}

    def stop() -> str | None:
        calls["n"] += 1
        return "stop pressed" if calls["n"] > 40 else None

    robot, probe, ctrl, corners, phantom = _bare(stop=stop)
    with pytest.raises(RobotError, match="operator_stop: stop pressed"):
        register_tissue_plane(robot, probe, corners, approach=phantom.normal, controller=ctrl)
    assert ctrl.safe_stop is not None and ctrl.safe_stop.kind == "probe"
    assert ctrl.safe_stop.retract in ("done", "not_needed")
    assert robot.motion_commands_after(ctrl.safe_stop.t_end + 1e-12) == []


def test_no_contact_at_a_corner_is_a_probe_fault() -> None:
    robot, probe, ctrl, corners, phantom = _bare()
    high = corners + 30e-3 * phantom.normal  # the tissue is 30 mm lower than the corners say
    with pytest.raises(RobotError, match="no contact at corner 0"):
        register_tissue_plane(robot, probe, high, approach=phantom.normal, controller=ctrl)
    assert ctrl.state == "fault" and ctrl.safe_stop is not None and ctrl.safe_stop.kind == "probe"


def test_the_operator_stop_is_checked_inside_a_long_transit() -> None:
    w = make_world()
    ctrl, robot = w.controller, w.robot
    t_stop = robot.now() + 0.5
    ctrl.stop_request = lambda: "stop pressed" if robot.now() >= t_stop else None
    far = w.registration.plane.to_robot(np.array([[W * 0.9, H * 0.9]]), -10e-3)[0]
    here = robot.measured_cp().position
    assert np.linalg.norm(far - here) / robot.move_speed > 0.5  # a transit longer than the wait before the stop
    with pytest.raises(RobotError, match="operator_stop"):
        ctrl.move_to(far)
    assert ctrl.safe_stop is not None
    assert ctrl.safe_stop.t_hold - t_stop < 2 * ctrl.servo_period  # held within a servo period of the request


def test_palp_sensor_checks_f_max_on_every_streamed_sample() -> None:
    from palpate.probe.links import PtyPalp
    from palpate.probe.serial_probe import SerialProbe
    from palpate.probe.simulated import SimulatedPalp, reference_calibration

    # at rest for 0.3 s, then pressed at 10 mm/s to 3 mm (0.24 N with the PALP's 80 N/m spring)
    palp = PtyPalp(SimulatedPalp(lambda t: np.clip((np.asarray(t) - 0.3) * 10e-3, 0.0, 3e-3), rng=0), rate_hz=600)
    with palp:
        probe = SerialProbe(palp.port, calibration=reference_calibration())
        probe.open()
        try:
            with pytest.raises(ConfigError, match="max_force_n"):
                PalpSensor(probe, max_force_n=-1.0)
            sensor = PalpSensor(probe, max_force_n=0.2, fault_on_rate_alarm=False)
            with pytest.raises(ProbeError, match=r"probe_force: sample seq \d+ pushes 0\.2[0-9]+ N, above F_max 0\.200 N"):
                for _ in range(2000):
                    sensor.poll()
            assert sensor.samples_seen > 100
        finally:
            probe.close()
