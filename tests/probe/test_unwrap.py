"""Pole-pair unwrapping, count validation and stuck detection."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.errors import ConfigError
from palpate.probe.flags import SampleFlag
from palpate.probe.unwrap import StuckDetector, Unwrapper, unwrap_counts, valid_counts

# True paths: a start inside pole pair 0 and steps the +-4000 rule resolves exactly
# anywhere (|step| <= 95 counts), long enough to cross many pole pairs either way.
paths = st.tuples(
    st.integers(0, 4095),
    st.lists(st.integers(-95, 95), min_size=1, max_size=400),
    st.lists(st.sampled_from([-95, 95]), min_size=0, max_size=300),
)


def _true_path(start: int, steps: list[int], runs: list[int]) -> np.ndarray:
    return start + np.cumsum(np.array([0] + steps + runs, dtype=np.int64))


@pytest.mark.hazard("P6")
@given(paths)
@settings(max_examples=200, deadline=None)
def test_unwrap_is_exact_across_any_number_of_crossings(
    p: tuple[int, list[int], list[int]],
) -> None:
    true = _true_path(*p)
    raw = np.mod(true, 4096)
    u = unwrap_counts(raw, max_jump=None)
    # Pole pair 0 contains the start, so the unwrapped path equals the true one.
    np.testing.assert_array_equal(u, true - 4096 * (true[0] // 4096))


@given(paths, st.lists(st.integers(1, 60), min_size=1, max_size=10))
@settings(max_examples=150, deadline=None)
def test_unwrap_chunked_equals_one_shot(
    p: tuple[int, list[int], list[int]], cuts: list[int]
) -> None:
    raw = np.mod(_true_path(*p), 4096)
    whole, wflags = Unwrapper().process(raw)
    uw = Unwrapper()
    parts, pflags, i = [], [], 0
    for c in cuts * 50:
        if i >= raw.size:
            break
        u, f = uw.process(raw[i : i + c])
        parts.append(u)
        pflags.append(f)
        i += c
    if i < raw.size:
        u, f = uw.process(raw[i:])
        parts.append(u)
        pflags.append(f)
    np.testing.assert_array_equal(np.concatenate(parts), whole)
    np.testing.assert_array_equal(np.concatenate(pflags), wflags)


@pytest.mark.hazard("P6")
@given(st.integers(0, 95), st.integers(0, 95))
def test_jumps_right_at_the_threshold(lo: int, hi_off: int) -> None:
    # +4000 and -4000 exactly: no wrap.
    a, b = lo, lo + 4000
    if b <= 4095:
        np.testing.assert_array_equal(unwrap_counts([a, b], max_jump=None), [a, b])
        np.testing.assert_array_equal(unwrap_counts([b, a], max_jump=None), [b, a])
    # +4001 and -4001: a wrap (down, then up).
    c = lo + 4001
    if c <= 4095:
        np.testing.assert_array_equal(unwrap_counts([lo, c], max_jump=None), [lo, c - 4096])
        np.testing.assert_array_equal(unwrap_counts([c, lo], max_jump=None), [c, lo + 4096])


@pytest.mark.hazard("P6")
def test_repeated_wraps_both_ways() -> None:
    raw = [4090, 5, 4090, 5, 10, 4095, 0, 4095]
    np.testing.assert_array_equal(
        unwrap_counts(raw), [4090, 4101, 4090, 4101, 4106, 4095, 4096, 4095]
    )


@pytest.mark.hazard("P5")
@pytest.mark.parametrize("bad", [-1, 4096, 65535, 3.5, np.nan, np.inf, -np.inf])
def test_invalid_counts_rejected_before_unwrap(bad: float) -> None:
    raw = np.array([4090.0, bad, 5.0, 10.0])
    uw = Unwrapper()
    u, flags = uw.process(raw)
    assert np.isnan(u[1]) and flags[1] & SampleFlag.INVALID_COUNT
    np.testing.assert_array_equal(u[[0, 2, 3]], [4090, 4101, 4106])
    assert uw.pole_pair == 1


@pytest.mark.hazard("P5")
def test_boundary_counts_are_valid() -> None:
    ints, ok = valid_counts([0, 4095, 0.0, 4095.0])
    assert ok.all() and list(ints) == [0, 4095, 0, 4095]


@pytest.mark.hazard("P6")
def test_implausible_jump_is_flagged_and_counter_unchanged() -> None:
    raw = [2000, 2010, 3100, 2020, 2030]  # a 1090-count spike: ~0.53 mm in 3.3 ms
    u, flags = Unwrapper(max_jump=1000).process(raw)
    assert flags[2] & SampleFlag.IMPLAUSIBLE_JUMP and np.isnan(u[2])
    np.testing.assert_array_equal(u[[0, 1, 3, 4]], [2000, 2010, 2020, 2030])
    # A jump of 3440 counts is neither a step nor a crossing: excluded, not wrapped.
    u, flags = Unwrapper(max_jump=1000).process([50, 60, 3500, 70])
    assert flags[2] & SampleFlag.IMPLAUSIBLE_JUMP
    np.testing.assert_array_equal(u[[0, 1, 3]], [50, 60, 70])


@pytest.mark.hazard("P6")
def test_too_many_implausible_samples_lose_the_unwrap() -> None:
    uw = Unwrapper(max_jump=1000, max_consecutive_rejects=5)
    _, flags = uw.process([100] + [2000] * 10)
    assert uw.lost
    assert np.all(flags[6:] & SampleFlag.UNWRAP_LOST)
    _, later = uw.process([2000, 2001])
    assert np.all(later & SampleFlag.UNWRAP_LOST)
    uw.reset()
    u, f = uw.process([2000, 2001])
    assert not uw.lost and list(u) == [2000, 2001] and not f.any()


def test_unwrapper_validates_options() -> None:
    with pytest.raises(ConfigError, match="max_jump"):
        Unwrapper(max_jump=5000)
    with pytest.raises(ConfigError, match="threshold"):
        Unwrapper(threshold=4096)


@pytest.mark.hazard("P7")
def test_stuck_detector_across_chunks() -> None:
    det = StuckDetector(run=300)
    a = det.process(np.full(200, 1234))
    b = det.process(np.full(200, 1234))
    assert not a.any()
    assert not b[:99].any() and np.all(b[99:] == SampleFlag.STUCK)
    c = det.process([1235, 1234])
    assert not c.any()


def test_noisy_signal_is_not_stuck(model, calibration) -> None:  # type: ignore[no-untyped-def]
    raw = model.raw_counts(np.full(3000, 2e-3), np.random.default_rng(0))
    assert not StuckDetector().process(raw).any()


def test_noisy_tip_dithering_at_a_pole_pair_edge_is_tracked() -> None:
    # 12.9 um = 26 counts of white noise on a tip resting right at a pole-pair edge: the
    # bare rule misses crossings; the guarded unwrapper rejects and re-anchors instead.
    rng = np.random.default_rng(0)
    true = np.rint(4096 + 30 + rng.normal(0, 26.4, 30_000)).astype(np.int64)
    true[0] = 4096 + 30
    raw = np.mod(true, 4096)
    uw = Unwrapper(initial_pole_pair=1)
    u, flags = uw.process(raw)
    ok = np.isfinite(u)
    assert not uw.lost and ok.mean() > 0.99
    np.testing.assert_array_equal(u[ok], true[ok])  # every accepted sample is exact
    bare = unwrap_counts(raw, max_jump=None, initial_pole_pair=1)
    assert np.any(bare != true)  # ...which the bare thesis rule is not


@pytest.mark.hazard("P6")
def test_exactly_4000_with_the_plausibility_bound_is_excluded_not_wrapped() -> None:
    u, flags = Unwrapper().process([50, 4050, 60])
    assert flags[1] & SampleFlag.IMPLAUSIBLE_JUMP and list(u[[0, 2]]) == [50, 60]
