"""The probe's filter lag: the filter's own, measured from opposite passes, corrected."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import CalibrationError, ConfigError, DataError
from palpate.geometry import Shape, Workspace
from palpate.probe.calibration import Calibration
from palpate.probe.lag import (
    FILTER_LAG_S,
    edge_positions,
    filter_lag,
    pass_lag,
    place_at_filter_centre,
    shift_back,
)
from palpate.probe.sensor import TissueProbe
from palpate.robot import PalpationController, SafetyLimits, SimulatedRobot
from palpate.robot.routines import register_tissue_plane
from palpate.tissue import SigmoidTissue
from palpate.tissue.plane import TissuePlane


def test_the_filters_lag_is_the_age_of_its_windows_centre() -> None:
    assert filter_lag(50, 300.0) == pytest.approx(49 / 600)
    assert FILTER_LAG_S == pytest.approx(0.0817, abs=1e-4)
    assert filter_lag(1, 300.0) == 0.0
    with pytest.raises(ConfigError, match="window"):
        filter_lag(0)
    with pytest.raises(ConfigError, match="rate"):
        filter_lag(50, -1.0)


def test_positions_move_back_along_the_path_by_speed_times_lag() -> None:
    t = np.arange(0.0, 4.0, 0.2)
    speed = 5e-3
    # An L-shaped slide: along x for 2 s, then along y.
    pos = np.where(t[:, None] < 2.0, np.column_stack([speed * t, 0 * t]), np.column_stack([0.01 + 0 * t, speed * (t - 2.0)]))
    out = place_at_filter_centre(t, pos, 0.1)
    step = np.linalg.norm(pos - out, axis=1)
    assert np.allclose(step[1:9], speed * 0.1)  # on the first leg, half a sample back
    assert np.allclose(out[0], [-speed * 0.1, 0.0])  # extrapolated before the first sample
    assert np.allclose(place_at_filter_centre(t, pos, 0.0), pos)
    assert np.allclose(shift_back(pos[:10], 1.0)[1:], pos[:9])
    with pytest.raises(ConfigError):
        place_at_filter_centre(t, pos, -0.1)
    with pytest.raises(DataError):
        place_at_filter_centre(t[::-1], pos, 0.1)


def _profile(x: np.ndarray) -> np.ndarray:
    """A 12 mm stiff inclusion with soft 0.5 mm edges, and a tilt across it."""
    return 1.0 / (1 + np.exp(-(x - 4e-3) / 0.5e-3)) - 1.0 / (1 + np.exp(-(x - 16e-3) / 0.5e-3)) + 5.0 * x


@pytest.mark.parametrize("d", [0.2e-3, 0.41e-3, 1.0e-3])
def test_the_lag_between_opposite_passes_is_recovered(d: float) -> None:
    rng = np.random.default_rng(0)
    x = np.arange(0.0, 20e-3, 0.2e-3)
    fwd = _profile(x - d) + rng.normal(0, 0.01, x.size)  # readings sit d further along +x
    bwd_x = x[::-1]
    bwd = _profile(bwd_x + d) + rng.normal(0, 0.01, x.size) + 0.3  # and along -x, with an offset
    lag = pass_lag(x, fwd, bwd_x, bwd, max_lag_m=2e-3)
    assert lag.distance_m == pytest.approx(d, abs=0.03e-3)
    assert lag.edge_distance_m == pytest.approx(d, abs=0.05e-3)
    assert lag.edges_before == pytest.approx(2 * d, abs=0.1e-3)
    assert lag.edges_after < 0.1e-3
    assert lag.seconds(5e-3) == pytest.approx(d / 5e-3, rel=0.1)
    rise, fall = edge_positions(x, _profile(x))
    assert rise == pytest.approx(4e-3, abs=0.05e-3) and fall == pytest.approx(16e-3, abs=0.05e-3)


def test_a_trailing_tail_pulls_the_whole_profile_correlation_away_from_the_edges() -> None:
    """Each pass lags by ``d`` and, on top, half the reading relaxes slowly (over 3 mm)
    behind every change, along the direction of travel, as drag would leave it: one
    shift still brings both edges together (and it is more than ``d``: the tail delays
    the edges too), the cross-correlation of the whole profile over-estimates that
    shift by aligning the tails, and restricted to the edges' neighbourhood it agrees
    with the edges."""
    d = 0.4e-3
    x = np.arange(0.0, 20e-3, 0.05e-3)

    def tailed(v: np.ndarray) -> np.ndarray:
        out, a = np.empty_like(v), 0.05e-3 / 3e-3
        out[0] = v[0]
        for i in range(1, len(v)):
            out[i] = out[i - 1] + a * (v[i] - out[i - 1])
        return 0.5 * v + 0.5 * out

    bwd_x = x[::-1]
    fwd, bwd = tailed(_profile(x - d)), tailed(_profile(bwd_x + d))
    whole = pass_lag(x, fwd, bwd_x, bwd, max_lag_m=3e-3)
    near = pass_lag(x, fwd, bwd_x, bwd, max_lag_m=3e-3, edge_window_m=0.5e-3)
    assert whole.edge_distance_m > d + 0.1e-3
    assert whole.edges_after_edge < 0.05e-3
    assert whole.distance_m > whole.edge_distance_m + 0.1e-3
    assert near.distance_m == pytest.approx(whole.edge_distance_m, abs=0.03e-3)
    with pytest.raises(ConfigError, match="edge_window_m"):
        pass_lag(x, fwd, bwd_x, bwd, edge_window_m=0.0)


def test_passes_in_the_same_direction_are_refused() -> None:
    x = np.arange(0.0, 20e-3, 0.2e-3)
    with pytest.raises(DataError, match="same direction"):
        pass_lag(x, _profile(x), x, _profile(x))


class _Servo:
    """The robot side of :class:`TissueProbe` as the controller drives it: every 10 ms
    the clock advances, the probe is polled (the tip still where the last step put it),
    then the tip steps on (``servo``), at ``speed`` m/s along x, 1 mm deep in a flat
    phantom."""

    def __init__(self, speed: float, x0: float, y: float) -> None:
        self.t, self.x, self.speed, self.y = 0.0, x0, speed, y

    def now(self) -> float:
        return self.t

    def true_position(self) -> np.ndarray:
        return np.array([self.x, self.y, -1e-3])

    def servo(self, dt: float) -> None:
        self.x += self.speed * dt


def test_the_simulated_filter_delays_a_reading_by_the_filters_lag() -> None:
    """Polled before every 10 ms servo step while the tip slides over an edge, the
    filtered reading crosses the edge's midpoint ``filter_lag`` seconds after the tip."""
    ws = Workspace(0.03, 0.01, (0.0, 0.0), 30, 10)
    shape = Shape.from_wkt("POLYGON ((0.015 0, 0.03 0, 0.03 0.01, 0.015 0.01, 0.015 0))")
    tissue = SigmoidTissue(shape, ws, noise=0.0)
    x0 = 0.005
    tip = _Servo(5e-3, x0, 0.005)
    plane = TissuePlane.tilted((0.0, 0.0, 0.0), tilt_deg=0.0, yaw_deg=0.0)
    probe = TissueProbe(tip, plane, tissue, deflection_noise=0.0, filter_window=50)
    times, values = [], []
    for k in range(1, 400):
        tip.t = k * 0.01
        probe.poll()
        tip.servo(0.01)
        if k % 5 == 0:
            times.append(tip.t)
            values.append(probe.read(key=k).value)
    v = np.array(values)
    mid = (tissue.y_min + tissue.y_max) / 2
    i = int(np.argmax(v > mid))
    t_cross = times[i - 1] + (mid - v[i - 1]) / (v[i] - v[i - 1]) * (times[i] - times[i - 1])
    t_edge = (0.015 - x0) / 5e-3  # the tip is at x0 + speed * t once the step at t is done
    assert t_cross - t_edge == pytest.approx(FILTER_LAG_S, rel=0.05)
    assert TissueProbe(tip, plane, tissue, deflection_noise=0.0).read(key=0).value > tissue.y_max - 1e-3  # no filter: now


@pytest.mark.long
def test_the_simulated_probes_lag_is_measured_within_10_percent() -> None:
    """The simulated PALP (50-sample average at 300 Hz) slid both ways over an inclusion:
    the lag measured from the two passes is the filter's, and the correction puts both
    passes' edges on the inclusion's."""
    W = H = 0.03
    phantom = TissuePlane.tilted((-0.015, -0.015, -0.1), tilt_deg=3.0, yaw_deg=10.0)
    ws = Workspace(W, H, (0.0, 0.0), 30, 30)
    radius = 5e-3
    shape = Shape.disk((W / 2, H / 2), area=math.pi * radius**2)
    robot = SimulatedRobot(seed=0, position_error=0.0)
    probe = TissueProbe(robot, phantom, SigmoidTissue(shape, ws, noise=0.02), seed=0, filter_window=50)
    assert robot.enable() and robot.home()
    corners = phantom.to_robot(np.array([(0, 0), (W, 0), (W, H), (0, H)]), 0.0)
    reg = register_tissue_plane(robot, probe, corners, approach=phantom.normal)
    ctrl = PalpationController(robot, probe, reg.plane, reg.workspace(nx=30, ny=30), SafetyLimits.thesis())
    speed = 5e-3
    xs = np.arange(6e-3, W - 6e-3, 0.25e-3)
    line = np.column_stack([xs, np.full_like(xs, H / 2)])
    ctrl.transit(line[0], 4e-3)
    fw = ctrl.slide(line, depth=4e-3, speed=speed)
    bw = ctrl.slide(line[::-1], depth=4e-3, speed=speed, first_seq=len(fw))
    fu, fv, ft = np.array([s.uv for s in fw]), np.array([s.value for s in fw]), np.array([s.t for s in fw])
    bu, bv, bt = np.array([s.uv for s in bw]), np.array([s.value for s in bw]), np.array([s.t for s in bw])
    lag = pass_lag(fu[:, 0], fv, bu[:, 0], bv)
    assert lag.seconds(speed) == pytest.approx(FILTER_LAG_S, rel=0.10)
    assert lag.edges_before > 1.5 * speed * FILTER_LAG_S  # uncorrected, the passes disagree by about twice the lag
    truth = (W / 2 - radius, W / 2 + radius)
    for t, u, v in ((ft, fu, fv), (bt, bu, bv)):
        edges = edge_positions(place_at_filter_centre(t, u, FILTER_LAG_S)[:, 0], v)
        assert np.allclose(edges, truth, atol=0.2e-3)


def test_a_calibration_keeps_the_probes_lag(tmp_path) -> None:  # noqa: ANN001
    cal = Calibration((1e-3, 1e-3), lag_s=FILTER_LAG_S)
    p = tmp_path / "cal.json"
    cal.save(p)
    assert Calibration.load(p).lag_s == pytest.approx(FILTER_LAG_S)
    assert math.isnan(Calibration.nominal().lag_s)
    d = cal.to_dict()
    del d["lag_s"]  # files written before the field read as "not measured"
    assert math.isnan(Calibration.from_dict(d).lag_s)
    with pytest.raises(CalibrationError, match="lag_s"):
        Calibration((1e-3, 1e-3), lag_s=-0.1)
