import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.errors import ConfigError, NumericalFailure
from palpate.geometry import Workspace
from palpate.gp import GaussianProcess, GPHyperparameters
from palpate.gpas.acquisition import ILSUCB
from palpate.gpas.planning import nearest_neighbour_tour, plan_tour, safe_argmax, select_batch
from palpate.paths import path_length, raster_path, sample_path


def _gp(ws, n=8, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(0, 0.02, (n, 2))
    gp = GaussianProcess(GPHyperparameters(), grid=ws.grid)
    gp.add(X, (X[:, 0] > 0.01).astype(float))
    return gp


def test_batch_is_distinct_and_follows_the_greedy_rule():
    ws = Workspace(0.02, 0.02, nx=30, ny=30)
    gp = _gp(ws)
    b = select_batch(gp, ILSUCB(), 0.5, 10)
    assert len(set(b.indices.tolist())) == 10
    # The first pick is the argmax of the acquisition on the unconditioned posterior.
    first = np.argmax(ILSUCB()(gp.grid_mean, gp.grid_std, level=0.5, scale=gp.scale))
    assert b.indices[0] == first
    # Each later pick maximises the acquisition after conditioning on the earlier ones.
    f = gp.fantasy()
    for i in b.indices[:-1]:
        f.add(ws.grid[i])
    s = ILSUCB()(gp.grid_mean, np.sqrt(f.variance), level=0.5, scale=gp.scale)
    s[b.indices[:-1]] = -np.inf
    assert b.indices[-1] == int(np.argmax(s))


@pytest.mark.hazard("G5")
def test_batch_larger_than_the_candidates_is_refused():
    ws = Workspace(0.01, 0.01, nx=3, ny=3)
    gp = _gp(ws)
    with pytest.raises(ConfigError, match="exceeds"):
        select_batch(gp, ILSUCB(), 0.5, 10)
    with pytest.raises(ConfigError):
        select_batch(gp, ILSUCB(), 0.5, 0)


@pytest.mark.hazard("G5")
def test_never_argmax_over_nan():
    """G5: np.argmax([1, nan, 3]) is 1; safe_argmax picks 2 and refuses all-NaN."""
    assert safe_argmax(np.array([1.0, np.nan, 3.0])) == 2
    with pytest.raises(NumericalFailure):
        safe_argmax(np.array([np.nan, np.nan]))
    # +inf counts as not finite, masked entries never win, a NaN behind the mask is ignored
    assert safe_argmax(np.array([1.0, np.inf, 0.5])) == 0
    assert safe_argmax(np.array([5.0, 2.0, 3.0]), np.array([False, True, True])) == 2
    assert safe_argmax(np.array([np.nan, 2.0, 3.0]), np.array([False, True, False])) == 1
    with pytest.raises(NumericalFailure):
        safe_argmax(np.array([np.nan, 2.0]), np.array([True, False]))
    ws = Workspace(0.02, 0.02, nx=10, ny=10)
    gp = _gp(ws)

    def partly_nan(mu, sigma):
        s = sigma.copy()
        s[::2] = np.nan
        return s

    b = select_batch(gp, ILSUCB(), 0.5, 5, score_fn=partly_nan)
    assert np.all(b.indices % 2 == 1)
    with pytest.raises(NumericalFailure):
        select_batch(gp, ILSUCB(), 0.5, 1, score_fn=lambda m, s: np.full_like(m, np.nan))


@settings(max_examples=40, deadline=None)
@given(st.integers(2, 18), st.integers(0, 10_000), st.booleans())
def test_tour_visits_every_point_once_and_beats_nearest_neighbour(k, seed, with_start):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 0.05, (k, 2))
    start = rng.uniform(0, 0.05, 2) if with_start else None
    t = plan_tour(pts, start=start)
    assert sorted(t.order.tolist()) == list(range(k))
    assert np.array_equal(t.points, pts[t.order])
    assert t.length == pytest.approx(path_length(t.points, start=start))
    nn = nearest_neighbour_tour(pts, start=start)
    # Integer rounding of distances costs at most k * (max distance / 30000).
    assert t.length <= nn.length + k * 0.08 / 30000


def test_tour_of_a_line_from_one_end_is_the_line():
    pts = np.array([[0.03, 0.0], [0.01, 0.0], [0.02, 0.0], [0.04, 0.0]])
    t = plan_tour(pts, start=[0.0, 0.0])
    assert t.points[:, 0] == pytest.approx([0.01, 0.02, 0.03, 0.04])
    assert t.length == pytest.approx(0.04)


def test_sample_path_spacing_and_endpoints():
    p = sample_path([[0, 0], [0.01, 0], [0.01, 0.0105]], 1e-3)
    assert p[0] == pytest.approx([0, 0]) and p[-1] == pytest.approx([0.01, 0.0105])
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() <= 1e-3 + 1e-12
    assert len(p) == 22
    # Zero-length segments and repeated points do not divide by zero.
    q = sample_path([[0, 0], [0, 0], [0.002, 0]], 1e-3)
    assert np.all(np.isfinite(q)) and len(q) == 3
    with pytest.raises(ConfigError):
        sample_path([[0, 0], [1, 0]], 0.0)


def test_raster_covers_the_workspace():
    ws = Workspace(0.054, 0.049)
    w = raster_path(ws, row_spacing=2e-3)
    assert len(w) == 2 * 25
    assert w[:, 1].max() == pytest.approx(0.048) and w[0, 0] == 0 and w[1, 0] == pytest.approx(0.054)
    pts = sample_path(w, 1e-3)
    assert ws.contains(pts, tol=1e-12).all()


@pytest.mark.parametrize("acq_name", ["evr", "ucb", "ils-ucb", "misclassification", "straddle", "lse"])
def test_pruned_batch_equals_the_full_greedy_batch(acq_name):
    from palpate.gpas.acquisition import make_acquisition

    ws = Workspace(0.03, 0.02, nx=90, ny=60)
    gp = _gp(ws, n=15, seed=3)
    acq = make_acquisition(acq_name)
    allowed = np.ones(ws.nx * ws.ny, dtype=bool)
    allowed[::7] = False
    full = select_batch(gp, acq, 0.5, 10, allowed=allowed, pruned_candidates=10**9)
    pruned = select_batch(gp, acq, 0.5, 10, allowed=allowed, pruned_candidates=60)
    assert full.fantasy is not None
    assert np.array_equal(full.indices, pruned.indices)
    if acq_name in ("ils-ucb", "misclassification", "ucb"):
        assert pruned.fantasy is None  # the pruned path really ran (others may widen to the full grid)


@pytest.mark.parametrize(("acq_name", "k_in"), [("misclassification", 2), ("ils-ucb", 3), ("misclassification", 0)])
def test_pruned_batch_score_equals_the_full_greedy_batch(acq_name: str, k_in: int) -> None:
    # interior picks then the acquisition, on pruned candidates, against the full grid
    from palpate.gpas.acquisition import make_acquisition
    from palpate.gpas.picks import batch_score

    ws = Workspace(0.03, 0.02, nx=90, ny=60)
    gp = _gp(ws, n=15, seed=4)
    acq = make_acquisition(acq_name)
    mean = gp.grid_mean
    h = float(np.quantile(mean, 0.7))
    allowed = np.ones(ws.nx * ws.ny, dtype=bool)
    allowed[::5] = False
    plain = batch_score(acq, mean, gp.scale, h, k_in)
    full = select_batch(gp, acq, h, 10, allowed=allowed, score_fn=lambda mu, s: plain(mu, s))  # no pruning
    pruned = select_batch(gp, acq, h, 10, allowed=allowed, score_fn=batch_score(acq, mean, gp.scale, h, k_in),
                          pruned_candidates=60)
    assert full.fantasy is not None and pruned.fantasy is None
    assert np.array_equal(full.indices, pruned.indices)


def _trial_points(method: str, lazy: bool, monkeypatch: pytest.MonkeyPatch, nx: int) -> tuple[np.ndarray, float]:
    from palpate.experiments.trial import TrialSpec, simulate
    from palpate.geometry import thesis_workspace
    from palpate.gp.model import LAZY_COLUMNS_ENV

    monkeypatch.setenv(LAZY_COLUMNS_ENV, "1" if lazy else "0")
    base = thesis_workspace()
    ws = Workspace(base.width, base.height, base.origin, nx, nx)
    sim = simulate(TrialSpec.for_method(method, tumor="horseshoe", noise=0.01, seed=1), workspace=ws)
    gp = sim.session.gp
    assert bool(getattr(gp, "columns_deferred", False)) == lazy
    return np.array(gp.X), float(sim.session.metrics(sim.truth).error_percent)


@pytest.mark.parametrize("method", ["ils-ucb", "evr", "ucb"])
def test_sessions_with_lazy_grid_columns_pick_what_the_eager_gp_picks(method: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # a whole session, bounds and up-to-date candidates against every column updated
    lazy_pts, lazy_err = _trial_points(method, True, monkeypatch, 50)
    eager_pts, eager_err = _trial_points(method, False, monkeypatch, 50)
    assert np.array_equal(lazy_pts, eager_pts)
    assert abs(lazy_err - eager_err) < 1e-9


@pytest.mark.long
@pytest.mark.parametrize("method", ["ils-ucb", "evr", "ucb", "plateau", "adaptive"])
def test_table_sessions_with_lazy_grid_columns_pick_what_the_eager_gp_picks(method: str,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    lazy_pts, lazy_err = _trial_points(method, True, monkeypatch, 200)
    eager_pts, eager_err = _trial_points(method, False, monkeypatch, 200)
    assert np.array_equal(lazy_pts, eager_pts)
    assert abs(lazy_err - eager_err) < 1e-9


@pytest.mark.parametrize(("acq_name", "k_in"), [("ils-ucb", 0), ("ucb", 0), ("misclassification", 0), ("ils-ucb", 3)])
def test_pruned_batches_of_a_lazy_gp_equal_the_eager_batches(acq_name: str, k_in: int) -> None:
    # stale columns scored by their bound, the pruned candidates brought up to date
    from palpate.gpas.acquisition import make_acquisition
    from palpate.gpas.picks import batch_score

    ws = Workspace(0.03, 0.02, nx=90, ny=60)
    rng = np.random.default_rng(7)
    lazy = GaussianProcess(GPHyperparameters(), grid=ws.grid, lazy_columns=True)
    eager = GaussianProcess(GPHyperparameters(), grid=ws.grid, lazy_columns=False)
    acq = make_acquisition(acq_name)
    allowed = np.ones(ws.nx * ws.ny, dtype=bool)
    stale_left = False
    for _ in range(4):
        if eager.n == 0:
            idx = rng.choice(len(ws.grid), 6, replace=False)
        else:
            mean = eager.grid_mean
            h = float(np.quantile(mean, 0.7))
            fns = [batch_score(acq, gp.grid_mean, gp.scale, h, k_in) if k_in else None for gp in (lazy, eager)]
            a = select_batch(lazy, acq, h, 8, allowed=allowed, score_fn=fns[0], pruned_candidates=200)
            b = select_batch(eager, acq, h, 8, allowed=allowed, score_fn=fns[1], pruned_candidates=200)
            assert np.array_equal(a.indices, b.indices)
            stale_left |= not lazy.columns_current().all()
            idx = b.indices
        allowed[idx] = False
        X = np.asarray(ws.grid[idx])
        y = (np.hypot(X[:, 0] - 0.015, X[:, 1] - 0.01) < 0.005).astype(float) + rng.normal(0, 0.01, len(X))
        lazy.add(X, y)
        eager.add(X, y)
    assert stale_left  # the batches ran on bounds, not on a refreshed grid
