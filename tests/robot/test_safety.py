"""Safety limits: refused, never clamped; any fault is terminal and stops all motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import ConfigError, RobotError, RobotTimeout, SafetyError
from palpate.robot import Faults, SafetyLimits
from palpate.robot.routines import raster_points
from tests.reliability.measure import fault_class, record_safe_stop
from tests.robot.world import H, W, make_world, safe_stop_commands


def n_motion(world) -> int:  # type: ignore[no-untyped-def]
    return sum(1 for c in world.robot.commands if c.is_motion)


def assert_no_motion_after_fault(world, *, retract: bool = False) -> None:  # type: ignore[no-untyped-def]
    c = world.controller
    assert c.state == "fault"
    assert c.fault_time is not None
    # The safe stop: hold, then (probe-side faults only) one retract, and nothing after.
    assert safe_stop_commands(world.robot, c) == (["hold", "move_cp"] if retract else ["hold"])
    assert c.safe_stop is not None and (c.safe_stop.retract == "done") is retract
    after = world.robot.motion_commands_after(c.fault_time + 1e-12)
    assert after == [], f"motion commands after the fault: {after[:3]}"
    # No automatic re-enable or re-home either.
    assert not [x for x in world.robot.commands if x.t > c.fault_time and x.name in ("enable", "home")]
    with pytest.raises(RobotError, match="FAULT"):
        c.transit((W / 2, H / 2), 2e-3)


@pytest.mark.parametrize(
    "target, limit",
    [
        ((W + 1e-6, H / 2), "workspace"),
        ((W / 2, -1e-3), "workspace"),
        ((1.0, 1.0), "workspace"),
        ((math.nan, 0.0), "finite"),
        ((0.0, math.inf), "finite"),
        ((10.0, 10.0), "metres"),  # a plan in millimetres (R4)
    ],
)
@pytest.mark.hazard("R1", "R4")
def test_targets_outside_the_workspace_are_refused_before_any_command(target: tuple[float, float], limit: str, reliability) -> None:  # type: ignore[no-untyped-def]
    w = make_world()
    before = n_motion(w)
    with pytest.raises(SafetyError, match=limit):
        w.controller.transit(target, 2e-3)
    reliability.record("boundary_values", "refused_executed", int(n_motion(w) > before), of=1)
    assert n_motion(w) == before  # only the safe-stop hold() was sent
    assert_no_motion_after_fault(w)


@pytest.mark.hazard("R1")
def test_boundary_targets_are_accepted() -> None:
    w = make_world()
    _, _, x1, y1 = w.workspace.bounds
    w.controller.transit((0.0, 0.0), 2e-3)
    pts, tags = w.controller.slide_points([[x1, 0.0], [x1, y1]], spacing=1e-3, start=(0.0, 0.0))
    w.controller.slide(pts, depth=2e-3, speed=5e-3, tags=tags)
    assert w.controller.state == "ready"


@pytest.mark.hazard("R2")
def test_indentation_beyond_max_is_refused_at_limit_plus_epsilon() -> None:
    lim = SafetyLimits.thesis(max_indentation=6e-3)
    w = make_world(limits=lim)
    w.controller.check_targets((W / 2, H / 2), 6e-3)  # the limit itself is allowed
    before = n_motion(w)
    with pytest.raises(SafetyError, match="max_indentation"):
        w.controller.transit((W / 2, H / 2), 6e-3 + 1e-9)
    assert n_motion(w) == before


@pytest.mark.parametrize("speed", [0.0, -1e-3, math.nan, 21e-3 + 1e-9, 1.0])
@pytest.mark.hazard("R3")
def test_bad_speeds_are_refused(speed: float) -> None:
    w = make_world()
    w.controller.transit((1e-3, 1e-3), 2e-3)
    before = n_motion(w)
    with pytest.raises(SafetyError, match="speed"):
        w.controller.slide(np.array([[5e-3, 1e-3]]), depth=2e-3, speed=speed)
    assert n_motion(w) == before
    assert_no_motion_after_fault(w)


@pytest.mark.hazard("C2")
def test_limit_ceilings_and_no_implicit_defaults() -> None:
    with pytest.raises(ConfigError, match="hard stop"):
        SafetyLimits.thesis(max_indentation=12e-3)
    with pytest.raises(ConfigError, match="ceiling"):
        SafetyLimits.thesis(max_speed=25e-3)
    assert SafetyLimits.thesis(max_speed=25e-3, allow_over_ceiling=True).max_speed == 25e-3
    with pytest.raises(ConfigError, match="max_speed"):
        SafetyLimits.thesis(max_speed=math.nan)
    with pytest.raises(TypeError):
        SafetyLimits(max_indentation=8e-3)  # type: ignore[call-arg]


def _run_raster(w, samples: list) -> None:  # type: ignore[no-untyped-def]
    pts, _ = raster_points(w.controller, row_spacing=4e-3)
    w.controller.transit(pts[0], 3e-3)
    w.controller.slide(pts, depth=3e-3, speed=5e-3, sink=samples.append)


@pytest.mark.parametrize(
    "faults, error, match",
    [
        (Faults(fault_after=300, fault_message="tracking error (injected)"), RobotError, "FAULT"),
        (Faults(stale_after=0.0), RobotTimeout, "stale"),
        (Faults(invalid_after=0.0), RobotTimeout, "invalid"),
        (Faults(reject_after=200), RobotError, "dropped.*RCM"),
        (Faults(tracking_lag=2.0), RobotError, "tracking error"),
        (Faults(stuck_after=0.0), RobotError, "tracking error"),
    ],
    ids=["fault-mid-sweep", "stale", "invalid", "rejected", "lag", "stuck"],
)
@pytest.mark.hazard("R5", "R6", "R7", "R8")
def test_faults_mid_sweep_stop_everything_and_keep_the_samples(faults: Faults, error: type, match: str, reliability) -> None:  # type: ignore[no-untyped-def]
    w = make_world()
    w.robot.faults = Faults()
    samples: list = []
    pts, _ = raster_points(w.controller, row_spacing=4e-3)
    w.controller.transit(pts[0], 3e-3)
    t0 = w.robot.now()
    # Arm the fault relative to now.
    f = faults
    shift = {k: getattr(f, k) + t0 for k in ("stale_after", "invalid_after", "stuck_after") if getattr(f, k) is not None}
    counts = {k: getattr(f, k) + w.robot._n_motion for k in ("fault_after", "reject_after") if getattr(f, k) is not None}
    from dataclasses import replace

    w.robot.faults = replace(f, **shift, **counts, lag_after=t0 if f.tracking_lag else None)
    with pytest.raises(error, match=match):
        w.controller.slide(pts, depth=3e-3, speed=5e-3, sink=samples.append)
    record_safe_stop(reliability, fault_class(f), w.robot, w.controller, **_injected(w, f, t0))
    assert_no_motion_after_fault(w)
    assert w.controller.fault_reason
    # The samples passed to the sink before the fault are all there, in order.
    assert [s.seq for s in samples] == list(range(len(samples)))
    assert all(s.t <= w.controller.fault_time for s in samples)


def _injected(w, f: Faults, t0: float) -> dict[str, float]:  # type: ignore[no-untyped-def]
    """When a fault with a fixed detection deadline began, and that deadline: FAULT is
    seen at the next servo step, invalid data at the next read, stale data once older
    than state_timeout. Debounced faults (tracking, dropped commands) have none here."""
    period, timeout = w.controller.servo_period, w.controller.limits.state_timeout
    if f.fault_after is not None:
        accepted = [c for c in w.robot.commands if c.is_motion and c.accepted]
        return {"t_inject": accepted[w.robot.faults.fault_after - 1].t, "deadline": period}
    if f.invalid_after is not None:
        return {"t_inject": t0, "deadline": period}
    if f.stale_after is not None:
        return {"t_inject": t0, "deadline": timeout + period}
    return {}


@pytest.mark.hazard("R8")
@pytest.mark.parametrize("duration, trips", [(0.05, False), (0.5, True)])
def test_tracking_deviation_is_debounced(duration: float, trips: bool, reliability) -> None:  # type: ignore[no-untyped-def]
    """A 5 mm reading glitch shorter than the 0.1 s latency does not trip; a longer one does."""
    w = make_world()
    pts, _ = raster_points(w.controller, row_spacing=4e-3)
    w.controller.transit(pts[0], 3e-3)
    t0 = w.robot.now()
    w.robot.faults = Faults(glitch=(5e-3, 0.0, 0.0), glitch_after=t0 + 2.0, glitch_until=t0 + 2.0 + duration)
    if trips:
        with pytest.raises(RobotError, match="tracking error"):
            w.controller.slide(pts, depth=3e-3, speed=5e-3)
        record_safe_stop(reliability, "tracking", w.robot, w.controller)
        assert_no_motion_after_fault(w)
    else:
        out = w.controller.slide(pts, depth=3e-3, speed=5e-3)
        assert w.controller.state == "ready" and len(out) == len(pts)


@pytest.mark.hazard("R8")
def test_no_contact_is_a_fault(reliability) -> None:  # type: ignore[no-untyped-def]
    """Commanded deep into the tissue but no deflection: a bad registration (R8)."""
    w = make_world()
    w.controller.transit((5e-3, 5e-3), 7e-3)
    # Pretend the phantom was removed: the probe reads nothing any more.
    w.probe.plane = type(w.phantom).tilted((-0.01, -0.01, -0.2))
    pts, _ = w.controller.slide_points([[15e-3, 5e-3]], spacing=1e-3, start=(5e-3, 5e-3))
    with pytest.raises(RobotError, match="contact"):
        w.controller.slide(pts, depth=7e-3, speed=5e-3)
    record_safe_stop(reliability, "contact mismatch", w.robot, w.controller)
    assert_no_motion_after_fault(w, retract=True)  # a probe-side fault: hold, retract


@pytest.mark.hazard("L3")
def test_store_failure_stops_the_robot(reliability) -> None:  # type: ignore[no-untyped-def]
    w = make_world()
    w.controller.transit((1e-3, 1e-3), 3e-3)
    n = {"k": 0}

    def sink(s) -> None:  # type: ignore[no-untyped-def]
        n["k"] += 1
        if n["k"] == 5:
            raise OSError("database or disk is full")

    pts, _ = w.controller.slide_points([[15e-3, 1e-3]], spacing=1e-3, start=(1e-3, 1e-3))
    with pytest.raises(OSError):
        w.controller.slide(pts, depth=3e-3, speed=5e-3, sink=sink)
    record_safe_stop(reliability, "disk full", w.robot, w.controller)
    assert_no_motion_after_fault(w)
    assert "store" in w.controller.fault_reason


def test_registration_recovers_the_phantom_plane() -> None:
    w = make_world()
    n_true, n_reg = w.phantom.normal, w.registration.plane.normal
    angle = math.degrees(math.acos(min(1.0, float(n_true @ n_reg))))
    assert angle < 0.5
    # The registered origin lies on the phantom surface within the positioning error.
    _, d = w.phantom.to_tissue(w.registration.plane.origin)
    assert abs(d[0]) < 2e-3
    assert w.registration.width == pytest.approx(W, abs=1e-6)
    assert w.registration.height == pytest.approx(H, abs=1e-6)
