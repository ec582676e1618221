"""Level rules on posterior snapshots; the data-driven plateau level: fit, fallback, and
behaviour in a session."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
import shapely
from scipy.special import expit

from palpate.errors import ConfigError
from palpate.geometry import Shape, thesis_workspace
from palpate.gp.model import GaussianProcess, GPHyperparameters
from palpate.gpas import LevelConfig, Session, SessionConfig
from palpate.gpas.boundary import evaluate, implicit_level, isolines, region
from palpate.gpas.levels import (
    ImplicitLevel,
    KnownLevel,
    LevelFallbackWarning,
    PlateauLevel,
    make_level_rule,
)
from palpate.gpas.plateau import DegenerateFit, fit_plateaus, signed_distance_to_level
from palpate.gpas.snapshot import Level, Posterior
from palpate.tissue import SigmoidTissue
from palpate.tissue.phantoms import thesis_horseshoe


def _synthetic(rng: np.random.Generator, n: int = 200, noise: float = 0.02):
    d = rng.uniform(-5e-3, 5e-3, n)
    y = 2.0 + 3.0 * expit(1000.0 * (d - 2e-4)) + rng.normal(0.0, noise, n)
    return d, y


def test_fit_recovers_known_plateaus() -> None:
    d, y = _synthetic(np.random.default_rng(1))
    fit = fit_plateaus(d, y)
    assert fit.low == pytest.approx(2.0, abs=0.02)
    assert fit.high == pytest.approx(5.0, abs=0.02)
    assert fit.level == pytest.approx(3.5, abs=0.01)
    assert fit.slope == pytest.approx(1000.0, rel=0.1)
    assert fit.offset == pytest.approx(2e-4, abs=5e-5)
    assert 0 < fit.level_std < 0.02
    assert fit.residual_std == pytest.approx(0.02, rel=0.3)


def test_fit_is_robust_to_outliers() -> None:
    rng = np.random.default_rng(2)
    d, y = _synthetic(rng)
    y[:8] += 4.0  # eight gross outliers (4 %)
    assert fit_plateaus(d, y).level == pytest.approx(3.5, abs=0.03)


@pytest.mark.parametrize(
    "case",
    ["one-sided", "constant", "few"],
)
def test_degenerate_fits_raise(case: str) -> None:
    rng = np.random.default_rng(3)
    d, y = _synthetic(rng)
    if case == "one-sided":
        d = np.abs(d)
    elif case == "constant":
        y = np.full_like(y, 1.5)
    else:
        d, y = d[:5], y[:5]
    with pytest.raises(DegenerateFit):
        fit_plateaus(d, y)


def test_signed_distance_to_level_on_a_disk() -> None:
    ws = thesis_workspace()
    disk = Shape.disk((0.025, 0.0125), radius=6e-3)
    mu = SigmoidTissue(disk, ws).truth(ws.grid)
    pts = np.array([[0.025, 0.0125], [0.025 + 8e-3, 0.0125], [0.025, 0.0125 + 5e-3]])
    d = signed_distance_to_level(pts, mu, ws, 0.5)
    np.testing.assert_allclose(d, [6e-3, -2e-3, 1e-3], atol=5e-5)
    assert not isolines(mu, ws, 0.5).is_empty
    assert isolines(mu, ws, 2.0).is_empty


@pytest.mark.parametrize("seed", range(3))
def test_signed_distance_of_grid_points_takes_the_side_of_the_region(seed: int) -> None:
    # grid points read their side from the grid; off-grid points from the region's polygons
    ws = thesis_workspace()
    rng = np.random.default_rng(seed)
    g = np.asarray(ws.grid)
    f = rng.uniform(150, 600, (4, 2))
    mu = sum(np.sin(g @ fk + rng.uniform(0, 6)) for fk in f) + rng.normal(0, 0.05, len(g))
    idx = rng.choice(len(g), 400, replace=False)
    for level in np.quantile(mu, [0.3, 0.6, 0.9]):
        d = signed_distance_to_level(g[idx], mu, ws, float(level))
        reg = region(mu, ws, float(level))
        inside = shapely.contains_xy(reg, g[idx, 0], g[idx, 1])
        assert np.array_equal(d > 0, inside)
        assert np.array_equal(d > 0, mu[idx] > level)
        # the lines of the crossed cells' window are the whole grid's
        assert np.array_equal(np.abs(d), shapely.distance(isolines(mu, ws, float(level)), shapely.points(g[idx])))
        bump = np.exp(-np.sum((g - g[idx[0]]) ** 2, axis=1) / 4e-5)  # a window of the grid
        db = signed_distance_to_level(g[idx], bump, ws, 0.5)
        assert np.array_equal(np.abs(db), shapely.distance(isolines(bump, ws, 0.5), shapely.points(g[idx])))
        off = g[idx] + 1e-9  # not grid points: the polygons decide, with the same distances
        np.testing.assert_allclose(np.abs(signed_distance_to_level(off, mu, ws, float(level))), np.abs(d), atol=2e-9)


def test_plateau_level_removes_the_implicit_floor_on_a_perfect_horseshoe() -> None:
    ws = thesis_workspace()
    shoe = thesis_horseshoe(ws)
    tissue = SigmoidTissue(shoe, ws)
    mu = tissue.truth(ws.grid)
    rng = np.random.default_rng(4)
    X = ws.grid[rng.choice(len(ws.grid), 150, replace=False)]
    y = tissue.truth(X)
    level = PlateauLevel().compute(mu, ws, X, y)
    h = level.value
    h_imp = implicit_level(mu, 0.5)
    assert h == pytest.approx(0.5, abs=2e-3)
    assert h_imp < 0.49  # the floor: the arm never reaches the upper plateau
    err_plateau = evaluate(region(mu, ws, h), shoe, ws).error_percent
    err_implicit = evaluate(region(mu, ws, h_imp), shoe, ws).error_percent
    assert err_implicit > 0.15
    assert err_plateau < 0.03
    assert level.fit is not None and level.fallback is None and level.std == level.fit.level_std


def test_degenerate_fit_falls_back_to_implicit_with_a_warning() -> None:
    ws = thesis_workspace(nx=50, ny=50)
    rng = np.random.default_rng(5)
    X = ws.grid[rng.choice(len(ws.grid), 40, replace=False)]
    y = rng.normal(0.0, 0.01, 40)  # healthy tissue only: no step to fit
    mu = rng.normal(0.0, 0.01, len(ws.grid))
    with pytest.warns(LevelFallbackWarning):
        level = PlateauLevel().compute(mu, ws, X, y)
    assert level.value == pytest.approx(implicit_level(np.clip(mu, y.min(), y.max()), 0.5))
    assert level.fit is None and level.fallback


def test_a_ringing_mean_does_not_derail_the_clipped_start() -> None:
    """A smooth kernel's mean swings below every sample far from the data: the raw implicit
    level is then near 0, every sample is inside its contour and the fit is degenerate."""
    from palpate.tissue.phantoms import thesis_disk

    ws = thesis_workspace(nx=100, ny=50)
    disk = thesis_disk(ws)
    tissue = SigmoidTissue(disk, ws)
    mu = tissue.truth(ws.grid).copy()
    far = (ws.grid[:, 0] > 0.044) & (ws.grid[:, 1] < 0.006)  # a corner no sample reaches
    mu[far] = -1.2
    rng = np.random.default_rng(8)
    X = ws.grid[rng.choice(np.flatnonzero(~far), 120, replace=False)]
    y = tissue.truth(X)
    assert implicit_level(mu, 0.5) < 0.0  # the raw start would put every sample inside
    level = PlateauLevel().compute(mu, ws, X, y)
    assert level.fallback is None and level.value == pytest.approx(0.5, abs=5e-3)


def test_few_samples_fall_back_silently() -> None:
    ws = thesis_workspace(nx=40, ny=40)
    mu = np.linspace(0, 1, len(ws.grid))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        level = PlateauLevel().compute(mu, ws, ws.grid[:5], np.arange(5.0))
    assert level.value == pytest.approx(0.5) and level.fit is None and "min_samples" in level.fallback


def test_plateau_level_in_a_session() -> None:
    ws = thesis_workspace(nx=80, ny=80)
    shape = Shape.disk((0.025, 0.0125), radius=6e-3)
    tissue = SigmoidTissue(shape, ws, noise=0.01)
    cfg = SessionConfig(level=LevelConfig(rule="plateau"), iterations=8, seed=1)
    s = Session(ws, cfg)
    rng = np.random.default_rng(6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LevelFallbackWarning)
        while not s.done:
            plan = s.ask()
            s.tell(plan.points, tissue.measure(plan.points, rng))
    assert isinstance(s.level_rule, PlateauLevel)
    level = s.level_estimate()
    assert level.fit is not None and abs(level.value - 0.5) < 0.03
    assert s.level_rule(s.posterior()) is level  # cached by the posterior's version


def test_level_options_validate() -> None:
    with pytest.raises(ConfigError, match="alpha"):
        PlateauLevel(alpha=1.5)
    with pytest.raises(ConfigError, match="level.rule must be"):
        LevelConfig(rule="otsu")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="level.known"):
        LevelConfig(rule="known")
    assert isinstance(make_level_rule(LevelConfig()), ImplicitLevel)
    assert make_level_rule(LevelConfig(rule="known", known=0.4)) == KnownLevel(0.4)


def _posterior(mu: np.ndarray, ws, X: np.ndarray, y: np.ndarray, version: int = 1) -> Posterior:
    return Posterior(mean=mu, sigma=np.full(len(mu), 0.1), variance=np.full(len(mu), 0.01), X=X, y=y, values=y,
                     workspace=ws, version=version, hyper=GPHyperparameters())


def test_rules_read_a_hand_built_posterior_only() -> None:
    """A rule is a function of the snapshot: no session, no model behind it."""
    ws = thesis_workspace(nx=50, ny=50)
    disk = Shape.disk((0.025, 0.0125), radius=6e-3)
    tissue = SigmoidTissue(disk, ws)
    mu = tissue.truth(ws.grid)
    X = ws.grid[np.random.default_rng(3).choice(len(ws.grid), 120, replace=False)]
    post = _posterior(mu, ws, X, tissue.truth(X))
    assert ImplicitLevel(0.5)(post) == Level(implicit_level(mu, 0.5))
    assert KnownLevel(0.42)(post) == Level(0.42)
    level = PlateauLevel()(post)
    assert abs(level.value - 0.5) < 0.01 and level.fit is not None and level.std is not None
    with pytest.raises(ConfigError, match="exact"):
        post.grid_covariance([0, 1])


def test_posterior_is_frozen() -> None:
    ws = thesis_workspace(nx=20, ny=20)
    mu = np.linspace(0.0, 1.0, len(ws.grid))
    X = ws.grid[:3]
    post = _posterior(mu, ws, X, np.array([0.0, 0.5, 1.0]))
    mu[:] = 7.0  # the snapshot holds its own copy
    assert post.mean[0] == 0.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        post.version = 2  # type: ignore[misc]
    for name in ("mean", "sigma", "variance", "X", "y", "values"):
        with pytest.raises(ValueError):
            getattr(post, name)[0] = 1.0
    with pytest.raises(Exception, match="shape"):
        _posterior(mu[:-1], ws, X, np.zeros(3))


def test_session_posterior_is_a_snapshot_of_its_state() -> None:
    ws = thesis_workspace(nx=40, ny=40)
    s = Session(ws, SessionConfig(seed=2, iterations=2))
    tissue = SigmoidTissue(Shape.disk((0.025, 0.0125), radius=6e-3), ws, noise=0.01)
    rng = np.random.default_rng(0)
    plan = s.ask()
    s.tell(plan.points, tissue.measure(plan.points, rng))
    before = s.posterior()
    assert before is s.posterior() and before.version == s.gp.version and before.n == 5
    np.testing.assert_array_equal(before.grid_covariance([0, 1]), s.gp.grid_covariance([0, 1]))
    plan = s.ask()
    s.tell(plan.points, tissue.measure(plan.points, rng))
    after = s.posterior()
    assert after.n == 15 and before.n == 5 and after.version != before.version
    from palpate.gpas.snapshot import StalePosterior

    with pytest.raises(StalePosterior):
        before.grid_covariance([0, 1])


def _shallow_case(seed: int):
    """25 % noise, inside samples reaching only 1.5 mm: the inner plateau is weakly observed."""
    rng = np.random.default_rng(seed)
    d = np.concatenate([rng.uniform(-6e-3, 0.0, 60), rng.uniform(0.0, 1.5e-3, 25)])
    y = expit(3000.0 * d) + rng.normal(0.0, 0.25, len(d))
    return d, y


def test_saturated_refit_repairs_an_extrapolated_inner_plateau() -> None:
    d, y = _shallow_case(17)
    plain = fit_plateaus(d, y)
    assert plain.level > 0.9 and plain.level_std > 0.05 * (plain.high - plain.low)  # the unstable fit
    fit = PlateauLevel(saturate_above=0.05, saturate_residual_tol=None)._fit(d, y)
    assert abs(fit.level - 0.5) < 0.1
    assert fit.level_std < plain.level_std
    assert fit.slope >= 2.0 / np.quantile(d[d > 0], 0.75) * 0.999
    # A well-determined fit is left alone.
    d2, y2 = _shallow_case(1)
    assert PlateauLevel(saturate_above=0.05, saturate_residual_tol=None)._fit(d2, y2) == fit_plateaus(d2, y2)
    # Off: the plain fit.
    assert PlateauLevel(saturate_above=None)._fit(d, y) == plain


def test_saturated_refit_reduces_level_error_over_seeds() -> None:
    err_plain, err_sat = [], []
    for s in range(20):
        d, y = _shallow_case(s)
        err_plain.append(abs(fit_plateaus(d, y).level - 0.5))
        err_sat.append(abs(PlateauLevel(saturate_above=0.05, saturate_residual_tol=None)._fit(d, y).level - 0.5))
    assert np.mean(err_sat) < np.mean(err_plain)
    assert max(err_sat) < 0.2


def test_plateau_options_validate() -> None:
    with pytest.raises(ConfigError, match="saturate_above"):
        PlateauLevel(saturate_above=-1.0)
    with pytest.raises(ConfigError, match="saturate_quantile"):
        PlateauLevel(saturate_quantile=1.0)
    rule = make_level_rule(LevelConfig(rule="plateau"))
    assert isinstance(rule, PlateauLevel) and rule.saturate_above == 0.05
    with pytest.raises(DegenerateFit, match="lower bound"):
        d, y = _shallow_case(0)
        fit_plateaus(d, 0.001 * d + np.random.default_rng(0).normal(0, 1e-6, len(d)), slope_bounds=(100.0, 200.0))


def test_saturated_refit_must_fit_as_well_with_a_residual_tolerance() -> None:
    with pytest.raises(ConfigError, match="saturate_residual_tol"):
        PlateauLevel(saturate_residual_tol=-0.1)
    for s in range(20):
        d, y = _shallow_case(s)
        plain = fit_plateaus(d, y)
        fit = PlateauLevel(saturate_above=0.05, saturate_residual_tol=0.05)._fit(d, y)
        assert fit == plain or fit.residual_std <= 1.05 * plain.residual_std
    rule = make_level_rule(LevelConfig(rule="plateau"))
    assert isinstance(rule, PlateauLevel) and rule.saturate_residual_tol == 0.05


@pytest.mark.parametrize("noise", [0.01, 0.1])
def test_warm_started_rounds_end_at_the_cold_fits_level(noise: float) -> None:
    ws = thesis_workspace()
    shoe = thesis_horseshoe(ws)
    tissue = SigmoidTissue(shoe, ws)
    rng = np.random.default_rng(5)
    X = ws.grid[rng.choice(len(ws.grid), 120, replace=False)]
    y = tissue.truth(X) + rng.normal(0, noise, len(X))
    gp = GaussianProcess(GPHyperparameters(lengthscale=3.5e-3, kernel="se"), grid=ws.grid, bounds=ws.bounds,
                         mean="zero").fit(X, y)
    mu = gp.grid_mean
    warm = PlateauLevel(warm_start=True).compute(mu, ws, X, y)
    cold = PlateauLevel(warm_start=False).compute(mu, ws, X, y)
    assert warm.fallback is None and cold.fallback is None
    assert warm.value == pytest.approx(cold.value, abs=1e-6 * float(np.ptp(y)))
    assert warm.std == pytest.approx(cold.std, rel=1e-3)
