"""The drift of the readings measured on the healthy plateau (``level.tilt``)."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.geometry import thesis_workspace
from palpate.gpas import Session
from palpate.gpas.config import LevelConfig, apply_overrides
from palpate.gpas.methods import DEFAULT_METHOD, method_config
from palpate.gpas.plateau import PlateauFit
from palpate.gpas.snapshot import Posterior
from palpate.gpas.tilt import TILT_CHI2, Tilt, estimate_tilt
from palpate.tissue import SigmoidTissue
from palpate.tissue.phantoms import phantom

BOUNDS = (0.0, 0.0, 0.05, 0.025)
FIT = PlateauFit(low=0.0, high=1.0, slope=1400.0, offset=0.0, level=0.5, residual_std=0.01, n=100, n_inside=30,
                 n_outside=70)


def _samples(n: int, slope: tuple[float, float], noise: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = rng.uniform((0, 0), (0.05, 0.025), size=(n, 2))
    d = -rng.uniform(5e-3, 2e-2, size=n)  # healthy tissue, far outside
    y = Tilt(slope, BOUNDS)(X) + noise * rng.standard_normal(n)
    return X, y, d


def test_a_drift_is_measured_and_composes_with_the_current_one() -> None:
    X, y, d = _samples(60, (0.1, -0.03), 0.01, 0)
    t = estimate_tilt(X, y, d, FIT, BOUNDS)
    assert t.slope == pytest.approx((0.1, -0.03), abs=0.01)
    assert t.chi2 > TILT_CHI2
    # With the drift already removed, the estimate is the current drift again.
    again = estimate_tilt(X, y - t(X), d, FIT, BOUNDS, current=t)
    assert again.slope == pytest.approx(t.slope, abs=1e-9)


def test_no_drift_is_not_significant_and_samples_near_the_edge_are_ignored() -> None:
    X, y, d = _samples(60, (0.0, 0.0), 0.05, 1)
    assert estimate_tilt(X, y, d, FIT, BOUNDS).chi2 < TILT_CHI2
    # A strong "drift" on samples within 4 mm of the boundary (the sigmoid's tail) is not used.
    near = np.full_like(d, -2e-3)
    X2, y2, _ = _samples(60, (0.5, 0.0), 0.0, 2)
    t = estimate_tilt(X2, y2, near, FIT, BOUNDS)
    assert t.chi2 == 0.0 and t.slope == (0.0, 0.0)


def test_a_tumor_not_yet_found_is_not_a_drift() -> None:
    X, y, d = _samples(60, (0.0, 0.0), 0.01, 3)
    corner = (X[:, 0] > 0.04) & (X[:, 1] > 0.015)  # stiff tissue far outside the estimated region
    assert corner.sum() >= 3
    y = np.where(corner, 1.0, y)
    t = estimate_tilt(X, y, d, FIT, BOUNDS)
    assert t.chi2 < TILT_CHI2 and max(abs(v) for v in t.slope) < 0.02


def test_tilt_validation() -> None:
    with pytest.raises(ConfigError, match="bounds"):
        Tilt((0.1, 0.0), (0.0, 0.0, 0.0, 0.025))
    with pytest.raises(ConfigError, match="slope"):
        Tilt((float("nan"), 0.0), BOUNDS)
    with pytest.raises(ConfigError, match="level.tilt"):
        LevelConfig(rule="plateau", tilt="yes")  # type: ignore[arg-type]


def test_posterior_removes_a_drift() -> None:
    ws = thesis_workspace().with_grid(40, 20)
    s = Session(ws, method_config(DEFAULT_METHOD))
    p = s.ask()
    s.tell(p.points, np.linspace(0.0, 1.0, len(p.points)))
    t = Tilt((0.2, 0.1), ws.bounds)
    plain = Posterior.of(s.gp, ws)
    tilted = Posterior.of(s.gp, ws, drift=t)
    np.testing.assert_allclose(plain.mean - tilted.mean, t(ws.grid), atol=1e-12)
    np.testing.assert_allclose(plain.values - tilted.values, t(plain.X), atol=1e-12)


def _run(bias: float, tilt: bool, *, iterations: int = 4, grid: tuple[int, int] = (100, 50)) -> Session:
    ws = thesis_workspace().with_grid(*grid)
    cfg = apply_overrides(method_config(DEFAULT_METHOD), [f"iterations={iterations}", f"level.tilt={str(tilt).lower()}",
                                                          "coverage.bound=none"])
    tissue = SigmoidTissue(phantom("disk", ws), ws, noise=0.0, bias=bias)
    s = Session(ws, cfg)
    rng = np.random.default_rng(3)
    while not s.done:
        p = s.ask()
        s.tell(p.points, tissue.measure(p.points, rng))
    return s


def test_the_default_method_follows_a_drift() -> None:
    # The simulator's bias is bias * u * range: a slope of `bias` across the workspace's width.
    s = _run(0.1, True, iterations=3, grid=(60, 30))
    assert not s.trend and s.tilt is not None
    assert s.tilt.slope[0] == pytest.approx(0.1, abs=0.02) and abs(s.tilt.slope[1]) < 0.02
    assert s.history[-1]["tilt"] == list(s.tilt.slope)


@pytest.mark.long
def test_following_the_drift_lowers_the_error_and_no_drift_is_seen_without_one() -> None:
    assert _run(0.0, True).tilt is None
    truth = phantom("disk", thesis_workspace().with_grid(100, 50))
    with_tilt, without = _run(0.1, True), _run(0.1, False)
    assert without.tilt is None
    assert with_tilt.metrics(truth).error_percent < 0.8 * without.metrics(truth).error_percent
