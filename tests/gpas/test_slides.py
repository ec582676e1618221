"""The drift-aware model on a session's slides: slide bookkeeping and the GP's targets."""

from __future__ import annotations

import numpy as np

from palpate.geometry import Shape, Workspace
from palpate.gp import GaussianProcess, GPHyperparameters
from palpate.gpas import LevelConfig, ModelConfig, Session, SessionConfig
from palpate.gpas.slides import SlideDrift
from palpate.paths import sample_path
from palpate.probe.drift import DriftingSensor, ProbeDrift
from palpate.probe.sensor import ProbeReading
from palpate.tissue import SigmoidTissue

WS = Workspace(0.03, 0.03, nx=30, ny=30)


def _slides(seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Six straight slides across a disk (radius 6 mm), each with its own offset."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(6):
        a, b = rng.uniform(0.002, 0.028, (2, 2))
        P = sample_path(np.vstack([a, [0.015, 0.015 + 0.004 * (k - 2.5)], b]), 1e-3)
        truth = 1.0 / (1.0 + np.exp((np.hypot(P[:, 0] - 0.015, P[:, 1] - 0.015) - 0.006) / 4e-4))
        off = 0.4 * (k % 3 - 1)
        out.append((P, truth + 0.02 * rng.normal(size=len(P)) + off, off))
    return out


def test_slide_offsets_are_removed_and_the_gp_gets_them_in_its_own_order() -> None:
    gp = GaussianProcess(GPHyperparameters(lengthscale=2.5e-3, noise_std=0.05), grid=WS.grid, mean="zero", bounds=WS.bounds)
    sd = SlideDrift()
    offs = []
    rng = np.random.default_rng(3)
    for P, v, off in _slides():
        perm = rng.permutation(len(P))  # a GP may store a batch in another order
        gp.add(P[perm], v[perm])
        sd.told(P, v, gp_points=gp.X[-len(P):], gp_values=gp.y[-len(P):])
        offs.append(np.full(len(P), off))
    fit = sd.refit(gp)
    assert fit is not None and fit.model != "none" and sd.corrected
    # every GP target is its own sample's reading minus that sample's baseline
    corrected = fit.corrected(sd.values)
    P_all = np.vstack([p for p, _, _ in _slides()])
    for x, yg in zip(gp.X[::17], gp.y[::17], strict=True):
        i = int(np.argmin(np.hypot(*(P_all - x).T)))
        assert yg == corrected[i]
    # the offsets are removed up to one common level
    resid = fit.baseline - np.concatenate(offs)
    assert np.std(resid) < 0.05 < np.std(np.concatenate(offs))


class _Flat:
    """A probe reading 1.0 in contact, NaN out of contact (every third key)."""

    def read(self, *, key: int | None = None) -> ProbeReading:
        return ProbeReading(value=float("nan") if key is not None and key % 3 == 2 else 1.0, deflection=0.0)


def test_drifting_sensor_starts_a_slide_with_each_contact_and_adds_the_drift() -> None:
    pos = [np.zeros(3)]
    drift = ProbeDrift("ramp", 0.5, seed=2)
    s = DriftingSensor(_Flat(), drift, lambda: pos[0], slide_length=0.01)
    got = []
    for key in range(8):
        pos[0] = pos[0] + np.array([1e-3, 0.0, 0.0])
        got.append((s.read(key=key).value, s.slide, s.along))
    # keys 2 and 5 are out of contact: slides 0 (keys 0-1), 1 (3-4), 2 (6-7)
    assert [g[1] for g in got if np.isfinite(g[0])] == [0, 0, 1, 1, 2, 2]
    assert [round(g[2], 6) for g in got if np.isfinite(g[0])] == [0.0, 0.001] * 3
    want = 1.0 + drift.offsets([0, 0, 1, 1, 2, 2], [0.0, 0.001] * 3, length=0.01)
    assert np.allclose([g[0] for g in got if np.isfinite(g[0])], want)
    s.new_slide()
    pos[0] = pos[0] + 1e-3
    s.read(key=9)
    assert s.slide == 3 and s.along == 0.0
    assert not hasattr(s, "poll")  # a sensor without poll stays one


def _sliding_session(option: bool, drift: ProbeDrift) -> Session:
    """Batches slid from the probe's position through the tour's points (a sample per
    mm, each batch one slide), read on a 20 x 20 mm disk phantom with ``drift``."""
    ws = Workspace(0.02, 0.02, (0.0, 0.0), 30, 30)
    tissue = SigmoidTissue(Shape.disk((0.01, 0.01), area=0.5e-4), ws, noise=0.02)
    sess = Session(ws, SessionConfig(level=LevelConfig(alpha=0.7), n_initial=9, initial="grid", iterations=3, batch_size=5,
                                     model=ModelConfig(drift=option)))
    rng = np.random.default_rng(0)
    k = 0
    while not sess.done:
        plan = sess.ask()
        way = plan.points if plan.start is None else np.vstack([plan.start, plan.points])
        P = np.clip(sample_path(way, 1e-3), 0.0, 0.02)
        along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P, axis=0).T))])
        sess.tell(P, tissue.measure(P, rng) + drift.offsets(np.full(len(P), k), along), complete=True)
        k += 1
    return sess


def test_a_sliding_session_without_drift_chooses_none_and_equals_the_session_without_the_model() -> None:
    plain, model = _sliding_session(False, ProbeDrift()), _sliding_session(True, ProbeDrift())
    sd = model.slide_drift
    assert plain.slide_drift is None and sd is not None and len(sd.seconds) == 3  # after each batch but the first
    assert [h["drift"] for h in model.history] == [None, "none", "none", "none"] and not sd.corrected
    assert np.array_equal(model.gp.X, plain.gp.X) and np.array_equal(model.gp.grid_mean, plain.gp.grid_mean)
    drifted = _sliding_session(True, ProbeDrift("row", 0.3, seed=1))
    assert drifted.slide_drift is not None and drifted.slide_drift.corrected
    assert not np.array_equal(drifted.gp.y, drifted.slide_drift.values)  # the GP holds the corrected readings
