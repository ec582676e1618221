"""The drift-aware model in a live sliding session: a drifting probe on the simulated dVRK.

The probe's readings carry a known drift through the sensor interface a real probe is
read through (:class:`palpate.probe.drift.DriftingSensor`, a new slide with each batch);
the session with ``model.drift`` fits the model on the slides after every batch and
holds the drift-corrected readings.
"""

from __future__ import annotations

import numpy as np
import pytest

from palpate.gpas import LevelConfig, ModelConfig, Session, SessionConfig
from palpate.gpas.config import apply_overrides
from palpate.probe.drift import DriftingSensor, ProbeDrift
from palpate.robot import PalpationController, SafetyLimits
from palpate.runs.palpation import adaptive_palpation
from tests.robot.world import make_world


def _run(drift: ProbeDrift | None, option: bool, *, iterations: int, seed: int = 0) -> tuple[Session, float]:
    """A sliding session of ``iterations`` batches of 5 on the 20 x 20 mm world; the
    boundary error (% of the workspace) it ends with."""
    w = make_world(seed=seed)
    ctrl, on_batch = w.controller, None
    if drift is not None:
        sensor = DriftingSensor(w.probe, drift, w.robot.true_position, slide_length=0.04)
        ctrl = PalpationController(w.robot, sensor, w.registration.plane, w.workspace, SafetyLimits.thesis())

        def on_batch(_: Session) -> None:
            sensor.new_slide()

    cfg = SessionConfig(level=LevelConfig(alpha=0.7), n_initial=9, initial="grid", iterations=iterations, batch_size=5,
                        model=ModelConfig(drift=option))
    sess = Session(w.workspace, cfg)
    adaptive_palpation(sess, ctrl, depth=3e-3, on_batch=on_batch)
    return sess, float(sess.metrics(w.shape).error_percent)


@pytest.mark.long
def test_without_drift_the_model_chooses_none_and_the_session_is_unchanged() -> None:
    plain, e0 = _run(None, False, iterations=2)
    with_model, e1 = _run(None, True, iterations=2)
    sd = with_model.slide_drift
    assert sd is not None and sd.fit is not None and len(sd.seconds) == 2  # refitted after each batch but the first
    assert [h["drift"] for h in with_model.history[1:]] == ["none"] * 2 and not sd.corrected
    assert np.array_equal(with_model.gp.X, plain.gp.X) and np.array_equal(with_model.gp.y, plain.gp.y)
    assert np.array_equal(with_model.gp.grid_mean, plain.gp.grid_mean) and e0 == e1
    assert apply_overrides(SessionConfig(), ["model.drift=true"]).model.drift is True


@pytest.mark.long
@pytest.mark.parametrize("seed", [0, 1])
def test_whole_slide_offsets_are_removed_in_a_live_session(seed: int) -> None:
    _, e_clean = _run(None, False, iterations=10, seed=seed)
    drift = ProbeDrift("row", 0.3, seed=seed)
    _, e_raw = _run(drift, False, iterations=10, seed=seed)
    sess, e_model = _run(drift, True, iterations=10, seed=seed)
    assert sess.slide_drift is not None and sess.slide_drift.fit is not None
    assert sess.slide_drift.fit.model != "none" and sess.slide_drift.corrected
    assert e_raw > 2 * e_clean  # the drift matters
    assert e_model < 0.65 * e_raw
    assert e_model < 1.6 * e_clean + 0.5
