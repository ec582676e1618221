"""The physical protocol (thesis section 3.5, Table 3.2): every constant, defined once.

A 5.4 x 4.9 cm region on a silicone phantom lying tilted in the robot's frame; the plane
is registered from four corner contacts; the probe slides in contact at 4 mm indentation
and 5 mm/s, one sample per mm. The adaptive session starts from 16 points on a uniform
grid and runs 20 batches of 10 (ILS-UCB, gamma = 0.5, alpha = 0.7); the raster's rows are
2 mm apart. Batches are chosen with the path the probe slides (:data:`PATH_RULE`; the
thesis's points-only rule is ``path="points"``). :func:`physical_session_config` is the
protocol's session configuration; :func:`travel_session_config` the travel-aware rule with
the data-driven level (:data:`TRAVEL_LEVEL`, :data:`TRAVEL_GAMMA`), Table 3.2's new row;
:class:`PhantomPose` where the simulated phantom lies in the robot frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError
from palpate.gpas.config import LevelConfig, ModelConfig, PathConfig, SessionConfig, gp_noise_for
from palpate.tissue.plane import TissuePlane

__all__ = [
    "WIDTH",
    "HEIGHT",
    "GRID",
    "DEPTH",
    "SPEED",
    "SPACING",
    "ROW_SPACING",
    "RASTER_SPACING",
    "N_INITIAL",
    "BATCH_SIZE",
    "ITERATIONS",
    "ALPHA",
    "GAMMA",
    "LENGTHSCALE",
    "NOISE",
    "POSITION_ERROR",
    "ROBOT_URL",
    "PATH_RULE",
    "OVERHEAD_S",
    "CANDIDATES",
    "FILTER_WINDOW",
    "TRAVEL_LEVEL",
    "TRAVEL_GAMMA",
    "PhantomPose",
    "PHANTOM_POSE",
    "region_corners",
    "physical_session_config",
    "travel_session_config",
]

#: The region, metres (u along the phantom's x axis, v along its y axis).
WIDTH = 0.054
HEIGHT = 0.049
#: Candidate grid points per axis.
GRID = 100
#: Indentation below the registered surface, m.
DEPTH = 4e-3
#: Sliding speed, m/s.
SPEED = 5e-3
#: Distance between consecutive samples along the path, m.
SPACING = 1e-3
#: Distance between raster rows, m.
ROW_SPACING = 2e-3
#: The thesis's raster sample density: one sample every 1/7 mm.
RASTER_SPACING = 1e-3 / 7
#: The adaptive session: initial grid points, batch size, batches.
N_INITIAL = 16
BATCH_SIZE = 10
ITERATIONS = 20
#: The boundary level (fraction of the observed range) and ILS-UCB's gamma.
ALPHA = 0.7
GAMMA = 0.5
#: The GP's lengthscale, m.
LENGTHSCALE = 2.5e-3
#: The simulated probe's measurement noise, a fraction of the stiffness range.
NOISE = 0.05
#: The simulated robot's RMS positioning error, m, and its URL.
POSITION_ERROR = 1e-3
ROBOT_URL = "sim://PSM1"
#: How batches are chosen: ``"travel"`` (with the path the probe slides,
#: :mod:`palpate.gpas.travel`) or the thesis's ``"points"``; the travel rule's cost per
#: selected point, s, and the acquisition's best points a step may end at.
PATH_RULE = "travel"
OVERHEAD_S = 0.1
CANDIDATES = 200
#: The PALP probe's moving average, samples at 300 Hz (the simulated probe's in Table 3.2).
FILTER_WINDOW = 50
#: The travel-aware rule with the data-driven level (:func:`travel_session_config`): the
#: level is the midpoint of the sigmoid fitted to the samples (the inclusion's edge,
#: :class:`palpate.gpas.levels.PlateauLevel`; alpha is only its start and fallback), and
#: ILS-UCB weighs the distance to that level more than the thesis's gamma does: at the
#: midpoint's lower level the unexplored healthy tissue, where the zero-mean GP is least
#: certain, lies closer to the level, and gamma = 0.5 then sends the probe across the
#: whole region on every batch; with 0.8 it follows the edge.
TRAVEL_LEVEL = "plateau"
TRAVEL_GAMMA = 0.8


@dataclass(frozen=True)
class PhantomPose:
    """Where the phantom's region lies in the robot frame: its corner ``origin`` (3,) m,
    tilted by ``tilt_deg`` about the x axis and turned by ``yaw_deg`` about the vertical."""

    origin: tuple[float, float, float] = (-0.027, -0.0245, -0.10)
    tilt_deg: float = 3.0
    yaw_deg: float = 5.0

    def __post_init__(self) -> None:
        o = tuple(self.origin)
        if len(o) != 3 or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in o):
            raise ConfigError(f"PhantomPose.origin must be 3 finite numbers (m); got {self.origin!r}")
        object.__setattr__(self, "origin", tuple(float(v) for v in o))
        for name in ("tilt_deg", "yaw_deg"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and abs(v) < 90):
                raise ConfigError(f"PhantomPose.{name} must be a finite angle within (-90, 90) degrees; got {v!r}")
            object.__setattr__(self, name, float(v))

    def plane(self) -> TissuePlane:
        """The phantom's tissue plane in the robot frame."""
        return TissuePlane.tilted(self.origin, tilt_deg=self.tilt_deg, yaw_deg=self.yaw_deg)

    def to_dict(self) -> dict[str, Any]:
        return {"origin": list(self.origin), "tilt_deg": self.tilt_deg, "yaw_deg": self.yaw_deg}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PhantomPose:
        if not isinstance(d, dict):
            raise ConfigError(f"phantom pose must be a mapping; got {d!r}")
        unknown = set(d) - {"origin", "tilt_deg", "yaw_deg"}
        if unknown:
            raise ConfigError(f"unknown phantom pose key(s): {', '.join(sorted(unknown))}")
        kwargs: dict[str, Any] = {k: tuple(v) if k == "origin" else v for k, v in d.items()}
        return cls(**kwargs)


#: The physical protocol's phantom pose.
PHANTOM_POSE = PhantomPose()


def region_corners(width: float = WIDTH, height: float = HEIGHT) -> NDArray[np.float64]:
    """The region's four corners in the phantom's coordinates, (4, 2) m, in the order the
    registration touches them."""
    return np.array([(0.0, 0.0), (width, 0.0), (width, height), (0.0, height)], dtype=np.float64)


def physical_session_config(*, iterations: int = ITERATIONS, noise: float = NOISE, seed: int = 0,
                            path: str = PATH_RULE, level: str = "implicit", gamma: float = GAMMA) -> SessionConfig:
    """The session of the physical protocol: :data:`N_INITIAL` initial points on a uniform
    grid, ``iterations`` batches of :data:`BATCH_SIZE`, ILS-UCB with :data:`GAMMA`, boundary
    level :data:`ALPHA`; the GP's noise is :func:`palpate.gpas.config.gp_noise_for` of the
    measurement noise ``noise`` (fraction of the range). ``path``: ``"travel"`` (default)
    chooses each batch with the path the probe slides at :data:`SPEED`, sampling every
    :data:`SPACING`; ``"points"`` is the thesis's rule. ``level``: the level rule
    (:class:`palpate.gpas.config.LevelConfig`, ``"implicit"`` is the thesis's; alpha is
    :data:`ALPHA` either way), ``gamma``: ILS-UCB's."""
    return SessionConfig(
        algorithm="ils-ucb",
        gamma=gamma,
        batch_size=BATCH_SIZE,
        n_initial=N_INITIAL,
        initial="grid",
        iterations=iterations,
        model=ModelConfig(lengthscale=LENGTHSCALE, noise_std=gp_noise_for(noise)),
        level=LevelConfig(rule=level, alpha=ALPHA),  # type: ignore[arg-type]
        seed=seed,
        path=PathConfig(rule=path, speed=SPEED, spacing=SPACING, overhead_s=OVERHEAD_S,  # type: ignore[arg-type]
                        candidates=CANDIDATES),
    )


def travel_session_config(*, iterations: int = ITERATIONS, noise: float = NOISE, seed: int = 0) -> SessionConfig:
    """The physical protocol's session with travel-aware batches and the data-driven
    level: :func:`physical_session_config` with ``path="travel"``, ``level=``
    :data:`TRAVEL_LEVEL` and ``gamma=`` :data:`TRAVEL_GAMMA` (Table 3.2's
    ``travel+plateau`` row)."""
    return physical_session_config(iterations=iterations, noise=noise, seed=seed, path="travel", level=TRAVEL_LEVEL,
                                   gamma=TRAVEL_GAMMA)
