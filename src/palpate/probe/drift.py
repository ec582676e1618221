"""How a simulated probe's baseline drifts along its slides (a known truth to test against).

A sliding probe's baseline moves with each new contact and creeps during one. Three
kinds, each a function of the slide index and the path length along the slide:

* ``"row"``: every slide gets its own constant offset, Normal(0, ``amplitude``);
* ``"partial"``: about half of the slides carry an offset of ``amplitude`` (random
  sign) over a part of their length (a start or an end segment of 15 to 50 %),
  the rest of the slide reads true;
* ``"ramp"``: every slide carries a linear ramp from ``-a`` to ``+a`` along its
  length, ``a`` uniform in (-``amplitude``, ``amplitude``);
* ``"none"``: no drift.

The offsets are in reading units; ``seed`` fixes them. :class:`DriftingSensor` puts a
drift on any :class:`~palpate.probe.sensor.Sensor` (the interface a real probe is read
through), slide by slide as the probe moves.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError
from palpate.probe.sensor import ProbeReading, Sensor

__all__ = ["DRIFT_KINDS", "DriftKind", "ProbeDrift", "DriftingSensor"]

F64 = NDArray[np.float64]
DriftKind = Literal["none", "row", "partial", "ramp"]
DRIFT_KINDS: tuple[DriftKind, ...] = ("none", "row", "partial", "ramp")


@dataclass(frozen=True)
class ProbeDrift:
    """A drift of ``kind`` with ``amplitude`` reading units, drawn from ``seed``."""

    kind: DriftKind = "none"
    amplitude: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in DRIFT_KINDS:
            raise ConfigError(f"ProbeDrift.kind must be one of {DRIFT_KINDS}; got {self.kind!r}")
        if not (self.amplitude >= 0 and math.isfinite(self.amplitude)):
            raise ConfigError(f"ProbeDrift.amplitude must be >= 0 reading units; got {self.amplitude!r}")

    def offsets(self, slide: ArrayLike, along: ArrayLike, *, length: float | None = None) -> F64:
        """The baseline offset (m,) reading units of samples on ``slide`` (m,) at path
        length ``along`` (m,) m from the slide's start; ``length``: every slide's length,
        m, that partial offsets and ramps are laid along (default: its furthest sample)."""
        r = np.asarray(slide).reshape(-1).astype(np.int64)
        s = np.asarray(along, dtype=np.float64).reshape(-1)
        out = np.zeros(len(s))
        if self.kind == "none" or self.amplitude == 0 or len(s) == 0:
            return out
        for k in np.unique(r):
            m = r == k
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xD21F7, int(k)]))
            sk = s[m]
            span = (float(sk.max()) if length is None else float(length)) or 1.0
            if self.kind == "row":
                out[m] = rng.normal(0.0, self.amplitude)
            elif self.kind == "partial":
                hit, sign, frac, start = rng.random() < 0.5, rng.choice([-1.0, 1.0]), rng.uniform(0.15, 0.5), rng.random() < 0.5
                if hit:
                    seg = sk <= frac * span if start else sk >= (1 - frac) * span
                    out[np.flatnonzero(m)[seg]] = sign * self.amplitude
            else:
                a = rng.uniform(-self.amplitude, self.amplitude)
                out[m] = a * (2 * sk / span - 1)
        return out


class DriftingSensor:
    """``sensor`` whose readings carry ``drift``, as a real probe's do.

    A slide starts with each new contact (a reading in contact after one out of
    contact, a non-finite value) and with :meth:`new_slide` (a re-seated contact);
    ``position()`` is where the tip is now (any frame, metres), whose travel between
    readings in contact is the path length along the slide. Partial offsets and ramps
    are laid along ``slide_length`` m. ``poll`` passes through to ``sensor``.
    """

    def __init__(self, sensor: Sensor, drift: ProbeDrift, position: Callable[[], ArrayLike], *,
                 slide_length: float = 0.05) -> None:
        if not (slide_length > 0 and math.isfinite(slide_length)):
            raise ConfigError(f"DriftingSensor.slide_length must be > 0 metres; got {slide_length!r}")
        self.sensor = sensor
        self.drift = drift
        self.position = position
        self.slide_length = float(slide_length)
        #: The current slide (-1 before the first contact) and the path length along it, m.
        self.slide = -1
        self.along = 0.0
        self._last: F64 | None = None
        self._fresh = True
        poll = getattr(sensor, "poll", None)
        if callable(poll):  # a streaming sensor stays one: the controller polls it while sliding
            self.poll = poll

    def new_slide(self) -> None:
        """The next reading in contact starts a new slide."""
        self._fresh = True

    def read(self, *, key: int | None = None) -> ProbeReading:
        r = self.sensor.read(key=key)
        if not math.isfinite(r.value):
            self._fresh = True
            return r
        pos = np.asarray(self.position(), dtype=np.float64).reshape(-1)
        if self._fresh or self._last is None:
            self.slide += 1
            self.along = 0.0
            self._fresh = False
        else:
            self.along += float(np.linalg.norm(pos - self._last))
        self._last = pos
        off = float(self.drift.offsets([self.slide], [self.along], length=self.slide_length)[0])
        return replace(r, value=r.value + off)
