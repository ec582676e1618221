"""P6 and P7 through the controller: the PALP probe reaching its hard stop, a stuck
sensor and an out-of-field (red range) magnet, each while sliding in contact on the
simulated robot, must end in a safe stop (FAULT: hold, one retract to the safe height,
nothing after)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from palpate.errors import ProbeLost
from palpate.probe.sensor import PalpSensor
from palpate.probe.simulated import PalpModel, SimulatedPalp, SimulatedProbe
from palpate.robot import PalpationController, SafetyLimits
from tests.reliability.measure import record_safe_stop
from tests.robot.test_safety import assert_no_motion_after_fault
from tests.robot.world import H, W, make_world

DEPTH, SPEED = 4e-3, 5e-3
T_FAULT = 2.0  # s of device time before the fault


def _slide(reliability, cls: str, device: SimulatedPalp, match: str, patch: Callable[[SimulatedProbe], None] | None = None) -> None:  # type: ignore[no-untyped-def]
    w = make_world()
    with SimulatedProbe(device, realtime=False, block=3) as probe:
        if patch is not None:
            patch(probe)
        sensor = PalpSensor(probe, clock=w.robot.now)
        ctrl = PalpationController(w.robot, sensor, w.registration.plane, w.workspace, SafetyLimits.thesis())
        ctrl.transit((2e-3, H / 2), DEPTH)
        pts, _ = ctrl.slide_points([(W - 2e-3, H / 2)], spacing=0.25e-3, start=(2e-3, H / 2))
        with pytest.raises(ProbeLost, match=match):
            ctrl.slide(pts, depth=DEPTH, speed=SPEED)
    record_safe_stop(reliability, cls, w.robot, ctrl, seed=7)
    w.controller = ctrl
    assert_no_motion_after_fault(w, retract=True)  # probe-side faults: hold, then one retract


def _press(t: np.ndarray, after: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    t = np.asarray(t, dtype=float)
    base = 1e-3 * np.clip(t / 0.3, 0.0, 1.0) + 20e-6 * np.sin(2 * np.pi * 1.7 * t)  # in contact, moving
    return np.where(t < T_FAULT, base, after(t))


@pytest.mark.hazard("P7", "R2")
def test_hard_stop_while_sliding_is_a_safe_stop(reliability) -> None:  # type: ignore[no-untyped-def]
    # From 2 s the tip is pushed in at 20 mm/s, through the 12 mm hard stop.
    dev = SimulatedPalp(lambda t: _press(t, lambda u: 1e-3 + 20e-3 * (u - T_FAULT)), rng=7)
    _slide(reliability, "hard stop", dev, "probe_fault")


@pytest.mark.hazard("P7")
def test_a_stuck_sensor_is_a_safe_stop(reliability) -> None:  # type: ignore[no-untyped-def]
    # No noise, and from 2 s the same deflection: the raw count freezes (a stuck sensor).
    dev = SimulatedPalp(lambda t: _press(t, lambda u: np.full_like(u, 1e-3)), model=PalpModel(noise_m=0.0), rng=7)
    _slide(reliability, "sensor stuck", dev, "STUCK")


@pytest.mark.hazard("P7")
def test_an_out_of_field_magnet_is_a_safe_stop(reliability) -> None:  # type: ignore[no-untyped-def]
    dev = SimulatedPalp(lambda t: _press(t, lambda u: np.full_like(u, 1e-3)), rng=7)
    start = int(T_FAULT * dev.model.rate_hz)

    def red(probe: SimulatedProbe) -> None:
        orig = probe._process

        def process(frames, host_t):  # type: ignore[no-untyped-def]
            # NSE5310 LIN alarm (red range) on every frame from 2 s on.
            return orig([f._replace(status=0x04) if f.seq >= start else f for f in frames], host_t)

        probe._process = process  # type: ignore[method-assign]

    _slide(reliability, "red field", dev, "invalid", patch=red)
