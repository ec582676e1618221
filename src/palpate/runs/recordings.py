"""Recorded dVRK palpation sweeps: import, clean, map, and replay as a ``Tissue``.

The sweep files (``value,x_m,y_m,z_m,r11..r33``: a probe reading and the PSM tool-tip
pose in the robot's base frame, one row per sample) are turned into 2D tissue data:

1. **Plane.** The positions are fitted by SVD; the tissue frame's ``u`` axis is the first
   principal direction (along the sweeps), ``v`` the second, the normal the third. The
   samples are projected and shifted so the region starts at (0, 0).
2. **Rows.** A new row starts where ``v`` jumps by more than ``row_gap`` (1 mm) or ``u``
   jumps back by more than 10 mm between consecutive samples.
3. **Outliers.** A sample further from the running median of its row (window 15
   samples) than both ``outlier_mads`` (6) robust deviations of the row's residuals and
   ``min_deviation`` (8) times the probe's noise (reading units; by default the
   recording's own, from consecutive differences) is kept in the log but marked invalid.
4. **Drift.** The drift-aware model (:mod:`palpate.gp.drift`) fits the map jointly with
   a per-row baseline (none, one offset per row, or an offset plus a slowly varying
   term along the row), chosen by evidence; the fitted baseline is subtracted. The
   same cleaning (:func:`clean_samples`) serves recordings, their replays and simulated
   sweeps (:mod:`palpate.runs.sweeps`).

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
from shapely.geometry.base import BaseGeometry

from palpate.errors import DataError, NoContrastError
from palpate.geometry import Workspace, as_points
from palpate.gp.drift import DriftOptions, fit_drift
from palpate.gp.model import GaussianProcess, GPHyperparameters
from palpate.probe.recording import read_dvrk_sweep
from palpate.tissue.plane import TissuePlane, fit_plane

__all__ = [
    "SweepRecording",
    "RecordedTissue",
    "clean_samples",
    "flag_outliers",
    "import_recording",
    "recording_from_arrays",
    "recording_from_store",
    "store_recording",
]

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

    @property
    def row_spacing(self) -> float:
        """The median distance (m) between neighbouring rows across the sweep (each row
        at the median ``v`` of its samples); 0 with one row."""
        v = np.sort([float(np.median(self.uv[self.rows == r, 1])) for r in np.unique(self.rows[self.valid])])
        return float(np.median(np.diff(v))) if len(v) > 1 else 0.0

    @property
    def support(self) -> BaseGeometry:
        """The scanned area (a shapely polygon, tissue coordinates, m): the convex hull of
        the valid samples widened by half the row spacing (by the map lengthscale with one
        row), so that it reaches halfway to the next row a raster would have had. Beyond it
        the map extrapolates; :meth:`region` claims no tumor there."""
        from shapely.geometry import MultiPoint

        reach = 0.5 * self.row_spacing or float(np.min(self.map_lengthscale))
        return MultiPoint(self.uv[self.valid]).convex_hull.buffer(reach)

    def region(self, workspace: Workspace, alpha: float = 0.7, *, mean: ArrayLike | None = None) -> BaseGeometry:
        """The tumor region of the recording's map on ``workspace``: ``{mu > h}`` at the
        implicit level ``alpha`` (0.7 on the thesis's phantoms) over the scanned area,
        clipped to it (:attr:`support`). ``mean``: :meth:`stiffness_map` on ``workspace``
        where the caller has it already (N,)."""
        from palpate.runs.maps import map_region

        mu = self.stiffness_map(workspace) if mean is None else mean
        return map_region(mu, workspace, alpha, support=self.support)

    def without_rows(self, drop: ArrayLike) -> SweepRecording:
        """The recording with the rows ``drop`` left out, cleaned again from the raw
        readings with the same settings (the drift model refitted)."""
        keep = ~np.isin(self.rows, np.asarray(drop).reshape(-1))
        if keep.sum() < 10:
            raise DataError(f"dropping rows {np.asarray(drop).tolist()} leaves {int(keep.sum())} samples")
        _, rows = np.unique(self.rows[keep], return_inverse=True)
        rows = rows.astype(np.intp)
        i = self.info
        values, valid, clean = clean_samples(
            self.uv[keep], self.raw[keep], rows, outlier_mads=float(i.get("outlier_mads", 6.0)),
            min_deviation=float(i.get("outlier_min_deviation", 8.0)), probe_noise=i.get("noise_units"),
            detrend=bool(i.get("detrend", True)),
        )
        info = {**i, **clean, "n": int(keep.sum()), "rows": int(rows.max() + 1)}
        return SweepRecording(self.name, self.uv[keep], values, self.raw[keep], self.positions[keep], rows, valid,
                              self.plane, self.sha256, info)

    @property
    def map_lengthscale(self) -> float | tuple[float, float]:
        """The map lengthscale, m: the drift model's pair (along, across the rows), each
        at least 2.5 mm; 2.5 mm without the model."""
        ell = self.info.get("map_lengthscale_m")
        if ell is None:
            return 2.5e-3
        lu, lv = (float(e) for e in np.maximum(np.asarray(ell, dtype=np.float64), 2.5e-3))
        return (lu, lv)

    def stiffness_map(
        self, workspace: Workspace, *, cell: float = 1e-3, lengthscale: float | tuple[float, float] | None = None, noise_std: float = 0.05
    ) -> F64:
        """GP mean (N,) of the valid samples on ``workspace.grid``: samples are averaged
        over ``cell`` x ``cell`` m cells first (keeps the exact GP small); Matern 3/2,
        ``lengthscale`` m (None: :attr:`map_lengthscale`), ``noise_std`` a fraction of the
        range, baseline mean."""
        lengthscale = self.map_lengthscale if lengthscale is None else lengthscale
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


def _noise_units(values: F64, rows: NDArray[np.intp]) -> float:
    """The probe's noise (reading units) as the recording shows it: the median over rows
    of the robust deviation (1.4826 MAD) of consecutive differences over sqrt(2)."""
    est = []
    for r in np.unique(rows):
        x = values[(rows == r) & np.isfinite(values)]
        if len(x) >= 5:
            d = np.diff(x)
            est.append(1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0))
    return float(np.median(est)) if est else 0.0


def flag_outliers(
    values: F64,
    rows: NDArray[np.intp],
    *,
    outlier_mads: float = 6.0,
    min_deviation: float = 8.0,
    probe_noise: float | None = None,
    window: int = 15,
) -> tuple[NDArray[np.bool_], float]:
    """Valid mask (m,) and the noise unit used: a sample is an outlier when it is further
    from its row's running median (``window`` samples) than both ``outlier_mads`` robust
    deviations of that row's residuals and ``min_deviation`` times ``probe_noise``
    (reading units; None: :func:`_noise_units` of the recording). The floor keeps a
    smooth row, whose residual spread is far below the probe's noise, from losing its
    ordinary samples."""
    noise = _noise_units(values, rows) if probe_noise is None else float(probe_noise)
    if not (noise >= 0 and math.isfinite(noise)):
        raise DataError(f"probe_noise must be >= 0 reading units; got {probe_noise!r}")
    valid = np.isfinite(values)
    for r in np.unique(rows):
        m = np.flatnonzero((rows == r) & valid)
        if len(m) < 3:
            continue
        x = values[m]
        res = x - _running_median(x, window)
        mad = float(np.median(np.abs(res - np.median(res)))) * 1.4826
        limit = max(outlier_mads * mad, min_deviation * noise)
        if limit > 0:
            valid[m[np.abs(res) > limit]] = False
    return valid, noise


def clean_samples(
    uv: F64,
    raw: F64,
    rows: NDArray[np.intp],
    *,
    outlier_mads: float = 6.0,
    min_deviation: float = 8.0,
    probe_noise: float | None = None,
    detrend: bool = True,
    drift: DriftOptions | None = None,
) -> tuple[F64, NDArray[np.bool_], dict[str, Any]]:
    """Outliers and drift of sliding samples: ``(values (m,), valid (m,), info)``.

    ``uv`` (m, 2) m, ``raw`` (m,) readings, ``rows`` (m,) the slide of each sample in
    the order taken. Outliers by :func:`flag_outliers`; then, with ``detrend``, the
    drift-aware model (:func:`palpate.gp.drift.fit_drift`, chosen by evidence) and
    ``values = raw - baseline``; without it ``values = raw``. The same cleaning serves
    imported recordings, their replays and a live session's slides."""
    valid, noise = flag_outliers(raw, rows, outlier_mads=outlier_mads, min_deviation=min_deviation, probe_noise=probe_noise)
    info: dict[str, Any] = {
        "outliers": int((~valid).sum()),
        "outlier_mads": outlier_mads,
        "outlier_min_deviation": min_deviation,
        "noise_units": noise,
        "detrend": detrend,
    }
    values = raw.astype(np.float64).copy()
    if detrend and valid.sum() >= 10:
        y = np.where(valid, raw, np.nan)
        fit = fit_drift(uv, y, rows, options=drift)
        values = raw - fit.baseline
        info["drift"] = fit.to_dict()
        h = fit.hyper[fit.model]
        info["map_lengthscale_m"] = [h["lengthscale_u"], h["lengthscale_v"]]
    return values, valid, info


def import_recording(
    path: str | os.PathLike[str],
    *,
    row_gap: float = 1e-3,
    outlier_mads: float = 6.0,
    min_deviation: float = 8.0,
    probe_noise: float | None = None,
    detrend: bool = True,
    drift: DriftOptions | None = None,
) -> SweepRecording:
    """Import a sweep CSV into tissue coordinates (see the module docstring)."""
    p = Path(path)
    sweep = read_dvrk_sweep(p)
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    return recording_from_arrays(p.stem, sweep.value, sweep.position_m, sha=sha, source=str(p), row_gap=row_gap,
                                 outlier_mads=outlier_mads, min_deviation=min_deviation, probe_noise=probe_noise,
                                 detrend=detrend, drift=drift)


def recording_from_arrays(
    name: str,
    values: ArrayLike,
    positions: ArrayLike,
    *,
    sha: str = "",
    source: str = "",
    row_gap: float = 1e-3,
    outlier_mads: float = 6.0,
    min_deviation: float = 8.0,
    probe_noise: float | None = None,
    detrend: bool = True,
    drift: DriftOptions | None = None,
) -> SweepRecording:
    """A :class:`SweepRecording` of readings ``values`` (m,) taken at tool-tip
    ``positions`` (m, 3) m in the robot frame, in the order taken (steps 1 to 4 of the
    module docstring); ``source`` names them in errors."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    P = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(values) != len(P) or len(values) < 10:
        raise DataError(f"{source or name}: {len(values)} readings at {len(P)} positions; a sweep needs at least 10 of each, one per reading")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(values))):
        raise DataError(f"{source or name}: non-finite readings or positions")
    p = Path(source or name)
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
    corrected, valid, clean = clean_samples(uv, values, rows, outlier_mads=outlier_mads, min_deviation=min_deviation,
                                            probe_noise=probe_noise, detrend=detrend, drift=drift)
    info = {
        "n": int(len(values)),
        "rows": int(rows.max() + 1),
        "plane_singular_values_m": S.tolist(),
        "row_gap_m": row_gap,
        **clean,
    }
    return SweepRecording(name, uv, corrected, values, P, rows, valid, plane, sha, info)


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
