"""P3 counted: drops, duplicates, swapped neighbours and counter wraps injected into a
300 Hz frame stream; the parser must detect exactly what was injected."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.probe.frames import FrameParser, format_banner, format_sample

pytestmark = pytest.mark.hazard("P3")


def _inject(n: int, start: int, rng: np.random.Generator, p_drop: float, p_dup: float, p_swap: float) -> tuple[list[int], dict[str, int]]:
    """Wire seqs of ``n`` samples from ``start`` (wrapping at 65536) with faults injected.

    Each sample is sent normally, dropped, sent twice, or swapped with the next one (the
    later frame arrives first, so the earlier one comes out of order and is lost). The
    first and the last sample are always sent: a drop there is undetectable by design.
    Returns the seqs as sent and the injected counts: ``lost`` (dropped + late) frames,
    ``late`` frames, ``duplicates``.
    """
    out: list[int] = []
    inj = {"lost": 0, "late": 0, "duplicates": 0}
    i = 0
    while i < n:
        seq = (start + i) & 0xFFFF
        u = rng.random()
        if i == 0 or i >= n - 2:
            out.append(seq)
        elif u < p_drop:
            inj["lost"] += 1
        elif u < p_drop + p_dup:
            out += [seq, seq]
            inj["duplicates"] += 1
        elif u < p_drop + p_dup + p_swap:
            out += [(seq + 1) & 0xFFFF, seq]
            inj["lost"] += 1
            inj["late"] += 1
            i += 1
        else:
            out.append(seq)
        i += 1
    return out, inj


def _parse(seqs: list[int], chunk: int) -> FrameParser:
    p = FrameParser()
    p.feed(format_banner())
    data = b"".join(format_sample(s, k * 3333, 100 + k % 7) for k, s in enumerate(seqs))
    for i in range(0, len(data), chunk):
        p.feed(data[i : i + chunk])
    return p


def _check(reliability, seqs: list[int], inj: dict[str, int], chunk: int, seed: int | None) -> None:  # type: ignore[no-untyped-def]
    s = _parse(seqs, chunk).stats
    reliability.record("stream_integrity", "gaps_detected", s.missing, of=inj["lost"], seed=seed)
    reliability.record("stream_integrity", "duplicates_dropped", s.rejected_frames.get("duplicate", 0), of=inj["duplicates"], seed=seed)
    assert s.missing == inj["lost"]  # gaps counted, never interpolated
    assert s.rejected_frames.get("duplicate", 0) == inj["duplicates"]
    assert s.rejected_frames.get("out_of_order", 0) == inj["late"]
    assert s.frames == len(seqs) - inj["duplicates"] - inj["late"]


def test_one_drop_in_fifty_duplicates_swaps_and_wraps_over_100_s(reliability) -> None:  # type: ignore[no-untyped-def]
    seed = 30_003
    rng = np.random.default_rng(seed)
    seqs, inj = _inject(30_000, 50_000, rng, 0.02, 0.01, 0.005)  # wraps at sample 15,536
    assert seqs.index(0) > 0 and inj["lost"] > 500 and inj["duplicates"] > 200 and inj["late"] > 100
    _check(reliability, seqs, inj, 997, seed)


@given(
    st.integers(2, 600),
    st.integers(0, 65535),
    st.integers(0, 2**32 - 1),
    st.tuples(st.floats(0, 0.3), st.floats(0, 0.3), st.floats(0, 0.3)),
    st.integers(1, 400),
)
@settings(max_examples=60, deadline=None)
def test_any_mix_of_injected_faults_is_detected_exactly(
    reliability, n: int, start: int, seed: int, p: tuple[float, float, float], chunk: int  # type: ignore[no-untyped-def]
) -> None:
    seqs, inj = _inject(n, start, np.random.default_rng(seed), *p)
    _check(reliability, seqs, inj, chunk, seed)
