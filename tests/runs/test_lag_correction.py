"""Lag-corrected runs: what is told is the measured path moved back by the lag, and the
replay of the log tells exactly the same."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palpate.probe.lag import FILTER_LAG_S
from palpate.runs.runner import execute, physical_protocol, replay, start_run
from palpate.runs.spec import ProbeSpec, RunSpec
from palpate.runs.store import SessionStore


def test_the_probe_spec_keeps_the_filter_and_the_lag() -> None:
    p = ProbeSpec(seed=3, filter_window=50, lag=FILTER_LAG_S)
    assert ProbeSpec.from_dict(p.to_dict()) == p
    assert ProbeSpec().to_dict() == {"seed": 0}  # specs stored before the fields read the same
    spec = physical_protocol(iterations=1, probe=p.to_dict())
    assert RunSpec.from_dict(spec.to_dict()).probe == p


@pytest.mark.long
def test_a_lag_corrected_run_replays_to_the_same_gp(tmp_path: Path) -> None:
    spec = physical_protocol(iterations=1, nx=30, ny=30, probe={"seed": 3, "filter_window": 50, "lag": FILTER_LAG_S})
    with SessionStore(tmp_path / "s.db") as store:
        sid = start_run(store, spec)
        ran = execute(store, sid)
        again = replay(store, sid)
        assert ran is not None and again.gp.n == ran.gp.n
        assert np.array_equal(again.gp.X, ran.gp.X) and np.array_equal(again.gp.y, ran.gp.y)
        logged = np.array([[r.u, r.v] for r in store.rows(sid) if r.valid])
        moved = np.min(np.linalg.norm(ran.gp.X[:, None, :] - logged[None, :, :], axis=2), axis=1)
        # Sliding at 5 mm/s with a sample per mm, each told position lies about 0.41 mm
        # behind its logged one (closer to it than to the sample before, 0.59 mm away).
        assert np.median(moved) == pytest.approx(spec.speed * FILTER_LAG_S, rel=0.1)
