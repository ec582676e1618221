"""Simulated sliding rasters with a known drift: the drift-aware model's test bench.

:func:`simulated_sweep` samples a :class:`~palpate.tissue.SigmoidTissue` over a
physical phantom along a boustrophedon raster (one slide per row), adds the probe's
noise and a :class:`~palpate.probe.drift.ProbeDrift`, and returns a
:class:`~palpate.runs.recordings.SweepRecording` cleaned like an imported one
(:func:`~palpate.runs.recordings.clean_samples`). :func:`boundary_error` scores a
recording's map against the true tumor. The same seed gives the same sweep, with and
without drift, so the two differ by the drift alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from palpate.errors import ConfigError
from palpate.geometry import Shape, Workspace
from palpate.gp.drift import DriftOptions, path_length
from palpate.gpas.boundary import evaluate
from palpate.paths import raster_path, sample_path
from palpate.probe.drift import ProbeDrift
from palpate.runs.recordings import SweepRecording, clean_samples
from palpate.tissue.model import SigmoidTissue
from palpate.tissue.phantoms import physical_phantom

__all__ = ["SweptPhantom", "simulated_sweep", "boundary_error"]


@dataclass(frozen=True)
class SweptPhantom:
    """A raster over a physical phantom: ``tumor`` name, region ``width`` x ``height``
    m, ``row_spacing`` and sample ``spacing`` m, ``noise`` a fraction of the tissue's
    range."""

    tumor: str = "disk"
    width: float = 54e-3
    height: float = 49e-3
    row_spacing: float = 3e-3
    spacing: float = 1e-3
    noise: float = 0.02

    def __post_init__(self) -> None:
        for name in ("width", "height", "row_spacing", "spacing"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"SweptPhantom.{name} must be > 0 metres; got {getattr(self, name)!r}")
        if not self.noise >= 0:
            raise ConfigError(f"SweptPhantom.noise must be >= 0; got {self.noise!r}")

    def workspace(self, *, nx: int = 108, ny: int = 98) -> Workspace:
        return Workspace(self.width, self.height, (0.0, 0.0), nx, ny)

    def shape(self) -> Shape:
        return physical_phantom(self.tumor).shape(self.workspace())


def simulated_sweep(
    phantom: SweptPhantom,
    drift: ProbeDrift,
    *,
    seed: int = 0,
    detrend: bool = True,
    options: DriftOptions | None = None,
) -> SweepRecording:
    """The raster of ``phantom`` read with ``drift``; ``seed`` fixes the probe's noise
    (the drift has its own seed). Cleaned by the drift-aware model unless not ``detrend``;
    ``info["true_offsets"]`` holds the drift added (m,)."""
    ws = phantom.workspace()
    tissue = SigmoidTissue(phantom.shape(), ws, noise=phantom.noise)
    way = raster_path(ws, row_spacing=phantom.row_spacing)
    parts, rows = [], []
    for k in range(len(way) // 2):
        seg = sample_path(way[2 * k: 2 * k + 2], phantom.spacing)
        parts.append(seg)
        rows.append(np.full(len(seg), k))
    uv = np.concatenate(parts)
    row = np.concatenate(rows).astype(np.intp)
    clean_y = tissue.measure(uv, np.random.default_rng(np.random.SeedSequence([seed, 0x5EE9])))
    true = drift.offsets(row, path_length(uv, row))
    raw = clean_y + true
    values, valid, info = clean_samples(uv, raw, row, detrend=detrend, drift=options, probe_noise=phantom.noise)
    info.update({"n": int(len(raw)), "rows": int(row.max() + 1), "true_offsets": true})
    return SweepRecording(f"sim-{phantom.tumor}-{drift.kind}-{seed}", uv, values, raw, np.column_stack([uv, np.zeros(len(uv))]),
                          row, valid, None, "", info)


def boundary_error(rec: SweepRecording, shape: Shape, workspace: Workspace, *, alpha: float = 0.5) -> float:
    """Misclassified area (percent of the workspace) of ``rec``'s region
    (:meth:`SweepRecording.region`: its map over the scanned area) at the implicit level
    ``alpha`` against the true ``shape``."""
    region = rec.region(workspace, alpha)
    return float(evaluate(region, shape, workspace).error_percent)
