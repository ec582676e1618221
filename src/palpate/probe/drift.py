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

The offsets are in reading units; ``seed`` fixes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError

__all__ = ["DRIFT_KINDS", "DriftKind", "ProbeDrift"]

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

    def offsets(self, slide: ArrayLike, along: ArrayLike) -> F64:
        """The baseline offset (m,) reading units of samples on ``slide`` (m,) at path
        length ``along`` (m,) m from the slide's start."""
        r = np.asarray(slide).reshape(-1).astype(np.int64)
        s = np.asarray(along, dtype=np.float64).reshape(-1)
        out = np.zeros(len(s))
        if self.kind == "none" or self.amplitude == 0 or len(s) == 0:
            return out
        for k in np.unique(r):
            m = r == k
            rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0xD21F7, int(k)]))
            sk = s[m]
            length = float(sk.max()) or 1.0
            if self.kind == "row":
                out[m] = rng.normal(0.0, self.amplitude)
            elif self.kind == "partial":
                hit, sign, frac, start = rng.random() < 0.5, rng.choice([-1.0, 1.0]), rng.uniform(0.15, 0.5), rng.random() < 0.5
                if hit:
                    seg = sk <= frac * length if start else sk >= (1 - frac) * length
                    out[np.flatnonzero(m)[seg]] = sign * self.amplitude
            else:
                a = rng.uniform(-self.amplitude, self.amplitude)
                out[m] = a * (2 * sk / length - 1)
        return out
