"""One interface for a live probe, the backend chosen by URL.

* ``sim://`` (options as a query: ``sim://?seed=3&signal=vessel&realtime=0``) -
  :class:`~palpate.probe.simulated.SimulatedProbe`, in process, no hardware;
* ``serial:///dev/ttyACM0`` or any pyserial URL (``/dev/ttyUSB0``, ``socket://host:port``,
  ``loop://``, ``rfc2217://...``) - :class:`~palpate.probe.serial_probe.SerialProbe`
  (needs the ``serial`` extra, imported only then).

Both parse the same line protocol (:mod:`palpate.probe.frames`) and run the same
:class:`~palpate.probe.chain.SignalChain`, so they pass the same contract tests.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, NamedTuple, Protocol, Self, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError
from palpate.probe.calibration import Calibration
from palpate.probe.chain import ChainConfig, SignalChain
from palpate.probe.flags import SampleFlag
from palpate.probe.frames import Frame, StreamStats, out_of_field
from palpate.probe.rate import RateMonitor

__all__ = ["Probe", "Readings", "ProbeSample", "open_probe", "ChainedProbe"]


class ProbeSample(NamedTuple):
    """One processed, timestamped probe sample.

    ``t_s`` is device time in seconds since the first sample of the stream, ``host_t`` the
    host's ``time.monotonic()`` at receipt, ``deflection_m`` metres, ``force_n`` newtons
    (NaN when not usable), ``flags`` the :class:`~palpate.probe.flags.SampleFlag` bits.
    """

    seq: int
    t_s: float
    host_t: float
    raw_count: int
    status: int
    gap_before: int
    deflection_m: float
    force_n: float
    flags: int


@dataclass(frozen=True)
class Readings:
    """A block of ``n`` processed samples (every array ``(n,)``); see :class:`ProbeSample`."""

    seq: NDArray[np.int64]
    t_s: NDArray[np.float64]
    host_t: NDArray[np.float64]
    counts: NDArray[np.int64]
    status: NDArray[np.int64]
    gap_before: NDArray[np.int64]
    deflection_m: NDArray[np.float64]
    force_n: NDArray[np.float64]
    flags: NDArray[np.uint16]

    def __len__(self) -> int:
        return int(self.seq.shape[0])

    def samples(self) -> Iterator[ProbeSample]:
        """The block as :class:`ProbeSample` s."""
        for i in range(len(self)):
            yield ProbeSample(
                int(self.seq[i]),
                float(self.t_s[i]),
                float(self.host_t[i]),
                int(self.counts[i]),
                int(self.status[i]),
                int(self.gap_before[i]),
                float(self.deflection_m[i]),
                float(self.force_n[i]),
                int(self.flags[i]),
            )


@runtime_checkable
class Probe(Protocol):
    """What palpate needs from a probe, live or simulated.

    ``read`` returns the samples that arrived since the last call (waiting up to
    ``timeout`` seconds for at least one), raising
    :class:`~palpate.errors.ProbeTimeout` when the probe is silent and
    :class:`~palpate.errors.ProbeError` when it is disconnected or broken.
    """

    url: str

    @property
    def firmware(self) -> str: ...

    @property
    def stats(self) -> StreamStats: ...

    def open(self) -> None: ...

    def close(self) -> None: ...

    def read(self, *, timeout: float | None = None) -> Readings: ...

    def samples(self, *, duration: float | None = None) -> Iterator[ProbeSample]: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class ChainedProbe(abc.ABC):
    """Shared behaviour of the backends: frames -> :class:`SignalChain` -> :class:`Readings`.

    Subclasses implement :meth:`open`, :meth:`close`, ``firmware``, ``stats`` and
    :meth:`_pull`, which returns frames (with their host receipt times) or raises.
    """

    url: str

    def __init__(
        self,
        *,
        calibration: Calibration | None,
        config: ChainConfig | None,
        silence_timeout_s: float,
        rate_monitor: RateMonitor | None = None,
    ) -> None:
        if not (math.isfinite(silence_timeout_s) and silence_timeout_s > 0):
            raise ConfigError(f"silence_timeout_s must be positive, got {silence_timeout_s!r}")
        self.calibration = calibration if calibration is not None else Calibration.nominal()
        self.chain = SignalChain(self.calibration, config=config)
        self.silence_timeout_s = float(silence_timeout_s)
        #: Windowed sample-rate monitor over the device timestamps (RELIABILITY P3);
        #: samples received while it alarms carry ``SampleFlag.RATE_ALARM``.
        self.rate_monitor = rate_monitor if rate_monitor is not None else RateMonitor()
        self._t0_us: int | None = None

    @abc.abstractmethod
    def open(self) -> None:
        """Connect and identify the device."""

    @abc.abstractmethod
    def close(self) -> None:
        """Disconnect; idempotent."""

    @property
    @abc.abstractmethod
    def firmware(self) -> str:
        """Firmware version from the banner."""

    @property
    @abc.abstractmethod
    def stats(self) -> StreamStats:
        """Stream counters."""

    @abc.abstractmethod
    def _pull(self, deadline: float) -> tuple[list[Frame], list[float]]:
        """Frames received by ``deadline`` (monotonic), at least one, or raise."""

    def read(self, *, timeout: float | None = None) -> Readings:
        """Samples received since the last call, through the chain.

        Waits up to ``timeout`` seconds (default ``silence_timeout_s``) for at least one.
        """
        wait = self.silence_timeout_s if timeout is None else float(timeout)
        frames, host_t = self._pull(time.monotonic() + wait)
        return self._process(frames, host_t)

    def samples(self, *, duration: float | None = None) -> Iterator[ProbeSample]:
        """Yield samples as they arrive, for ``duration`` seconds (forever if ``None``)."""
        end = math.inf if duration is None else time.monotonic() + duration
        while time.monotonic() < end:
            yield from self.read().samples()

    def _process(self, frames: list[Frame], host_t: list[float]) -> Readings:
        if not frames:
            arr = np.zeros((0, 5), dtype=np.int64)
        else:
            arr = np.array(frames, dtype=np.int64)
        if self._t0_us is None and len(frames):
            self._t0_us = int(arr[0, 1])
        status = arr[:, 3]
        valid = np.array([not out_of_field(int(s)) for s in status], dtype=bool)
        out = self.chain.process(arr[:, 2], valid=valid)
        flags = out.flags
        if self.chain.unwrap_lost:
            flags = flags | np.uint16(SampleFlag.UNWRAP_LOST)
        t0 = self._t0_us or 0
        t_s = (arr[:, 1] - t0).astype(np.float64) * 1e-6
        alarm = self.rate_monitor.update(t_s)
        if alarm.any():
            flags = np.where(alarm, flags | np.uint16(SampleFlag.RATE_ALARM), flags).astype(np.uint16)
        return Readings(
            seq=arr[:, 0].copy(),
            t_s=t_s,
            host_t=np.asarray(host_t, dtype=np.float64),
            counts=arr[:, 2].copy(),
            status=status.copy(),
            gap_before=arr[:, 4].copy(),
            deflection_m=out.deflection_m,
            force_n=out.force_n,
            flags=flags,
        )

    def _with_rate(self, s: StreamStats) -> StreamStats:
        """``s`` with the rate monitor's snapshot filled in."""
        return dataclasses.replace(s, rate=self.rate_monitor.status())

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def open_probe(url: str, **options: Any) -> Probe:
    """A (not yet opened) probe for ``url``; use it as a context manager.

    ``sim://...`` gives a :class:`~palpate.probe.simulated.SimulatedProbe`; anything else
    a :class:`~palpate.probe.serial_probe.SerialProbe` (``serial:///dev/ttyACM0``, a
    device path, or any pyserial URL). ``options`` go to the backend's constructor.
    """
    if not isinstance(url, str) or not url:
        raise ConfigError(f"probe URL must be a non-empty string, got {url!r}")
    if url.startswith("sim:"):
        from palpate.probe.simulated import SimulatedProbe

        return SimulatedProbe.from_url(url, **options)
    from palpate.probe.serial_probe import SerialProbe

    return SerialProbe(url, **options)
