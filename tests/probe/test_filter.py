"""The NaN-skipping 50-sample moving average."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.probe.filter import MovingAverage, moving_average
from palpate.probe.flags import SampleFlag


def test_matches_convolution_on_clean_data() -> None:
    x = np.random.default_rng(0).normal(size=500).cumsum()
    y = moving_average(x, 50)
    ref = np.convolve(x, np.ones(50) / 50, mode="valid")
    np.testing.assert_allclose(y[49:], ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(y[:49], np.cumsum(x[:49]) / np.arange(1, 50), atol=1e-9)


@pytest.mark.hazard("P5")
def test_one_nan_does_not_poison_fifty_outputs() -> None:
    x = np.arange(200, dtype=float)
    x[100] = np.nan
    y, flags = MovingAverage(50).process(x)
    assert np.isnan(y[100]) and np.isfinite(np.delete(y, 100)).all()
    # Output 120 averages the last 50 valid inputs: 70..119 without 100, plus 69.
    valid = [v for v in range(69, 121) if v != 100]
    assert y[120] == np.mean(valid[-50:])
    assert np.all(flags[:49] == SampleFlag.FILTER_WARMUP) and not flags[49:].any()


@pytest.mark.hazard("P5")
@given(
    st.lists(st.floats(-1e4, 1e4) | st.just(float("nan")), min_size=1, max_size=300),
    st.lists(st.integers(1, 70), min_size=1, max_size=8),
)
@settings(max_examples=150, deadline=None)
def test_chunked_equals_one_shot(values: list[float], cuts: list[int]) -> None:
    x = np.array(values)
    whole, wf = MovingAverage(50).process(x)
    ma = MovingAverage(50)
    parts, flags, i, k = [], [], 0, 0
    while i < x.size:
        c = cuts[k % len(cuts)]
        y, f = ma.process(x[i : i + c])
        parts.append(y)
        flags.append(f)
        i += c
        k += 1
    np.testing.assert_allclose(np.concatenate(parts), whole, rtol=1e-12, atol=1e-8)
    np.testing.assert_array_equal(np.concatenate(flags), wf)
