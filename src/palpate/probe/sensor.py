"""The PALP probe as the robot's :class:`~palpate.probe.sensor.Sensor`.

:class:`PalpSensor` wraps a live or simulated :class:`~palpate.probe.device.Probe` (its
calibration is the probe's chain's) and gives the
:class:`~palpate.robot.safety.PalpationController` what it reads at each sample point::

    ProbeReading(value=<stiffness reading>, deflection=<metres>, raw=<raw count>)

**How the stiffness value is derived.** In the thesis's sliding palpation the robot
holds the probe at a commanded indentation below the registered surface and slides it;
the tip's deflection ``delta_p`` is proportional to the contact force
(``F = k delta_p``), so under the same indentation a stiffer spot (a buried inclusion)
pushes the tip further in: a larger deflection. ``value`` is therefore the tip
deflection at the commanded indentation, in metres, of the latest usable sample (the
chain's 50-sample moving average, i.e. about 167 ms of the 300 Hz stream, a lag of about
0.4 mm of travel at 5 mm/s), minus the :meth:`PalpSensor.tare` baseline; with
``value="force"`` it is the chain's force ``k delta_p`` in newtons instead (no tare).
Larger is stiffer either way, which is all the GP and the level set need.

**Faults.** Everything the controller must stop on is raised as
:class:`~palpate.errors.ProbeError` (or its subclass
:class:`~palpate.errors.ProbeTimeout`), which the controller turns into a safe stop and
:class:`~palpate.errors.ProbeLost` (requirement P4):

* silence: no sample within ``silence_timeout_s`` (default 0.1 s, 30 samples; the
  stream open but quiet, or a transport returning ``b''``) -> ``ProbeTimeout``;
* loss: the port vanished (EIO, closed socket) -> ``ProbeError`` from the probe;
* flags: a sample at the hard stop (``SATURATED``, hazard H1), ``OUT_OF_RANGE``,
  ``UNWRAP_LOST``, ``STUCK`` or ``SENSOR_FAULT`` (the encoder does not answer, the I2C
  bus hung, a parity error or CORDIC overflow) -> ``ProbeError("probe_fault: ...")``; more than
  ``max_invalid_fraction`` of the last ``invalid_window`` samples excluded (out of
  field, implausible jumps, invalid counts: P7) -> ``ProbeError("probe_fault: ...")``;
* rate: the stream's :class:`~palpate.probe.rate.RateMonitor` alarm (P3), when
  ``fault_on_rate_alarm``.

The controller calls :meth:`PalpSensor.poll` before every servo step, so the stream is
watched continuously while sliding, and each poll waits for at least one new sample:
the control loop cannot run ahead of a silent probe.
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError, ProbeError
from palpate.probe.device import Probe, Readings, ReconnectAttempt, ReconnectPolicy
from palpate.probe.flags import EXCLUDED, SampleFlag, describe_flags
from palpate.probe.frames import StreamStats
from palpate.probe.spec import DETECTION_SIGMAS, NOISE_SIGMA_M, SAMPLE_RATE_HZ, SPRING_RATE_N_PER_M
from palpate.probe.urls import open_probe
from palpate.tissue.model import Tissue
from palpate.tissue.plane import TissuePlane

__all__ = ["ProbeReading", "Sensor", "TissueProbe", "PalpSensor", "FATAL_FLAGS", "PROBE_NOISE", "CONTACT_THRESHOLD"]

F64 = NDArray[np.float64]

#: Baseline noise of the PALP probe's deflection (thesis Table 2.1), metres.
PROBE_NOISE = NOISE_SIGMA_M
#: Contact threshold: 4 sigma above baseline, about 52 um (thesis section 2.1), metres.
CONTACT_THRESHOLD = DETECTION_SIGMAS * NOISE_SIGMA_M

#: Flags that stop the run at once (hazards H1 and H5).
FATAL_FLAGS = int(SampleFlag.SATURATED | SampleFlag.OUT_OF_RANGE | SampleFlag.UNWRAP_LOST | SampleFlag.STUCK | SampleFlag.SENSOR_FAULT)


@dataclass(frozen=True)
class ProbeReading:
    """One probe sample: ``value`` the stiffness reading (the tissue's units, larger =
    stiffer), ``deflection`` the tip deflection in metres, ``raw`` the raw sample if the
    probe gives one (None otherwise), ``force`` the contact force in newtons (None: the
    reader takes the deflection times the PALP's spring rate)."""

    value: float
    deflection: float
    raw: float | None = None
    force: float | None = None


@runtime_checkable
class Sensor(Protocol):
    """A palpation probe: ``read()`` one sample where the tool tip is now.

    ``key`` identifies the sample within a session; a simulated probe derives its noise
    from it, so a resumed session re-measures exactly; a real probe ignores it.
    """

    def read(self, *, key: int | None = None) -> ProbeReading: ...


class _HasTruePosition(Protocol):
    def true_position(self) -> F64: ...


class TissueProbe:
    """A probe on a :class:`~palpate.robot.sim.SimulatedRobot` reading a ``Tissue``.

    The reading is ``tissue.measure`` at the tip's true position projected on the
    phantom's ``plane`` (the tissue's own coordinates); the deflection is
    ``compliance * depth`` plus Gaussian noise of ``deflection_noise`` metres (12.9 um,
    the PALP probe's), and zero out of contact. ``seed`` and the sample ``key`` fix the
    noise of each sample.

    ``filter_window`` > 1 reproduces the probe's moving average (50 samples at
    ``rate_hz`` = 300 Hz on the PALP): the noise-free part of the reading is the mean of
    the tissue over the tip's positions at ``t - k / rate_hz``, ``k = 0 .. window - 1``,
    interpolated from the positions :meth:`poll` recorded (the controller polls before
    every servo step), so a reading lags the tip by
    :func:`palpate.probe.lag.filter_lag` seconds, as on the real probe; the noise is
    that of one reading.
    """

    def __init__(
        self,
        robot: _HasTruePosition,
        plane: TissuePlane,
        tissue: Tissue,
        *,
        compliance: float = 0.5,
        deflection_noise: float = PROBE_NOISE,
        seed: int = 0,
        filter_window: int = 1,
        rate_hz: float = SAMPLE_RATE_HZ,
    ) -> None:
        if not (0 < compliance <= 1):
            raise ConfigError(f"compliance must be in (0, 1]; got {compliance!r}")
        if not (deflection_noise >= 0 and math.isfinite(deflection_noise)):
            raise ConfigError(f"deflection_noise must be >= 0 metres; got {deflection_noise!r}")
        if not (isinstance(filter_window, int) and not isinstance(filter_window, bool) and filter_window >= 1):
            raise ConfigError(f"filter_window must be an integer >= 1 samples; got {filter_window!r}")
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
            raise ConfigError(f"rate_hz must be a positive number of Hz; got {rate_hz!r}")
        self.robot = robot
        self.plane = plane
        self.tissue = tissue
        self.compliance = float(compliance)
        self.deflection_noise = float(deflection_noise)
        self.seed = int(seed)
        self.filter_window = int(filter_window)
        self.rate_hz = float(rate_hz)
        self._count = 0
        self._history: collections.deque[tuple[float, F64]] = collections.deque(maxlen=256)
        self._last_t: float | None = None

    def poll(self) -> None:
        """Record where the tip is now (the filter's history); no-op without a filter.

        The controller polls before each servo step: the position seen then was reached
        by the previous step, so it is stamped with the previous poll's (or read's) time.
        """
        if self.filter_window > 1:
            self._remember(reached_before=True)

    def _remember(self, *, reached_before: bool = False) -> F64:
        now = getattr(self.robot, "now", None)
        pos = np.asarray(self.robot.true_position(), dtype=np.float64)
        if callable(now):
            t_now = float(now())
            t = self._last_t if (reached_before and self._last_t is not None) else t_now
            self._last_t = t_now
            while self._history and t <= self._history[-1][0]:
                self._history.pop()
            self._history.append((t, pos.copy()))
        return pos

    def _filtered(self, uv_now: F64) -> float:
        """The noise-free reading through the moving average: the tissue's mean over the
        tip's positions of the window (the current one when there is no history)."""
        if self.filter_window <= 1 or len(self._history) < 2:
            return float(self.tissue.truth(uv_now)[0])
        t = np.array([h[0] for h in self._history])
        P = np.array([h[1] for h in self._history])
        q = t[-1] - np.arange(self.filter_window) / self.rate_hz
        past = np.column_stack([np.interp(q, t, P[:, c]) for c in range(P.shape[1])])
        uv, depth = self.plane.to_tissue(past)
        inside = depth > 0
        if not inside.any():
            return float(self.tissue.truth(uv_now)[0])
        return float(np.mean(self.tissue.truth(uv[inside])))

    def read(self, *, key: int | None = None) -> ProbeReading:
        if key is None:
            key = 1_000_000_000 + self._count
        self._count += 1
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x5A, int(key)]))
        pos = self._remember() if self.filter_window > 1 else self.robot.true_position()
        uv, depth = self.plane.to_tissue(pos)
        d = float(depth[0])
        noise = float(rng.normal(0.0, self.deflection_noise)) if self.deflection_noise > 0 else 0.0
        if d <= 0:
            return ProbeReading(value=float("nan"), deflection=noise)
        value = float(self.tissue.measure(uv, rng)[0])
        if self.filter_window > 1:
            value += self._filtered(uv) - float(self.tissue.truth(uv)[0])
        return ProbeReading(value=value, deflection=self.compliance * d + noise)


class PalpSensor:
    """A :class:`~palpate.probe.device.Probe` as a :class:`~palpate.probe.sensor.Sensor`.

    Parameters
    ----------
    probe:
        An *opened* probe (``SerialProbe``, ``SimulatedProbe``, ...). The sensor does
        not open or close it, except through :meth:`open_url` / the context manager.
    value:
        ``"deflection"`` (metres, default) or ``"force"`` (newtons) as the stiffness
        reading.
    silence_timeout_s:
        Longest wait for a sample in :meth:`poll` / :meth:`read`, seconds of host time;
        past it ``ProbeTimeout`` (P4's ``probe_silence``; 0.1 s = 30 samples).
    fault_on_rate_alarm:
        Raise ``ProbeError`` while the stream's sample-rate monitor alarms (P3).
    invalid_window, max_invalid_fraction:
        Raise when more than this fraction of the last ``invalid_window`` samples are
        excluded (P7).
    clock:
        Optional clock (seconds) to stamp receipt with in the caller's time base, e.g.
        the robot's ``now`` (simulated time): ``last_sample_clock_t``.
    max_force_n:
        ``F_max``, newtons: any streamed sample whose force (the chain's spring rate times
        the deflection less the tare) is above it raises ``ProbeError("probe_force: ...")``
        in :meth:`poll` (None: not checked here).
    """

    def __init__(
        self,
        probe: Probe,
        *,
        value: Literal["deflection", "force"] = "deflection",
        silence_timeout_s: float = 0.1,
        fault_on_rate_alarm: bool = True,
        invalid_window: int = 300,
        max_invalid_fraction: float = 0.2,
        clock: Callable[[], float] | None = None,
        max_force_n: float | None = None,
    ) -> None:
        if max_force_n is not None and not (math.isfinite(max_force_n) and max_force_n > 0):
            raise ConfigError(f"PalpSensor max_force_n must be a positive finite number of newtons; got {max_force_n!r}")
        if value not in ("deflection", "force"):
            raise ConfigError(f"PalpSensor value must be 'deflection' or 'force'; got {value!r}")
        if not (math.isfinite(silence_timeout_s) and 0 < silence_timeout_s <= 5.0):
            raise ConfigError(f"PalpSensor silence_timeout_s must be in (0, 5] s; got {silence_timeout_s!r}")
        if not (isinstance(invalid_window, int) and invalid_window >= 1):
            raise ConfigError(f"PalpSensor invalid_window must be an integer >= 1 sample; got {invalid_window!r}")
        if not (0 <= max_invalid_fraction < 1):
            raise ConfigError(f"PalpSensor max_invalid_fraction must be in [0, 1); got {max_invalid_fraction!r}")
        self.probe = probe
        self.value_kind = value
        self.silence_timeout_s = float(silence_timeout_s)
        self.fault_on_rate_alarm = bool(fault_on_rate_alarm)
        self.max_invalid_fraction = float(max_invalid_fraction)
        self.clock = clock
        self.max_force_n = None if max_force_n is None else float(max_force_n)
        #: Deflection subtracted from readings (metres), set by :meth:`tare`.
        self.baseline_m = 0.0
        self._invalid: collections.deque[int] = collections.deque(maxlen=invalid_window)
        self._owns_probe = False
        #: Samples received so far.
        self.samples_seen = 0
        #: Host ``time.monotonic()`` of the last sample received (None before any).
        self.last_sample_host_t: float | None = None
        #: ``clock()`` when the last sample was received (None without a clock).
        self.last_sample_clock_t: float | None = None
        self._last: Readings | None = None

    @classmethod
    def open_url(cls, url: str, *, probe_options: dict[str, Any] | None = None, **options: Any) -> PalpSensor:
        """Open the probe at ``url`` (:func:`~palpate.probe.device.open_probe`, with
        ``probe_options`` such as ``calibration=``) and wrap it; :meth:`close` closes it."""
        probe = open_probe(url, **(probe_options or {}))
        probe.open()
        s = cls(probe, **options)
        s._owns_probe = True
        return s

    def close(self) -> None:
        """Close the probe if this sensor opened it."""
        if self._owns_probe:
            self.probe.close()

    def __enter__(self) -> PalpSensor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def stats(self) -> StreamStats:
        """The probe's stream counters (``stats.rate``: the P3 rate monitor)."""
        return self.probe.stats

    def poll(self) -> int:
        """Take the samples that arrived since the last call (waiting up to
        ``silence_timeout_s`` for at least one) and check them; return how many.

        Raises ``ProbeTimeout`` on silence, ``ProbeError`` on loss or a fault (module
        docstring)."""
        r = self.probe.read(timeout=self.silence_timeout_s)
        if len(r) == 0:  # a backend that returns nothing instead of raising
            raise ProbeError(f"probe_lost: probe {self.probe.url!r} returned no sample within {self.silence_timeout_s:.3f} s")
        self.samples_seen += len(r)
        self.last_sample_host_t = float(r.host_t[-1]) if len(r.host_t) else time.monotonic()
        if self.clock is not None:
            self.last_sample_clock_t = float(self.clock())
        self._last = r
        self._check(r)
        return len(r)

    def reconnect(self, policy: ReconnectPolicy | None = None) -> list[ReconnectAttempt]:
        """Re-open a lost probe (:meth:`~palpate.probe.device.ChainedProbe.reconnect`:
        bounded, with back-off, handshake re-validated, stream state reset) and start
        this sensor's own checks over; returns the tries. It moves nothing: a controller
        that faulted stays in FAULT, and only a new one (an explicit resume, after
        re-homing and re-registering) moves the robot again. Raises
        :class:`~palpate.errors.ProbeError` when the probe does not come back."""
        tries = self.probe.reconnect(policy)
        self._invalid.clear()
        self._last = None
        return tries

    def _check(self, r: Readings) -> None:
        flags = r.flags.astype(np.int64)
        fatal = (flags & FATAL_FLAGS) != 0
        if fatal.any():
            i = int(np.argmax(fatal))
            raise ProbeError(
                f"probe_fault: sample seq {int(r.seq[i])} is {describe_flags(int(flags[i]))} "
                f"(deflection {float(r.deflection_m[i]) * 1e3:.3f} mm, raw {int(r.counts[i])})"
            )
        if self.max_force_n is not None:
            usable = (flags & EXCLUDED) == 0
            force = self.spring_rate_n_per_m * (np.asarray(r.deflection_m, dtype=np.float64) - self.baseline_m)
            over = usable & np.isfinite(force) & (force > self.max_force_n)
            if over.any():
                i = int(np.argmax(over))
                raise ProbeError(
                    f"probe_force: sample seq {int(r.seq[i])} pushes {float(force[i]):.3f} N, above F_max "
                    f"{self.max_force_n:.3f} N (deflection {(float(r.deflection_m[i]) - self.baseline_m) * 1e3:.3f} mm)"
                )
        self._invalid.extend((flags & EXCLUDED).tolist())
        if len(self._invalid) == self._invalid.maxlen:
            bad = [f for f in self._invalid if f]
            frac = len(bad) / len(self._invalid)
            if frac > self.max_invalid_fraction:
                why = collections.Counter(describe_flags(int(f)) for f in bad).most_common(3)
                raise ProbeError(
                    f"probe_fault: {frac:.0%} of the last {len(self._invalid)} samples are invalid "
                    f"(limit {self.max_invalid_fraction:.0%}): " + ", ".join(f"{n} {k}" for k, n in why)
                )
        if self.fault_on_rate_alarm and (flags[-1] & SampleFlag.RATE_ALARM):
            rm = getattr(self.probe, "rate_monitor", None)
            if rm is not None:
                try:
                    rm.check()
                except ProbeError as exc:
                    raise ProbeError(f"probe_fault: {exc}") from exc
            raise ProbeError("probe_fault: probe sample rate outside its tolerance")

    def read(self, *, key: int | None = None) -> ProbeReading:
        """The reading where the tip is now: :meth:`poll`, then the latest usable sample
        (``value`` as documented in the module, ``deflection`` metres minus the tare,
        ``raw`` the raw count). With no usable sample in this poll, ``value`` and
        ``deflection`` are NaN (the controller's contact check debounces that). ``key``
        is ignored (a real probe cannot re-measure)."""
        self.poll()
        r = self._last
        assert r is not None
        usable = (r.flags.astype(np.int64) & EXCLUDED) == 0
        if not usable.any():
            return ProbeReading(value=math.nan, deflection=math.nan, raw=float(r.counts[-1]))
        i = int(np.flatnonzero(usable)[-1])
        d = float(r.deflection_m[i]) - self.baseline_m
        v = d if self.value_kind == "deflection" else float(r.force_n[i])
        return ProbeReading(value=v, deflection=d, raw=float(r.counts[i]), force=d * self.spring_rate_n_per_m)

    @property
    def spring_rate_n_per_m(self) -> float:
        """The probe's spring rate, N/m (its chain's; the PALP's 80 N/m by default)."""
        chain = getattr(self.probe, "chain", None)
        cfg = getattr(chain, "config", None)
        return float(getattr(cfg, "spring_rate_n_per_m", SPRING_RATE_N_PER_M))

    def tare(self, n: int = 150) -> float:
        """Set ``baseline_m`` to the mean usable deflection (metres) of the next ``n``
        samples (the tip at rest, out of contact); return it."""
        if n < 1:
            raise ConfigError(f"tare needs n >= 1 samples; got {n!r}")
        vals: list[float] = []
        while len(vals) < n:
            self.poll()
            r = self._last
            assert r is not None
            ok = ((r.flags.astype(np.int64) & EXCLUDED) == 0) & ~((r.flags & SampleFlag.FILTER_WARMUP) != 0)
            vals += r.deflection_m[ok].tolist()
        self.baseline_m = float(np.mean(vals[:n]))
        return self.baseline_m
