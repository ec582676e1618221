"""benchmarks/adaptive_variants.py: every recorded variant still applies to the package's
internals, changes what it names, and leaves them as they were."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

import palpate.gpas.acquisition as acquisition
import palpate.gpas.levels as levels
import palpate.gpas.picks as picks
import palpate.gpas.session as session

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "adaptive_variants.py"


@pytest.fixture(scope="module")
def variants():
    spec = importlib.util.spec_from_file_location("adaptive_variants", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _internals():
    return (session.select_kernel, session.interior_count, session.select_batch, session.Session.level_estimate, picks.INTERIOR_ABOVE,
            picks.BatchScore.pick_score, acquisition.MisclassificationProbability.__call__,
            levels.PlateauLevel.compute)


def _names(mod):
    for name in mod.VARIANTS:
        yield name.replace("-X", "-2") if name.endswith("-X") else name


def test_every_variant_applies_and_restores(variants):
    before = _internals()
    for name in _names(variants):
        with variants._patched(name) as overrides:
            during = _internals()
            changed = overrides or any(a is not b and a != b for a, b in zip(during, before, strict=True))
            assert changed or name in ("base", "final-evidence-average") or name.startswith("edge-model-"), name
        assert all(a is b or a == b for a, b in zip(_internals(), before, strict=True)), name


def test_unknown_variant_is_refused(variants):
    with pytest.raises(SystemExit, match="unknown variant"), variants._patched("no-such-variant"):
        pass


def test_timse_batches_are_distinct_allowed_candidates_near_the_contour(variants):
    import numpy as np

    from palpate.geometry import Workspace
    from palpate.gp.model import GaussianProcess, GPHyperparameters
    from palpate.gpas.acquisition import make_acquisition
    from palpate.gpas.picks import BatchScore
    from palpate.gpas.planning import select_batch

    ws = Workspace(0.02, 0.01, nx=60, ny=30)
    gp = GaussianProcess(GPHyperparameters(lengthscale=3e-3, kernel="se"), grid=ws.grid)
    rng = np.random.default_rng(0)
    idx = rng.choice(len(ws.grid), 30, replace=False)
    X = ws.grid[idx]
    gp.add(X, (np.hypot(X[:, 0] - 0.01, X[:, 1] - 0.005) < 3e-3).astype(float))
    allowed = np.ones(len(ws.grid), dtype=bool)
    allowed[idx] = False
    acq = make_acquisition("misclassification")
    timse = variants._timse_batches(select_batch, 2e-3, bands=400, candidates=100)
    mean = gp.grid_mean
    batch = timse(gp, acq, 0.5, 8, allowed=allowed, score_fn=BatchScore(acq, mean, gp.scale, 0.5, 2))
    assert len(set(batch.indices.tolist())) == 8 and allowed[batch.indices].all()
    assert (mean[batch.indices[:2]] > 0.5).all()  # the interior picks come first
    from palpate.gpas.plateau import signed_distance_to_level

    d = signed_distance_to_level(ws.grid[batch.indices[2:]], mean, ws, 0.5)
    assert (np.abs(d) <= 2e-3 + np.hypot(0.02 / 60, 0.01 / 30)).all()  # the rest within 2 mm of the contour
    other = timse(gp, make_acquisition("evr"), 0.5, 8, allowed=allowed)
    assert np.array_equal(other.indices, select_batch(gp, make_acquisition("evr"), 0.5, 8, allowed=allowed).indices)


def test_edge_model_without_displacement_is_the_sessions_region(variants):
    """With a vanishing displacement prior the edge model's contour is the session's own
    (the signed distance's zero set is the contour of the mean at the level), so the error
    is the session's; with a displacement allowed it moves."""
    from palpate.experiments.table31 import table31_specs
    from palpate.experiments.trial import simulate

    spec = next(s for s in table31_specs(trials=1, seed=0, methods=["adaptive"]) if s.noise == 0.05)
    sim = simulate(spec)
    own = sim.session.metrics(sim.truth).error_percent
    assert variants.edge_model(sim, 1e-12) == pytest.approx(own, rel=0.02, abs=2e-3)
    assert variants.edge_model(sim, 5e-4) != pytest.approx(own, rel=1e-6)
