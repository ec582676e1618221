"""Recorded dVRK palpation sweeps: import, clean, map, and replay as a ``Tissue``.

The sweep files (``value,x_m,y_m,z_m,r11..r33``: a probe reading and the PSM tool-tip
pose in the robot's base frame, one row per sample) are turned into 2D tissue data:

1. **Plane.** The positions are fitted by SVD; the tissue frame's ``u`` axis is the first
   principal direction (along the sweeps), ``v`` the second, the normal the third. The
   samples are projected and shifted so the region starts at (0, 0).
2. **Rows.** A new row starts where ``v`` jumps by more than ``row_gap`` (1 mm) or ``u``
   jumps back by more than 10 mm between consecutive samples.
3. **Outliers.** A sample further than ``outlier_mads`` (6) median absolute deviations from
   the running median of its row (window 15 samples) is kept in the log but marked invalid.
4. **Drift.** Each row's baseline (its ``baseline_quantile``, 20 %, of the valid values) is
   moved to the median of all rows' baselines: the row-to-row drift is removed, the
   contrast within rows kept.

:meth:`SweepRecording.stiffness_map` interpolates the cleaned samples with the exact GP (on
per-cell means over ``cell`` = 1 mm cells, which keeps it far inside the GP's memory
budget), and :class:`RecordedTissue` serves that map as a measurement source.
"""

from __future__ import annotations

import hashlib
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import DataError, NoContrastError
from palpate.geometry import Workspace, as_points
from palpate.gp.model import GaussianProcess, GPHyperparameters
from palpate.probe.recording import read_dvrk_sweep
from palpate.tissue.plane import TissuePlane, fit_plane

__all__ = ["SweepRecording", "RecordedTissue", "import_recording", "recording_from_store", "store_recording"]

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class SweepRecording:
    """A cleaned recording in tissue coordinates.

    ``uv`` (m, 2) metres; ``values`` (m,) drift-corrected readings; ``raw`` (m,) the
    readings as recorded; ``positions`` (m, 3) metres (robot frame); ``rows`` (m,) row
    index; ``valid`` (m,) False for outliers; ``plane`` the fitted tissue plane;
    ``name`` and ``sha256`` of the source file.
    """

    name: str
    uv: F64
    values: F64
    raw: F64
    positions: F64
    rows: NDArray[np.intp]
    valid: NDArray[np.bool_]
    plane: TissuePlane | None
    sha256: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def workspace_extent(self) -> tuple[float, float]:
        """Width and height (m) of the region the valid samples span from (0, 0)."""
        p = self.uv[self.valid]
        return float(p[:, 0].max()), float(p[:, 1].max())

    def workspace(self, *, nx: int = 120, ny: int = 80) -> Workspace:
        w, h = self.workspace_extent
        return Workspace(w, h, (0.0, 0.0), nx, ny)

    def stiffness_map(self, workspace: Workspace, *, cell: float = 1e-3, lengthscale: float = 2.5e-3, noise_std: float = 0.05) -> F64:
        """GP mean (N,) of the valid samples on ``workspace.grid``: samples are averaged
        over ``cell`` x ``cell`` m cells first (keeps the exact GP small); Matern 3/2,
        ``lengthscale`` m, ``noise_std`` a fraction of the range, baseline mean."""
        p = self.uv[self.valid]
        v = self.values[self.valid]
        key = np.floor(p / cell).astype(np.int64)
        uniq, inv = np.unique(key, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        cnt = np.bincount(inv)
        X = np.column_stack([np.bincount(inv, p[:, 0]) / cnt, np.bincount(inv, p[:, 1]) / cnt])
        y = np.bincount(inv, v) / cnt
        gp = GaussianProcess(
            GPHyperparameters(lengthscale=lengthscale, noise_std=noise_std),
            grid=workspace.grid,
            mean="baseline",
            bounds=workspace.bounds,
        )
        gp.add(X, y)
        return np.asarray(gp.grid_mean, dtype=np.float64)


def _rows(uv: F64, row_gap: float) -> NDArray[np.intp]:
    d = np.diff(uv, axis=0)
    new = (np.abs(d[:, 1]) > row_gap) | (d[:, 0] < -10e-3)
    return np.concatenate([[0], np.cumsum(new)]).astype(np.intp)


def _running_median(x: F64, w: int) -> F64:
    from scipy.ndimage import median_filter

    return np.asarray(median_filter(x, size=w, mode="nearest"), dtype=np.float64)


def import_recording(
    path: str | os.PathLike[str],
    *,
    row_gap: float = 1e-3,
    outlier_mads: float = 6.0,
    baseline_quantile: float = 0.2,
    detrend: bool = True,
) -> SweepRecording:
    """Import a sweep CSV into tissue coordinates (see the module docstring)."""
    p = Path(path)
    sweep = read_dvrk_sweep(p)
    values, P = sweep.value, sweep.position_m
    fit = fit_plane(P)
    c = np.asarray(fit.centroid_m)
    S = np.asarray(fit.singular_values)
    vt = np.asarray(fit.axes)
    if S[1] < 1e-6:
        raise DataError(f"{str(p)!r}: the positions lie on a line (singular values {S.tolist()}); no plane to fit")
    n = vt[2] if vt[2][2] >= 0 else -vt[2]
    x_axis = vt[0]
    plane0 = TissuePlane(c, x_axis, n)
    uv, _ = plane0.to_tissue(P)
    lo = uv.min(axis=0)
    plane = TissuePlane(plane0.to_robot(lo[None, :], 0.0)[0], x_axis, n)
    uv, _ = plane.to_tissue(P)
    uv = np.maximum(uv, 0.0)
    rows = _rows(uv, row_gap)
    valid = np.ones(len(values), dtype=bool)
    for r in np.unique(rows):
        m = rows == r
        x = values[m]
        med = _running_median(x, 15)
        res = x - med
        mad = float(np.median(np.abs(res - np.median(res)))) * 1.4826
        if mad > 0:
            valid[np.flatnonzero(m)[np.abs(res) > outlier_mads * mad]] = False
    corrected = values.copy()
    base: dict[int, float] = {}
    if detrend:
        for r in np.unique(rows):
            m = (rows == r) & valid
            if m.sum() >= 3:
                base[int(r)] = float(np.quantile(values[m], baseline_quantile))
        if base:
            ref = float(np.median(list(base.values())))
            for r, b in base.items():
                corrected[rows == r] += ref - b
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    info = {
        "n": int(len(values)),
        "rows": int(rows.max() + 1),
        "outliers": int((~valid).sum()),
        "plane_singular_values_m": S.tolist(),
        "row_baselines": base,
        "row_gap_m": row_gap,
        "outlier_mads": outlier_mads,
        "baseline_quantile": baseline_quantile,
        "detrend": detrend,
    }
    return SweepRecording(p.stem, uv, corrected, values, P, rows, valid, plane, sha, info)


class RecordedTissue:
    """A recorded stiffness map served as a measurement source (``Tissue`` protocol).

    ``values`` (ny, nx) on ``workspace``'s grid; readings are bilinear in it, plus
    Gaussian noise of ``noise`` times the map's range. Points are in metres.
    """

    def __init__(self, workspace: Workspace, values: ArrayLike, *, noise: float = 0.0) -> None:
        from scipy.interpolate import RegularGridInterpolator

        v = np.asarray(values, dtype=np.float64).reshape(workspace.ny, workspace.nx)
        if not np.all(np.isfinite(v)):
            raise DataError("a recorded map must be finite everywhere")
        if not (noise >= 0 and math.isfinite(noise)):
            raise DataError(f"noise must be >= 0; got {noise!r}")
        self.workspace = workspace
        self.values = v
        self.noise = float(noise)
        self.range = float(v.max() - v.min())
        if not self.range > 1e-9 * max(float(np.abs(v).max()), 1e-300):
            raise NoContrastError(f"the recorded map has no contrast (max - min = {self.range:.3g}): its boundary is "
                                  "undefined, so it cannot be replayed as a phantom")
        xs, ys = workspace.axes
        self._f = RegularGridInterpolator((ys, xs), v, method="linear", bounds_error=False, fill_value=None)

    @classmethod
    def from_recording(cls, rec: SweepRecording, workspace: Workspace, *, noise: float = 0.0) -> RecordedTissue:
        return cls(workspace, rec.stiffness_map(workspace), noise=noise)

    def truth(self, points: ArrayLike) -> F64:
        p = as_points(points)
        return np.asarray(self._f(p[:, ::-1]), dtype=np.float64)

    def measure(self, points: ArrayLike, rng: np.random.Generator) -> F64:
        y = self.truth(points)
        if self.noise > 0:
            y = y + rng.normal(0.0, self.noise * self.range, size=len(y))
        return y


def store_recording(store: Any, rec: SweepRecording, *, source: str) -> str:
    """Write ``rec`` to a :class:`~palpate.runs.store.SessionStore` as a ``recording``
    session (raw readings in ``raw``, corrected in ``value``, rows as batches); its id."""
    from palpate.runs.store import MeasurementRow

    spec = {
        "source": source,
        "name": rec.name,
        "sha256": rec.sha256,
        "plane": rec.plane.to_dict() if rec.plane else None,
        "import": rec.info,
    }
    sid = store.create_session("recording", spec)
    rows = [
        MeasurementRow(
            seq=i,
            t=float(i),
            x=float(rec.positions[i, 0]),
            y=float(rec.positions[i, 1]),
            z=float(rec.positions[i, 2]),
            u=float(rec.uv[i, 0]),
            v=float(rec.uv[i, 1]),
            depth=None,
            value=float(rec.values[i]),
            raw=float(rec.raw[i]),
            deflection=None,
            target_u=None,
            target_v=None,
            iteration=0,
            batch=int(rec.rows[i]),
            waypoint=-1,
            valid=bool(rec.valid[i]),
        )
        for i in range(len(rec.values))
    ]
    with store.lock(sid):
        store.append_many(sid, rows)
        if rec.plane is not None:
            store.set_plane(sid, rec.plane.to_dict())
        store.set_status(sid, "complete")
    return str(sid)


def recording_from_store(store: Any, session_id: str) -> SweepRecording:
    """The :class:`SweepRecording` of an imported session."""
    info = store.info(session_id)
    if info.kind != "recording":
        raise DataError(f"session {session_id} is a {info.kind!r} session, not a recording")
    a = store.arrays(session_id)
    plane = TissuePlane.from_dict(info.spec["plane"]) if info.spec.get("plane") else None
    return SweepRecording(
        str(info.spec.get("name", session_id)),
        np.column_stack([a["u"], a["v"]]),
        a["value"],
        a["raw"],
        np.column_stack([a["x"], a["y"], a["z"]]),
        a["batch"].astype(np.intp),
        a["valid"].astype(bool),
        plane,
        str(info.spec.get("sha256", "")),
        dict(info.spec.get("import", {})),
    )
