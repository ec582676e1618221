"""Travel-aware batches: the batch and the path the probe slides, chosen together."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp.model import GaussianProcess, GPHyperparameters
from palpate.gpas import Session
from palpate.gpas.acquisition import ILSUCB
from palpate.gpas.config import PathConfig, SessionConfig, apply_overrides
from palpate.gpas.planning import select_batch
from palpate.gpas.travel import (
    TravelCost,
    _LocalFantasy,
    segment_samples,
    select_travel_batch,
    two_opt,
)
from palpate.paths import path_length
from palpate.robot.safety import slide_points
from palpate.runs import protocol
from palpate.runs.protocol import physical_session_config
from palpate.tissue import SigmoidTissue
from palpate.tissue.phantoms import physical_phantom

WS = Workspace(0.03, 0.02, (0.0, 0.0), 30, 20)
HYPER = GPHyperparameters(lengthscale=2.5e-3, noise_std=0.05)


def _gp(n: int = 30, seed: int = 0) -> GaussianProcess:
    """A GP with ``n`` readings of a disk at the region's centre (stiff inside)."""
    rng = np.random.default_rng(seed)
    gp = GaussianProcess(HYPER, grid=WS.grid, bounds=WS.bounds)
    if n:
        X = rng.uniform([0, 0], [WS.width, WS.height], size=(n, 2))
        y = (np.hypot(X[:, 0] - 0.015, X[:, 1] - 0.01) < 5e-3).astype(float) + rng.normal(0, 0.05, n)
        gp.add(X, y)
    return gp


def test_the_local_updates_equal_the_exact_ones_where_the_approximation_is_exact() -> None:
    """Before any data the posterior covariance is s s rho: the windowed updates then
    match the exact GP's variance-only fantasy on the same nodes."""
    gp = _gp(0)
    local = _LocalFantasy(gp, WS)
    exact = gp.fantasy()
    for j in (255, 256, 270, 255):  # neighbours, a far one, and a repeat
        local.add(WS.grid[j])
        exact.add(WS.grid[j])
    v0 = float(gp.grid_variance.max())
    assert np.max(np.abs(local.var - exact.variance)) < 2e-3 * v0
    assert np.all(local.var <= gp.grid_variance + 1e-12)  # conditioning only shrinks the variance


def test_a_batch_is_distinct_allowed_points_on_an_open_path_from_the_start() -> None:
    gp = _gp()
    allowed = np.ones(WS.nx * WS.ny, dtype=bool)
    allowed[:200] = False
    start = np.array([0.002, 0.002])
    batch, tour = select_travel_batch(gp, ILSUCB(0.5), 0.5, 8, workspace=WS, start=start, allowed=allowed)
    assert len(set(batch.indices.tolist())) == 8 and allowed[batch.indices].all()
    assert np.allclose(tour.points, WS.grid[batch.indices])
    assert tour.length == pytest.approx(path_length(tour.points, start=start))
    with pytest.raises(ConfigError, match="exceeds"):
        select_travel_batch(gp, ILSUCB(0.5), 0.5, 10_000, workspace=WS, start=start)


def test_free_travel_reduces_the_rule_to_the_acquisitions_greedy_pick() -> None:
    """When a point's fixed cost dwarfs any slide and the path counts for nothing, the
    first pick is the acquisition's best point (the thesis's first pick)."""
    gp = _gp()
    acq = ILSUCB(0.5)
    start = np.array([0.001, 0.001])
    thesis = select_batch(gp, acq, 0.5, 1).indices[0]
    costly_points = TravelCost(overhead_s=1e6)
    b, _ = select_travel_batch(gp, acq, 0.5, 1, workspace=WS, start=start, cost=costly_points, along=0.0)
    assert b.indices[0] == thesis


def test_the_travel_rule_slides_less_than_the_thesis_rule_over_a_session() -> None:
    """On the physical protocol's region and phantom, the travel-aware batches' paths are
    shorter in all than the thesis's tours over the same number of batches."""
    ws = Workspace(protocol.WIDTH, protocol.HEIGHT, (0.0, 0.0), 40, 40)
    tissue = SigmoidTissue(physical_phantom("disk").shape(ws), ws, noise=protocol.NOISE)

    def run(rule: str) -> float:
        base = physical_session_config(seed=11, iterations=5)
        s = Session(ws, dataclasses.replace(base, path=dataclasses.replace(base.path, rule=rule)))
        r = np.random.default_rng(11)
        while not s.done:
            plan = s.ask()
            pts, _ = slide_points(plan.points, spacing=protocol.SPACING, start=plan.start)
            s.tell(pts, tissue.measure(pts, r), position=plan.points[-1], complete=True)
        return s.path_length

    assert run("travel") < 0.95 * run("points")


def test_two_opt_never_lengthens_and_uncrosses() -> None:
    start = np.zeros(2)
    crossed = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0], [2.0, 1.0]])
    order = two_opt(crossed, start)
    assert sorted(order.tolist()) == [0, 1, 2, 3]
    assert path_length(crossed[order], start=start) < path_length(crossed, start=start)
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = rng.uniform(size=(8, 2))
        o = two_opt(p, start)
        assert sorted(o.tolist()) == list(range(8))
        assert path_length(p[o], start=start) <= path_length(p, start=start) + 1e-12


@pytest.mark.parametrize("length", [0.4e-3, 3e-3, 10.5e-3])
def test_segments_are_sampled_about_as_densely_as_the_probe_slides(length: float) -> None:
    a, b = np.array([0.001, 0.002]), np.array([0.001 + length, 0.002])
    seg = segment_samples(a, b, 1e-3)
    ref, _ = slide_points(b[None, :], spacing=1e-3, start=a)
    assert np.allclose(seg[-1], b) and len(ref) - 1 <= len(seg) <= len(ref)
    assert np.all(np.diff(np.r_[a[0], seg[:, 0]]) <= 1e-3 + 1e-12)


def test_the_path_section_round_trips_and_is_validated() -> None:
    cfg = apply_overrides(SessionConfig(), ["path.rule=travel", "path.overhead_s=0.5"])
    assert cfg.path == PathConfig(rule="travel", overhead_s=0.5)
    assert SessionConfig.from_dict(cfg.to_dict()) == cfg
    assert SessionConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "path"}).path.rule == "points"
    for bad in ({"rule": "zigzag"}, {"speed": 0.0}, {"overhead_s": -1.0}, {"candidates": 0}, {"along": -1.0}):
        with pytest.raises(ConfigError, match="path"):
            dataclasses.replace(PathConfig(), **bad)
