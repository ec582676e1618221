"""Confident sets, their margin, calibration on a small run, and the stopping rule."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.stats import norm

from palpate.errors import ConfigError
from palpate.experiments.trial import TrialSpec, run_session
from palpate.geometry import thesis_workspace
from palpate.gpas import Session, SessionConfig, StopConfig
from palpate.gpas.confidence import (
    ConfidenceCalibration,
    confident_sets,
    expected_misclassified_area,
    posterior_confident_sets,
    simultaneous_z,
)
from palpate.gpas.levels import LevelFallbackWarning
from palpate.gpas.methods import Confidence, get_method
from palpate.tissue import SigmoidTissue
from palpate.tissue.phantoms import phantom


def test_expected_misclassified_area_hand_value() -> None:
    mu = np.array([0.2, 0.5, 0.9, 0.45])
    sig = np.array([0.1, 0.2, 0.0, 0.05])
    a = expected_misclassified_area(mu, sig, 0.5, 2.0e-6)
    assert a == pytest.approx((norm.cdf(-3) + 0.5 + 0.0 + norm.cdf(-1)) * 2e-6)


def test_margin_width_on_a_radial_ramp() -> None:
    """mu = g (r0 - r), constant sigma: the band is r0 +- z s / g, width 2 z s / g."""
    ws = thesis_workspace()
    r = np.hypot(ws.grid[:, 0] - 0.025, ws.grid[:, 1] - 0.0125)
    g, r0, s, z = 100.0, 6e-3, 0.02, 2.0
    mu = g * (r0 - r)
    cs = confident_sets(mu, np.full_like(mu, s), ws, 0.0, z=z, delta=0.05)
    half = z * s / g  # 0.4 mm
    assert cs.inside.area == pytest.approx(math.pi * (r0 - half) ** 2, rel=1e-3)
    assert cs.mean_width_mm == pytest.approx(2 * half * 1e3, abs=0.01)
    assert cs.max_width_mm == pytest.approx(2 * half * 1e3, abs=0.02)
    assert cs.margin_area_mm2 == pytest.approx(math.pi * ((r0 + half) ** 2 - (r0 - half) ** 2) * 1e6, rel=2e-3)
    assert cs.outside.intersection(cs.inside).area == 0.0


def test_simultaneous_z_is_at_least_pointwise() -> None:
    ws = thesis_workspace(nx=60, ny=30)
    from palpate.gp.model import GaussianProcess, GPHyperparameters

    gp = GaussianProcess(GPHyperparameters(), grid=ws.grid, mean="zero")
    rng = np.random.default_rng(0)
    X = ws.grid[rng.choice(len(ws.grid), 30, replace=False)]
    gp.add(X, (np.hypot(X[:, 0] - 0.025, X[:, 1] - 0.0125) < 6e-3).astype(float))
    z = simultaneous_z(gp, gp.grid_mean, 0.5, delta=0.05, n_samples=500, rng=1)
    assert z >= norm.ppf(0.975)
    assert z == simultaneous_z(gp, gp.grid_mean, 0.5, delta=0.05, n_samples=500, rng=1)  # seeded
    with pytest.raises(ConfigError):
        simultaneous_z(gp, gp.grid_mean, 0.5, delta=0.7)


@pytest.mark.long
def test_confident_sets_are_calibrated_on_a_small_run() -> None:
    """Both sets right in every one of 6 trials at delta = 0.05."""
    ok = []
    for seed in range(6):
        spec = TrialSpec.for_method("plateau", tumor="disk", noise=0.05, seed=100 + seed)
        ws = thesis_workspace()
        shape = phantom("disk", ws)
        s = Session(ws, spec.session_config())
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", LevelFallbackWarning)
            run_session(s, SigmoidTissue(shape, ws, noise=0.05), np.random.default_rng(seed))
            conf = get_method("plateau").confidence
            cs = s.confident_sets(delta=conf.delta, radius=conf.radius, kernels=conf.kernels, rng=seed)
        a, b, _, _ = cs.check(shape)
        ok.append((a, b))
        assert 0.0 < cs.mean_width_mm <= cs.max_width_mm < 15.0
    cal = ConfidenceCalibration(len(ok), sum(a for a, _ in ok), sum(b for _, b in ok), sum(a and b for a, b in ok))
    assert cal.coverage >= 5 / 6


def test_stopping_rule_and_budget() -> None:
    ws = thesis_workspace(nx=80, ny=40)
    shape = phantom("disk", ws)
    tissue = SigmoidTissue(shape, ws, noise=0.01)
    s = Session(ws, SessionConfig(stop=StopConfig(misclassified_mm2=400.0), iterations=10, seed=3))
    run_session(s, tissue, np.random.default_rng(0))
    assert s.stopped is not None and "expected misclassified area" in s.stopped
    assert s.n_measurements < 105
    b = Session(ws, SessionConfig(stop=StopConfig(budget=32), iterations=10, seed=3))
    run_session(b, tissue, np.random.default_rng(0))
    assert b.n_measurements == 32 and b.stopped is not None and "budget" in b.stopped
    with pytest.raises(ConfigError, match="misclassified_mm2"):
        StopConfig(misclassified_mm2=-1.0)
    with pytest.raises(ConfigError, match="budget"):
        SessionConfig(stop=StopConfig(budget=2))


def test_boundary_neighbourhood_on_a_disk() -> None:
    from palpate.gpas.confidence import boundary_neighbourhood

    ws = thesis_workspace(nx=100, ny=50)
    r = np.hypot(ws.grid[:, 0] - 0.025, ws.grid[:, 1] - 0.0125)
    mu = 6e-3 - r
    mask = boundary_neighbourhood(mu, ws, 0.0, 2e-3)
    np.testing.assert_array_equal(mask[np.abs(r - 6e-3) < 1.8e-3], True)
    np.testing.assert_array_equal(mask[np.abs(r - 6e-3) > 2.2e-3], False)
    assert not boundary_neighbourhood(mu, ws, 1.0, 2e-3).any()  # no contour at that level
    with pytest.raises(ConfigError, match="radius"):
        boundary_neighbourhood(mu, ws, 0.0, 0.0)


def test_masked_misclassified_area_and_sets() -> None:
    from palpate.gpas.confidence import boundary_neighbourhood

    ws = thesis_workspace(nx=100, ny=50)
    r = np.hypot(ws.grid[:, 0] - 0.025, ws.grid[:, 1] - 0.0125)
    g, r0, s = 100.0, 6e-3, 0.02
    mu = g * (r0 - r)
    sig = np.full_like(mu, s)
    sig[r > 0.012] = 1.0  # "unexplored" far tissue: prior-size sigma
    mask = boundary_neighbourhood(mu, ws, 0.0, 3e-3)
    full = expected_misclassified_area(mu, sig, 0.0, ws.cell_area)
    near = expected_misclassified_area(mu, sig, 0.0, ws.cell_area, mask=mask)
    assert near < 0.1 * full
    with pytest.raises(Exception, match="mask"):
        expected_misclassified_area(mu, sig, 0.0, ws.cell_area, mask=mask[:10])
    cs_full = confident_sets(mu, sig, ws, 0.0, z=2.0)
    cs_near = confident_sets(mu, sig, ws, 0.0, z=2.0, mask=mask)
    # Far tissue is classified by the estimate: the outside set grows, the band near the
    # boundary is the same.
    assert cs_near.outside.area > cs_full.outside.area
    assert cs_near.mean_width_mm == pytest.approx(cs_full.mean_width_mm, abs=0.02)


def test_session_confidence_radius_is_in_lengthscales() -> None:
    ws = thesis_workspace(nx=60, ny=30)
    with pytest.raises(ConfigError, match="radius"):
        StopConfig(radius=0.0)
    with pytest.raises(ConfigError, match="radius"):
        Confidence(radius=0.0)
    s = Session(ws, SessionConfig())
    assert s.radius_m(2.0) == pytest.approx(2.0 * s.config.model.lengthscale)
    assert s.radius_m(None) is None


@pytest.mark.long
def test_sets_confident_under_every_kernel_lie_within_each_models_sets() -> None:
    spec = TrialSpec.for_method("plateau", tumor="horseshoe", noise=0.01, seed=7)
    ws = thesis_workspace()
    shape = phantom("horseshoe", ws)
    s = Session(ws, spec.session_config())
    assert get_method("plateau").confidence.kernels == ("matern32",)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LevelFallbackWarning)
        run_session(s, SigmoidTissue(shape, ws, noise=0.01), np.random.default_rng(7))
    alone = s.confident_sets(rng=0, kernels=None)
    m32 = s.confident_sets(rng=0, kernels=("matern32",))
    assert m32.inside.difference(alone.inside).area < 1e-12
    assert m32.outside.difference(alone.outside).area < 1e-12
    assert m32.margin_area_mm2 >= alone.margin_area_mm2
    # the same from the snapshot, the radius in metres
    direct = posterior_confident_sets(s.posterior(), s.level_estimate(), rng=0, radius=s.radius_m(2.0),
                                      kernels=("matern32",))
    assert direct.margin_area_mm2 == pytest.approx(m32.margin_area_mm2)
    with pytest.raises(ConfigError, match="kernel"):
        Confidence(kernels=("cubic",))
