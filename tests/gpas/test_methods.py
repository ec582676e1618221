"""Method presets, paired comparisons and a small end-to-end comparison against ILS-UCB."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.experiments.compare import paired
from palpate.experiments.trial import TrialSpec, run_trial
from palpate.gpas import LevelConfig, ModelConfig, SessionConfig, StopConfig
from palpate.gpas.levels import LevelFallbackWarning
from palpate.gpas.methods import METHODS, SIMULATOR_LEVEL, get_method, method_config


def test_the_presets() -> None:
    assert set(METHODS) == {"adaptive", "evr", "ucb", "ils-ucb", "plateau", "plateau-trend", "known-level",
                            "plateau-ils-ucb"}
    with pytest.raises(ConfigError, match="unknown method"):
        get_method("magic")


@pytest.mark.parametrize("name", ["evr", "ucb", "ils-ucb"])
def test_thesis_presets_are_the_thesis_protocol(name: str) -> None:
    assert method_config(name) == SessionConfig(algorithm=name)
    assert get_method(name).confidence.kernels is None


def test_plateau_presets() -> None:
    plateau = method_config("plateau")
    assert plateau.algorithm == "evr:2,misclassification" and plateau.level == LevelConfig(rule="plateau")
    assert plateau.model == ModelConfig(kernel="se", lengthscale=3.5e-3, kernel_select=("se", "matern52"))
    assert plateau.interior_per_batch == 2 and plateau.region_needs_support
    assert method_config("plateau-ils-ucb") == SessionConfig(**{**_fields(plateau), "algorithm": "evr:2,ils-ucb"})
    trend = method_config("plateau-trend")
    assert trend.model.trend and trend.model.gp_mean == "linear" and _fields(trend) == {**_fields(plateau), "model": trend.model}
    known = method_config("known-level")
    assert known.level == LevelConfig(rule="known", known=SIMULATOR_LEVEL) and not get_method("known-level").data_driven
    for name in ("plateau", "plateau-trend", "known-level", "plateau-ils-ucb"):
        assert get_method(name).confidence.kernels == ("matern32",)
        assert get_method(name).confidence.delta == 0.05 and get_method(name).confidence.radius == 2.0


def _fields(cfg: SessionConfig) -> dict[str, object]:
    return {k: getattr(cfg, k) for k in cfg.__dataclass_fields__}


def test_method_config_on_a_base_keeps_the_protocol() -> None:
    base = SessionConfig(iterations=3, batch_size=6, seed=9, stop=StopConfig(budget=20),
                         model=ModelConfig(lengthscale=3e-3, noise_std=0.1, kernel="matern52"), level=LevelConfig(alpha=0.4))
    cfg = method_config("plateau", base)
    assert (cfg.iterations, cfg.batch_size, cfg.seed, cfg.stop) == (3, 6, 9, StopConfig(budget=20))
    assert cfg.model.noise_std == 0.1 and cfg.level.alpha == 0.4  # the base's
    assert cfg.model.kernel == "se" and cfg.model.lengthscale == 3.5e-3 and cfg.level.rule == "plateau"  # the method's
    thesis = method_config("ils-ucb", base)
    assert thesis == base  # the thesis preset sets nothing beyond the defaults
    assert method_config("ils-ucb:2,straddle", base) == SessionConfig(**{**_fields(base), "algorithm": "ils-ucb:2,straddle"})


def test_paired_hand_values() -> None:
    p = paired([1.0, 2.0, 3.0], [2.0, 2.0, 5.0])
    assert p.wins == 1 + 0 + 1
    assert p.mean_diff == pytest.approx(-1.0)
    assert p.stderr_diff == pytest.approx(np.std([-1, 0, -2], ddof=1) / np.sqrt(3))


def _errors(method: str, tumor: str, noise: float, seeds: list[int], **kw: object) -> list[float]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LevelFallbackWarning)
        return [run_trial(TrialSpec.for_method(method, tumor=tumor, noise=noise, seed=s, **kw)).error_percent for s in seeds]


@pytest.mark.slow
def test_plateau_beats_ils_ucb_end_to_end() -> None:
    seeds = [11, 12, 13]
    base = _errors("ils-ucb", "horseshoe", 0.01, seeds)
    new = _errors("plateau", "horseshoe", 0.01, seeds)
    assert np.mean(new) < 0.25
    assert np.mean(new) < np.mean(base)


@pytest.mark.slow
@pytest.mark.long
def test_plateau_beats_ils_ucb_at_10_percent_noise_trial_by_trial() -> None:
    """Paired wins at 10 % noise (the interior samples pin the plateau level there)."""
    seeds = [31, 32, 33]
    base = _errors("ils-ucb", "disk", 0.1, seeds)
    new = _errors("plateau", "disk", 0.1, seeds)
    assert np.mean(new) < 0.5
    assert sum(n < b for n, b in zip(new, base, strict=True)) >= 2


@pytest.mark.slow
def test_trend_model_survives_a_100_percent_bias() -> None:
    errs = _errors("plateau-trend", "disk", 0.0, [21, 22], bias=1.0)
    assert max(errs) < 0.4
