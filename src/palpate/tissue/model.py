"""The simulated tissue of thesis eq. 3.4 and the protocol every measurement source meets."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError
from palpate.geometry import Shape, Workspace, as_points
from palpate.limits import MAX_RANGE_FRACTION

__all__ = ["Tissue", "SigmoidTissue"]


@runtime_checkable
class Tissue(Protocol):
    """Anything that returns a stiffness reading at surface points.

    ``measure(points, rng)`` takes ``points``, an ``(m, 2)`` array in metres, and returns
    ``(m,)`` readings in the tissue's own units (larger = stiffer).
    """

    def measure(self, points: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]: ...

    def truth(self, points: ArrayLike) -> NDArray[np.float64]:
        """Noise-free readings at ``points`` (m, 2), for plots and checks."""
        ...


@dataclass(frozen=True)
class SigmoidTissue:
    """Thesis eq. 3.4: a sigmoid of the signed distance to the tumor boundary.

    ``Y(x) = Ymin + (Ymax - Ymin) / (1 + exp(-k d(x))) + delta + beta x1 (Ymax - Ymin)``

    with ``d(x)`` the signed distance to the boundary (m, positive inside), ``k`` =
    ``slope`` (1/m), ``delta ~ N(0, noise (Ymax - Ymin))`` and ``x1`` the position along
    the workspace's x axis normalised to [0, 1]. ``noise`` and ``bias`` are fractions of
    the range ``Ymax - Ymin``.

    Defaults: ``y_min = 0``, ``y_max = 1`` (unit range: errors do not depend on the
    units), ``slope = 1400 /m`` (14 /cm: the thesis does not state its slope; this one
    gives a transition of about 2 mm between 20 % and 80 % of the range, the width of a
    stiff inclusion's edge under a 2.25 mm tip).
    """

    shape: Shape
    workspace: Workspace
    y_min: float = 0.0
    y_max: float = 1.0
    slope: float = 1400.0
    noise: float = 0.0
    bias: float = 0.0

    def __post_init__(self) -> None:
        for name in ("y_min", "y_max", "slope", "noise", "bias"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise ConfigError(f"SigmoidTissue.{name} must be a finite number; got {v!r}")
        if self.y_max <= self.y_min:
            raise ConfigError(f"SigmoidTissue needs y_max > y_min; got y_min={self.y_min}, y_max={self.y_max}")
        if self.slope <= 0:
            raise ConfigError(f"SigmoidTissue.slope must be > 0 (1/m); got {self.slope}")
        if self.noise < 0:
            raise ConfigError(f"SigmoidTissue.noise is a standard deviation as a fraction of the range and must be >= 0; got {self.noise}")
        for name in ("noise", "bias"):
            if abs(getattr(self, name)) > MAX_RANGE_FRACTION:
                raise ConfigError(f"SigmoidTissue.{name} must be within +-{MAX_RANGE_FRACTION:g} (fractions of the range); "
                                  f"got {getattr(self, name)!r}")
        self.shape.require_within(self.workspace)

    @property
    def range(self) -> float:
        return self.y_max - self.y_min

    def truth(self, points: ArrayLike) -> NDArray[np.float64]:
        """Noise-free, bias-free sigmoid (m,) at ``points`` (m, 2) metres."""
        p = as_points(points)
        d = self.shape.signed_distance(p)
        return self.y_min + self.range * _expit(self.slope * d)

    def biased_truth(self, points: ArrayLike) -> NDArray[np.float64]:
        """The noise-free reading including the linear bias term (m,)."""
        p = as_points(points)
        x1 = self.workspace.normalized(p)[:, 0]
        return self.truth(p) + self.bias * x1 * self.range

    def measure(self, points: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Noisy readings (m,) at ``points`` (m, 2) metres."""
        p = as_points(points)
        y = self.biased_truth(p)
        if self.noise > 0:
            y = y + rng.normal(0.0, self.noise * self.range, size=len(p))
        return y


def _expit(z: NDArray[np.float64]) -> NDArray[np.float64]:
    from scipy.special import expit

    return np.asarray(expit(z), dtype=np.float64)
