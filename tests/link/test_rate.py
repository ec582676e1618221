"""P3 rate monitor: the simulated firmware at 200, 300 and 400 Hz (device timestamps)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from palpate.errors import ConfigError, ProbeError
from palpate.probe.flags import EXCLUDED, SampleFlag
from palpate.probe.rate import RateMonitor
from palpate.probe.simulated import PalpModel, SimulatedPalp, SimulatedProbe

pytestmark = pytest.mark.hazard("P3")


def _stream(device: SimulatedPalp, seconds: float, block: int = 30) -> tuple[SimulatedProbe, np.ndarray, np.ndarray]:
    """Read ``seconds`` of device time through the sim:// backend, not paced in real time."""
    probe = SimulatedProbe(device, realtime=False, block=block)
    t: list[float] = []
    flags: list[int] = []
    with probe:
        while not t or t[-1] < seconds:
            r = probe.read()
            t += r.t_s.tolist()
            flags += r.flags.tolist()
    return probe, np.asarray(t), np.asarray(flags)


def test_300_hz_raises_no_alarm() -> None:
    probe, _, flags = _stream(SimulatedPalp(rng=1), 3.0)
    s = probe.stats.rate
    assert s is not None
    assert s.state == "ok" and not s.alarm and s.alarms == 0 and s.first_alarm_s is None
    assert s.rate_hz == pytest.approx(300.0, rel=1e-3)
    assert 299.0 < s.min_hz <= s.max_hz < 301.0
    assert not np.any(flags & SampleFlag.RATE_ALARM)


def test_300_hz_with_one_frame_in_50_dropped_raises_no_alarm(reliability) -> None:  # type: ignore[no-untyped-def]
    probe, _, _ = _stream(SimulatedPalp(rng=2, dropout=0.02), 3.0)
    s = probe.stats.rate
    sent = probe.device.sent_seq  # no wrap in 3 s: seq = sample index
    injected = sent[-1] - sent[0] + 1 - len(sent)  # drops between the first and last frame sent
    reliability.record("stream_integrity", "gaps_detected", probe.stats.missing, of=injected, seed=2)
    assert s is not None and s.alarms == 0
    assert probe.stats.missing > 0


@pytest.mark.parametrize("rate, state", [(200.0, "low"), (400.0, "high")])
def test_a_firmware_at_the_wrong_rate_alarms_after_one_window(rate: float, state: str) -> None:
    probe, t, flags = _stream(SimulatedPalp(model=PalpModel(rate_hz=rate), rng=3), 2.0)
    s = probe.stats.rate
    assert s is not None
    assert s.alarm and s.state == state and s.alarms == 1
    assert s.rate_hz == pytest.approx(rate, rel=1e-3)
    # Raised at the first sample after warm-up (one window of device time).
    assert s.first_alarm_s is not None
    assert s.window_s <= s.first_alarm_s <= s.window_s + 1.0 / rate
    alarmed = (flags & SampleFlag.RATE_ALARM) != 0
    assert alarmed[t >= s.first_alarm_s].all() and not alarmed[t < s.first_alarm_s].any()
    # Informational: the samples are still measurements; the consumer decides.
    assert not (SampleFlag.RATE_ALARM & EXCLUDED)
    with pytest.raises(ProbeError, match=f"sample rate {rate:.1f} Hz is outside 270-330 Hz"):
        probe.rate_monitor.check()


@pytest.mark.parametrize("rate", [200.0, 400.0])
def test_alarm_latency_after_a_rate_step_is_within_the_documented_bound(rate: float, reliability) -> None:  # type: ignore[no-untyped-def]
    """The firmware runs at 300 Hz for 600 samples (2 s), then at ``rate``."""
    k = 600
    probe, t, flags = _stream(SimulatedPalp(rng=4, rate_steps={k: rate}), 4.0)
    s = probe.stats.rate
    assert s is not None and s.alarms == 1 and s.alarm
    t_change = 2.0
    latency = s.first_alarm_s - t_change  # type: ignore[operator]
    m = probe.rate_monitor
    bound = m.tolerance * m.nominal_hz / abs(rate - m.nominal_hz) * m.window_s
    reliability.record("stream_integrity", "rate_alarm_latency", latency, limit=bound + 2.0 / rate, cls=f"{rate:.0f} Hz", seed=4)
    assert 0 < latency <= bound + 2.0 / rate, f"alarm latency {latency * 1e3:.1f} ms (bound {bound * 1e3:.1f} ms)"
    assert not ((flags & SampleFlag.RATE_ALARM) != 0)[t < t_change].any()


def test_the_alarm_clears_when_the_rate_returns_and_counts_events() -> None:
    m = RateMonitor()
    t = np.concatenate([np.arange(300) / 300, 1 + np.arange(200) / 200, 2 + np.arange(600) / 300])
    mask = np.concatenate([m.update(t[i : i + 17]) for i in range(0, t.size, 17)])
    s = m.status()
    assert s.alarms == 1 and not s.alarm and s.state == "ok"
    assert mask.any() and not mask[-100:].any()


def test_chunking_does_not_change_the_result() -> None:
    t = np.cumsum(np.random.default_rng(0).uniform(1 / 450, 1 / 180, 2000))
    a, b = RateMonitor(), RateMonitor()
    ma = a.update(t)
    mb = np.concatenate([b.update(t[i : i + 7]) for i in range(0, t.size, 7)])
    assert np.array_equal(ma, mb)
    assert a.status() == b.status()


@pytest.mark.parametrize(
    "kw", [dict(nominal_hz=0.0), dict(nominal_hz=math.nan), dict(tolerance=0.0), dict(tolerance=1.0), dict(window_s=0.001)]
)
def test_bad_monitor_settings_are_refused(kw: dict) -> None:
    with pytest.raises(ConfigError, match="RateMonitor"):
        RateMonitor(**kw)
