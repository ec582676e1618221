"""The coverage rule (no tumor above a stated size left unseen), unknown tissue in the
confident sets, the trend chosen by evidence, and the default method."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import ndtr
from shapely.geometry import box

from palpate.errors import ConfigError
from palpate.geometry import Workspace, thesis_workspace
from palpate.gp.model import GaussianProcess, GPHyperparameters
from palpate.gpas import Session
from palpate.gpas.config import CoverageConfig, SessionConfig, apply_overrides
from palpate.gpas.coverage import (
    clear_centres,
    footprint_half_cells,
    hidden_tumor_map,
    hidden_tumor_probability,
    region_summary,
    square_half_cells,
)
from palpate.gpas.evidence import TREND_MARGIN, trend_log_bayes_factor
from palpate.gpas.methods import DEFAULT_METHOD, METHODS, method_config
from palpate.gpas.snapshot import Level
from palpate.tissue import SigmoidTissue
from palpate.tissue.phantoms import phantom

SMALL = Workspace(0.05, 0.025, nx=100, ny=50)


def _gp(ws: Workspace, X: np.ndarray, y: np.ndarray) -> GaussianProcess:
    gp = GaussianProcess(GPHyperparameters(lengthscale=3.5e-3, signal_std=0.5, noise_std=0.01, kernel="se"),
                         grid=ws.grid, mean="zero", bounds=ws.bounds)
    gp.add(X, y)
    return gp


def test_square_inscribed_in_the_disk() -> None:
    kx, ky = square_half_cells(SMALL, 3e-3)
    dx, dy = SMALL.width / SMALL.nx, SMALL.height / SMALL.ny
    assert kx * dx <= 3e-3 / np.sqrt(2) < (kx + 1) * dx
    assert ky * dy <= 3e-3 / np.sqrt(2) < (ky + 1) * dy
    with pytest.raises(ConfigError, match="radius"):
        square_half_cells(SMALL, 0.0)


def test_unexplored_tissue_has_the_prior_probability() -> None:
    """Far from every sample q is Phi((0 - h) / s_f): the prior's chance of stiff tissue."""
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(0, 0.01, 8), rng.uniform(0, 0.025, 8)])
    y = np.r_[np.zeros(7), 1.0]
    gp = _gp(SMALL, X, y)
    h = 0.5
    q, ok = hidden_tumor_map(gp.grid_mean, gp.grid_std, SMALL, h, radius=3e-3)
    far = SMALL.grid[:, 0] > 0.03
    prior = float(ndtr((0.0 - h) / (0.5 * gp.scale)))
    assert np.allclose(q[far], prior, atol=1e-6)
    # near the stiff sample the mean is raised: the maximum is at least the prior's
    assert hidden_tumor_probability(gp.grid_mean, gp.grid_std, SMALL, h, radius=3e-3) >= prior - 1e-9
    assert ok[far].all()


def test_clear_centres_are_those_whose_disk_misses_the_region() -> None:
    """The eligible centres a batch keeps are the map's own, and a centre is eligible
    exactly when no point of the estimated region lies in its footprint."""
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(0, 0.05, 12), rng.uniform(0, 0.025, 12)])
    y = (np.hypot(X[:, 0] - 0.02, X[:, 1] - 0.012) < 4e-3).astype(float)
    gp = _gp(SMALL, X, y)
    mu, sd = gp.grid_mean, gp.grid_std
    q, ok = hidden_tumor_map(mu, sd, SMALL, 0.3, radius=3e-3)
    kept = clear_centres(mu, SMALL, 0.3, radius=3e-3)
    q2, ok2 = hidden_tumor_map(mu, 0.5 * sd, SMALL, 0.3, radius=3e-3, eligible=kept)
    assert np.array_equal(ok, kept) and ok2 is kept and (~kept).any() and kept.any()
    q3, _ = hidden_tumor_map(mu, 0.5 * sd, SMALL, 0.3, radius=3e-3)
    assert np.array_equal(q2, q3)
    # the definition, centre by centre: some rectangle of the footprint (clipped at the
    # workspace's edges) holds a point of the region
    inside = (mu > 0.3).reshape(SMALL.ny, SMALL.nx)
    rects = footprint_half_cells(SMALL, 3e-3)
    touched = np.array([[any(inside[max(0, iy - ky): iy + ky + 1, max(0, ix - kx): ix + kx + 1].any() for kx, ky in rects)
                         for ix in range(SMALL.nx)] for iy in range(SMALL.ny)])
    assert np.array_equal(kept, ~touched.reshape(-1))


def test_coverage_probability_shrinks_where_you_sample() -> None:
    """A measurement lowers q around it, and with the mean held (the batch's variance-only
    update) raises it nowhere; a grid of healthy measurements every few mm drives the
    maximum below 0.05."""
    ws = SMALL
    X0 = np.array([[0.005, 0.005], [0.045, 0.02], [0.025, 0.0125]])
    y0 = np.array([0.0, 0.0, 1.0])
    before = _gp(ws, X0, y0)
    h = 0.5
    q0, ok0 = hidden_tumor_map(before.grid_mean, before.grid_std, ws, h, radius=3e-3)
    c = np.array([[0.012, 0.018]])
    after = _gp(ws, np.vstack([X0, c]), np.r_[y0, 0.0])
    q1, _ = hidden_tumor_map(after.grid_mean, after.grid_std, ws, h, radius=3e-3)
    near = np.hypot(*(ws.grid - c[0]).T) < 1e-3
    assert (q1[near] < 0.5 * q0[near]).all()
    held, ok = hidden_tumor_map(before.grid_mean, after.grid_std, ws, h, radius=3e-3)
    assert (ok == ok0).all()
    assert (held[ok] <= q0[ok] + 1e-12).all()
    assert (held[near] < 0.5 * q0[near]).all()
    gx, gy = np.meshgrid(np.arange(0.0025, 0.05, 0.004), np.arange(0.0025, 0.025, 0.004))
    G = np.column_stack([gx.ravel(), gy.ravel()])
    covered = _gp(ws, G, np.zeros(len(G)))
    assert hidden_tumor_probability(covered.grid_mean, covered.grid_std, ws, h, radius=3e-3) < 0.05


def test_found_tumor_is_not_hidden() -> None:
    """Centres whose square touches the estimated region are not eligible."""
    ws = SMALL
    gx, gy = np.meshgrid(np.arange(0.0025, 0.05, 0.002), np.arange(0.0025, 0.025, 0.002))
    G = np.column_stack([gx.ravel(), gy.ravel()])
    y = (np.hypot(G[:, 0] - 0.025, G[:, 1] - 0.0125) < 5e-3).astype(float)
    gp = _gp(ws, G, y)
    q, ok = hidden_tumor_map(gp.grid_mean, gp.grid_std, ws, 0.5, radius=3e-3)
    centre = int(np.argmin(np.hypot(ws.grid[:, 0] - 0.025, ws.grid[:, 1] - 0.0125)))
    assert not ok[centre] and q[centre] > 0.9
    assert hidden_tumor_probability(gp.grid_mean, gp.grid_std, ws, 0.5, radius=3e-3) < 0.05


def test_unknown_tissue_is_never_counted_outside() -> None:
    """Samples in the left fifth only: over the whole workspace the outside set stays in the
    sampled part, and the unexplored rest is reported unknown."""
    ws = thesis_workspace().with_grid(40, 20)
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(0, 0.01, 40), rng.uniform(0, 0.025, 40)])
    y = (np.hypot(X[:, 0] - 0.005, X[:, 1] - 0.0125) < 3e-3).astype(float) + rng.normal(0, 0.01, 40)
    cfg = method_config(DEFAULT_METHOD)
    s = Session(ws, cfg)
    s.tell(X, y)
    cs = s.confident_sets(radius=None, kernels=None)
    assert cs.unknown is not None
    far = box(0.02, 0.0, 0.05, 0.025)
    assert cs.outside.intersection(far).area < 1e-3 * far.area
    assert cs.unknown.intersection(far).area > 0.9 * far.area
    assert cs.summary()["unknown_area_mm2"] > 0.9 * far.area * 1e6
    # the same data, sets restricted to the boundary neighbourhood: no unknown reported
    assert s.confident_sets(radius=2.0, kernels=None).unknown is None


def test_trend_evidence_sees_a_bias_and_not_its_absence() -> None:
    ws = thesis_workspace()
    rng = np.random.default_rng(1)
    X = np.column_stack([rng.uniform(0, 0.05, 60), rng.uniform(0, 0.025, 60)])
    hp = GPHyperparameters(lengthscale=3.5e-3, signal_std=0.5, noise_std=0.01, kernel="se")
    shape = phantom("disk", ws)
    flat = SigmoidTissue(shape, ws, noise=0.01, bias=0.0).measure(X, np.random.default_rng(2))
    biased = SigmoidTissue(shape, ws, noise=0.0, bias=1.0).measure(X, np.random.default_rng(2))
    assert trend_log_bayes_factor(X, biased, hp, ws.bounds) > TREND_MARGIN
    assert trend_log_bayes_factor(X, flat, hp, ws.bounds) < TREND_MARGIN


def test_session_switches_to_the_trend_by_evidence() -> None:
    ws = thesis_workspace().with_grid(100, 50)
    cfg = apply_overrides(method_config(DEFAULT_METHOD), ["iterations=2"])
    tissue = SigmoidTissue(phantom("disk", ws), ws, noise=0.0, bias=1.0)
    s = Session(ws, cfg)
    rng = np.random.default_rng(0)
    while not s.done:
        p = s.ask()
        s.tell(p.points, tissue.measure(p.points, rng))
    assert s.trend and s.history[-1]["trend"] is True
    assert s.posterior().trend


def test_region_summary_counts_components() -> None:
    r = region_summary(phantom("rectangle-disk").geometry)
    assert r.count == 2
    assert r.areas_mm2[0] == pytest.approx(84.0, rel=1e-3) and r.areas_mm2[1] == pytest.approx(28.3, rel=1e-2)
    assert r.text().startswith("2 regions: 84.0 mm²")
    assert region_summary(phantom("disk").geometry).count == 1


def test_the_default_method() -> None:
    from palpate.cli import options, simulate

    assert DEFAULT_METHOD == "adaptive" == options.DEFAULT_METHOD == simulate.DEFAULT_METHOD
    m = METHODS[DEFAULT_METHOD]
    assert m.data_driven and m.confidence.radius is None
    cfg = m.config
    assert cfg.model.trend_select and not cfg.model.trend
    assert cfg.model.kernel_select == ("se", "matern52")
    assert cfg.level.rule == "plateau" and cfg.level.tilt
    assert cfg.coverage == CoverageConfig(min_radius=3e-3, bound=0.05, per_batch=5, final_batches=0, extra_batches=2)
    assert cfg.stop.radius is None
    assert SessionConfig.from_dict(cfg.to_dict()) == cfg
    assert "ils-ucb" in METHODS and METHODS["ils-ucb"].config == SessionConfig()


def test_coverage_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="min_radius"):
        CoverageConfig(min_radius=-1.0)
    with pytest.raises(ConfigError, match="bound"):
        CoverageConfig(bound=1.5)
    with pytest.raises(ConfigError, match="per_batch"):
        CoverageConfig(per_batch=-1)
    cfg = apply_overrides(SessionConfig(), ["coverage.min_radius=4e-3", "coverage.bound=0.1"])
    assert cfg.coverage.min_radius == 4e-3 and cfg.coverage.bound == 0.1


def test_level_of_snapshot_is_used() -> None:
    """The hidden-tumor probability reads the level's own standard error too."""
    ws = SMALL
    gp = _gp(ws, np.array([[0.01, 0.01], [0.04, 0.02]]), np.array([0.0, 1.0]))
    lv = Level(0.5, 0.2, None)
    wide = hidden_tumor_probability(gp.grid_mean, gp.grid_std, ws, lv.value, radius=3e-3, level_std=float(lv.std or 0))
    narrow = hidden_tumor_probability(gp.grid_mean, gp.grid_std, ws, lv.value, radius=3e-3)
    assert wide > narrow


@pytest.mark.long
@pytest.mark.parametrize("tumor", ["two-disks", "rectangle-disk"])
def test_the_default_method_finds_both_components(tumor: str) -> None:
    """5 trials at 1 % noise (docs/methods.md has the 20-trial figures and their command):
    both components found, the hidden-tumor bound met, and the confident sets right."""
    from palpate.experiments.trial import TrialSpec, simulate

    found = right = 0
    for seed in range(5):
        sim = simulate(TrialSpec.for_method(DEFAULT_METHOD, tumor=tumor, noise=0.01, seed=100 + seed))
        s = sim.session
        est = s.region()
        parts = list(sim.truth.geometry.geoms)
        found += all(est.intersection(p).area >= 0.5 * p.area for p in parts)
        extra = [h for h in s.history if h["kind"] == "coverage"]
        assert s.hidden_tumor_probability() <= 0.05 or len(extra) == 2
        assert s.n_measurements == 105 + sum(h["n_planned"] for h in extra)
        inside_ok, outside_ok, _, _ = s.confident_sets(radius=None, kernels=("matern32",), rng=seed).check(sim.truth)
        right += inside_ok and outside_ok
    assert found >= 4 and right >= 4


def test_coverage_batches_follow_the_iterations_until_the_bound_is_met() -> None:
    """Too few iterations to cover the workspace: extra batches of kind ``coverage`` follow,
    each at most a batch, at most ``extra_batches`` of them, and each lowers the bound."""
    ws = thesis_workspace().with_grid(50, 25)
    cfg = apply_overrides(method_config(DEFAULT_METHOD), ["iterations=1", "batch_size=8", "n_initial=5",
                                                           "coverage.extra_batches=3"])
    tissue = SigmoidTissue(phantom("disk", ws), ws, noise=0.01)
    s = Session(ws, cfg)
    rng = np.random.default_rng(0)
    hidden = []
    while not s.done:
        p = s.ask()
        s.tell(p.points, tissue.measure(p.points, rng))
        hidden.append(s.hidden_tumor_probability())
    kinds = [h["kind"] for h in s.history]
    assert kinds[:2] == ["initial", "adaptive"] and 1 <= kinds.count("coverage") <= 3
    assert all(h["n_planned"] <= 8 for h in s.history)
    assert hidden[-1] < hidden[1]
    assert hidden[-1] <= 0.05 or kinds.count("coverage") == 3
    with pytest.raises(ConfigError, match="complete"):
        s.ask()


def test_coverage_picks_inside_the_last_batches() -> None:
    """``final_batches``: the last batch spends up to ``per_batch`` picks on hidden disks, so
    it ends with a lower hidden-tumor probability than the same session without them."""
    ws = thesis_workspace().with_grid(50, 25)
    out = []
    for per_batch in (0, 4):
        cfg = apply_overrides(method_config(DEFAULT_METHOD), [
            "iterations=3", "batch_size=6", f"coverage.per_batch={per_batch}", "coverage.final_batches=1",
            "coverage.extra_batches=0"])
        tissue = SigmoidTissue(phantom("disk", ws), ws, noise=0.01)
        s = Session(ws, cfg)
        rng = np.random.default_rng(4)
        while not s.done:
            p = s.ask()
            s.tell(p.points, tissue.measure(p.points, rng))
        assert s.n_measurements == 5 + 3 * 6
        out.append(s.hidden_tumor_probability())
    assert out[1] < out[0]
