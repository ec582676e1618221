"""Methods on recorded rasters replayed as phantoms (``palpate bench replay``).

For each recording: the full raster's map (the drift-aware cleaning, then the GP map)
gives the reference boundary at the implicit level ``alpha``. Each method then runs an
ask/tell session on the recording replayed as a phantom
(:class:`~palpate.runs.recordings.RecordedTissue`): every plan's tour is slid at
``spacing`` m and read from the recording's map, so the method chooses its own paths.
Reported per recording and method: the boundary's agreement with the full raster's
(symmetric difference, cm^2, and Hausdorff distance, mm), the samples and path length
used, and the stability when any single row of the recording is dropped (the largest
Hausdorff distance, mm, between the boundary with all rows and with one row left out;
the raster's own map, and the method replayed on the reduced recording).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp import make_model
from palpate.gpas import Session
from palpate.gpas.methods import method_config
from palpate.paths import path_length, sample_path
from palpate.runs.recordings import RecordedTissue, SweepRecording

__all__ = ["ReplayResult", "replay_method", "replay_recording"]


@dataclass(frozen=True)
class ReplayResult:
    """One method on one recording (areas cm^2, lengths mm; ``method`` ``"raster"`` is
    the full raster itself: its row-drop stability). ``row_drop_row``: the row whose
    dropping moves the boundary most (None without the row-drop measurement)."""

    recording: str
    method: str
    symmetric_difference_cm2: float
    hausdorff_mm: float
    row_drop_hausdorff_mm: float | None
    samples: int
    path_mm: float
    drift_model: str
    row_drop_row: int | None = None

    def line(self) -> str:
        drop = "-" if self.row_drop_hausdorff_mm is None else f"{self.row_drop_hausdorff_mm:.2f}"
        at = "" if self.row_drop_row is None else f" (row {self.row_drop_row})"
        return (f"{self.recording:<14} {self.method:<10} symdiff {self.symmetric_difference_cm2:6.3f} cm^2  "
                f"hausdorff {self.hausdorff_mm:6.2f} mm  row-drop {drop:>6} mm{at:<9}  {self.samples:5d} samples  "
                f"{self.path_mm:7.0f} mm path  drift {self.drift_model}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _worst(moves: list[float]) -> tuple[float | None, int | None]:
    """The largest move (mm) and its row, or ``(None, None)`` with no rows dropped."""
    if not moves:
        return None, None
    r = int(np.argmax(moves))
    return moves[r], r


def _hausdorff_mm(a: BaseGeometry, b: BaseGeometry) -> float:
    if a.is_empty or b.is_empty:
        return float("inf") if a.is_empty != b.is_empty else 0.0
    return float(a.boundary.hausdorff_distance(b.boundary)) * 1e3


def replay_method(rec: SweepRecording, workspace: Workspace, method: str, *, alpha: float = 0.7, iterations: int = 10,
                  batch_size: int = 10, spacing: float = 2e-3, noise: float = 0.01, seed: int = 0) -> tuple[BaseGeometry, int, float]:
    """``(region, samples, path length m)`` of ``method`` on ``rec`` replayed as a phantom."""
    tissue = RecordedTissue.from_recording(rec, workspace, noise=noise)
    base = method_config(method)
    from dataclasses import replace

    config = replace(base, iterations=iterations, batch_size=batch_size, seed=seed, level=replace(base.level, alpha=alpha))
    expected = int(config.n_initial + iterations * batch_size * (1 + 8e-3 / spacing))
    gp = make_model(expected, workspace.grid, hyper=config.model.hyper(), mean=config.model.gp_mean, bounds=workspace.bounds,
                    kind="local", sample_spacing=spacing)
    session = Session(workspace, config, gp=gp)
    rng = np.random.default_rng(seed)
    where: np.ndarray | None = None
    total, n = 0.0, 0
    while not session.done:
        plan = session.ask(start=where)
        way = plan.points if where is None else np.vstack([where, plan.points])
        pts = sample_path(way, spacing) if len(way) > 1 else way
        pts = np.clip(pts, [0.0, 0.0], [workspace.width, workspace.height])
        total += path_length(way)
        y = tissue.measure(pts, rng)
        session.tell(pts, y, complete=True)
        n += len(pts)
        where = plan.points[-1]
    return session.region(), n, total


def replay_recording(rec: SweepRecording, methods: tuple[str, ...], *, alpha: float = 0.7, iterations: int = 10,
                     batch_size: int = 10, seed: int = 0, drop_rows: bool = True) -> list[ReplayResult]:
    """The raster line and one line per method for ``rec`` (see the module docstring)."""
    if not methods:
        raise ConfigError("bench replay needs at least one method")
    ws = rec.workspace()
    ref = rec.region(ws, alpha)
    n_rows = int(rec.rows.max() + 1)
    reduced = [rec.without_rows([r]) for r in range(n_rows)] if drop_rows else []
    drift = str(rec.info.get("drift", {}).get("model", "off"))
    raster_drop, raster_row = _worst([_hausdorff_mm(ref, r.region(ws, alpha)) for r in reduced])
    uv = rec.uv[rec.valid]
    out = [ReplayResult(rec.name, "raster", 0.0, 0.0, raster_drop, int(len(uv)), float(path_length(rec.uv)) * 1e3, drift,
                        raster_row)]
    for m in methods:
        region, n, length = replay_method(rec, ws, m, alpha=alpha, iterations=iterations, batch_size=batch_size, seed=seed)
        drop, row = _worst([_hausdorff_mm(region, replay_method(r, ws, m, alpha=alpha, iterations=iterations,
                                                                batch_size=batch_size, seed=seed)[0]) for r in reduced])
        out.append(ReplayResult(rec.name, m, float(region.symmetric_difference(ref).area) * 1e4, _hausdorff_mm(region, ref),
                                drop, n, length * 1e3, drift, row))
    return out
