"""Characterization figures of thesis section 2.3, from recorded traces.

The functions take plain arrays in any one unit (metres from the chain, or the raw
units of a recording) and return results in that unit; nothing here converts units
behind the caller's back.

* :func:`trace_noise` - noise sigma of a trace: the std of a rest trace (detrended), or,
  for a sliding trace with signal in it, a robust residual about a running median
  (``1.4826 * MAD``);
* :func:`sensitivity` - ``k_sigma * sigma`` (4 sigma) and, for metres, the force ``k * 4
  sigma`` (4 mN in the thesis);
* :func:`snr` - peak over baseline, divided by the noise (40:1 in the thesis under 1 mm
  of skin);
* :func:`repeatability` - RMS difference of repeated traces from their mean, its
  standard error, and the normalized RMS difference;
* :func:`hysteresis` - forward versus backward pass over the same line, with the lag
  between them (the moving average lags along the direction of travel);
* :func:`sweep_frame`, :func:`split_rows`, :func:`characterize_sweeps` - the same
  figures for recorded dVRK sweeps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import median_filter
from scipy.signal import savgol_filter

from palpate.errors import ConfigError, DataError
from palpate.probe.lag import PassLag, filter_lag, pass_lag
from palpate.probe.recording import DvrkSweep
from palpate.probe.spec import DETECTION_SIGMAS, SPRING_RATE_N_PER_M

__all__ = [
    "trace_noise",
    "Sensitivity",
    "sensitivity",
    "snr",
    "Repeatability",
    "repeatability",
    "Hysteresis",
    "hysteresis",
    "sweep_frame",
    "split_rows",
    "RowFigures",
    "SweepReport",
    "characterize_sweeps",
    "SweepLag",
    "sweep_lag",
]


def _finite(x: ArrayLike, name: str, minimum: int = 3) -> NDArray[np.float64]:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    a = a[np.isfinite(a)]
    if a.size < minimum:
        raise DataError(f"{name} needs at least {minimum} finite samples, got {a.size}")
    return a


def trace_noise(values: ArrayLike, *, window: int | None = None) -> float:
    """Noise sigma of a ``(n,)`` trace, in the trace's units.

    ``window=None``: the trace is a baseline (no signal): std after removing a fitted
    line. ``window=w``: the trace carries signal: ``1.4826 * MAD`` of the residual about a
    local quadratic fit over ``w`` samples (Savitzky-Golay; ``w`` made odd), robust to
    isolated outliers; it removes signal slower than ``w`` samples. Samples of a
    trace that was already filtered are correlated, so this is the noise *of that trace*.
    """
    v = _finite(values, "trace_noise")
    if window is None:
        i = np.arange(v.size, dtype=np.float64)
        return float(np.std(v - np.polyval(np.polyfit(i, v, 1), i), ddof=1))
    if int(window) != window or window < 3:
        raise ConfigError(f"window must be an integer >= 3 samples, got {window!r}")
    if v.size <= window:
        raise DataError(f"trace_noise needs more than window={window} samples, got {v.size}")
    r = v - savgol_filter(v, int(window) | 1, 2, mode="interp")
    return float(1.4826 * np.median(np.abs(r - np.median(r))))


@dataclass(frozen=True)
class Sensitivity:
    """Smallest detectable deflection and force.

    ``threshold`` is ``k_sigma * sigma`` in the input's units; ``force_n`` is
    ``spring_rate * threshold`` when the input is metres (else NaN).
    """

    sigma: float
    k_sigma: float
    threshold: float
    force_n: float


def sensitivity(
    sigma: float,
    *,
    k_sigma: float = DETECTION_SIGMAS,
    metres: bool = True,
    spring_rate_n_per_m: float = SPRING_RATE_N_PER_M,
) -> Sensitivity:
    """``k_sigma`` sigma (4 sigma: 52 um and 4 mN for the thesis's 12.9 um)."""
    if not (math.isfinite(sigma) and sigma >= 0):
        raise DataError(f"sigma must be finite and >= 0, got {sigma!r}")
    thr = k_sigma * sigma
    return Sensitivity(sigma, k_sigma, thr, thr * spring_rate_n_per_m if metres else math.nan)


def snr(values: ArrayLike, sigma: float, *, window: int = 15) -> float:
    """Signal-to-noise ratio of a sliding trace over an inclusion.

    ``(max of the running median of `window` samples - median of the trace) / sigma``:
    the peak's height above the soft-tissue baseline (the trace's median), in noise
    sigmas. The running median keeps one outlier from posing as the peak.
    """
    v = _finite(values, "snr")
    if not (math.isfinite(sigma) and sigma > 0):
        raise DataError(f"sigma must be positive, got {sigma!r}")
    smooth = median_filter(v, size=max(1, min(int(window), v.size)), mode="nearest")
    return float((smooth.max() - np.median(v)) / sigma)


@dataclass(frozen=True)
class Repeatability:
    """Agreement of ``n`` repeated traces on a common grid (input units).

    ``rms_difference``: RMS over traces and positions of ``trace - mean trace``;
    ``standard_error``: ``rms_difference / sqrt(n)`` (the thesis's 0.931 um over 10
    trials reads as this); ``nrmsd``: ``rms_difference / (max - min of the mean trace)``,
    dimensionless.
    """

    n: int
    rms_difference: float
    standard_error: float
    nrmsd: float


def repeatability(traces: ArrayLike) -> Repeatability:
    """Repeatability of ``(n, m)`` traces sampled at the same ``m`` positions (n >= 2)."""
    t = np.asarray(traces, dtype=np.float64)
    if t.ndim != 2 or t.shape[0] < 2 or t.shape[1] < 2:
        raise DataError(f"repeatability needs an (n >= 2, m >= 2) array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise DataError("repeatability traces must be finite (resample them first)")
    mean = t.mean(axis=0)
    rms = float(np.sqrt(np.mean((t - mean) ** 2)))
    span = float(mean.max() - mean.min())
    return Repeatability(
        t.shape[0], rms, rms / math.sqrt(t.shape[0]), rms / span if span > 0 else math.nan
    )


@dataclass(frozen=True)
class Hysteresis:
    """Forward versus backward pass over the same line (input units; positions in m).

    ``max_difference`` / ``rms_difference``: of ``forward - backward`` on the overlap;
    ``lag_m``: the shift of the backward pass that best aligns it (mostly the moving
    average's lag, twice, in opposite directions); ``max_difference_aligned`` /
    ``rms_difference_aligned``: after that shift; ``offset``: the median difference after
    the shift (baseline drift between passes) and ``max_difference_residual`` what is left
    after removing it too; ``within``: ``max_difference / (4 sigma)`` when ``sigma`` is
    given (the thesis's criterion: hysteresis within 4 sigma).
    """

    max_difference: float
    rms_difference: float
    lag_m: float
    max_difference_aligned: float
    rms_difference_aligned: float
    offset: float
    max_difference_residual: float
    within: float
    n: int


def _resample(
    pos: NDArray[np.float64], val: NDArray[np.float64], grid: NDArray[np.float64]
) -> NDArray[np.float64]:
    o = np.argsort(pos, kind="stable")
    return np.interp(grid, pos[o], val[o], left=np.nan, right=np.nan)


def hysteresis(
    forward_pos_m: ArrayLike,
    forward: ArrayLike,
    backward_pos_m: ArrayLike,
    backward: ArrayLike,
    *,
    step_m: float = 0.25e-3,
    max_lag_m: float = 5e-3,
    sigma: float | None = None,
) -> Hysteresis:
    """Compare a forward and a backward pass, each ``(n_i,)`` values at ``(n_i,)`` positions.

    Both are resampled every ``step_m`` on the overlap of their position ranges; the lag
    is searched over ``+-max_lag_m`` in steps of ``step_m``.
    """
    fp, fv = np.asarray(forward_pos_m, float).ravel(), np.asarray(forward, float).ravel()
    bp, bv = np.asarray(backward_pos_m, float).ravel(), np.asarray(backward, float).ravel()
    if fp.shape != fv.shape or bp.shape != bv.shape:
        raise DataError("each pass needs as many positions as values")
    lo, hi = max(fp.min(), bp.min()), min(fp.max(), bp.max())
    if hi - lo < 4 * step_m:
        raise DataError(
            f"the passes overlap over {max(hi - lo, 0) * 1e3:.2f} mm only; they must cover the same line"
        )
    grid = np.arange(lo, hi, step_m)
    f = _resample(fp, fv, grid)
    b = _resample(bp, bv, grid)
    d = f - b
    best = (math.inf, 0.0, math.nan, math.nan, math.nan)
    k_max = int(round(max_lag_m / step_m))
    for k in range(-k_max, k_max + 1):
        shifted = _resample(bp - k * step_m, bv, grid)
        dd = f - shifted
        ok = np.isfinite(dd)
        if ok.sum() < max(4, grid.size // 2):
            continue
        r = float(np.sqrt(np.mean(dd[ok] ** 2)))
        if r < best[0]:
            off = float(np.median(dd[ok]))
            best = (
                r,
                k * step_m,
                float(np.max(np.abs(dd[ok]))),
                off,
                float(np.max(np.abs(dd[ok] - off))),
            )
    mx = float(np.nanmax(np.abs(d)))
    within = mx / (DETECTION_SIGMAS * sigma) if sigma else math.nan
    return Hysteresis(
        mx,
        float(np.sqrt(np.nanmean(d**2))),
        best[1],
        best[2],
        best[0],
        best[3],
        best[4],
        within,
        int(grid.size),
    )


def sweep_frame(
    positions_m: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Tissue-plane coordinates of ``(n, 3)`` robot positions (metres).

    Fits the plane by SVD; returns ``(along, across, height)``, each ``(n,)``: along the
    first principal axis (the sweep direction), the second (between rows), and the
    distance from the plane.
    """
    p = np.asarray(positions_m, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 3:
        raise DataError(f"positions must be (n >= 3, 3), got {p.shape}")
    c = p - p.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    if vt[0, np.argmax(np.abs(vt[0]))] < 0:
        vt[0] = -vt[0]
    return c @ vt[0], c @ vt[1], c @ vt[2]


def split_rows(along_m: ArrayLike, *, min_jump_m: float = 10e-3) -> list[slice]:
    """Split a raster into rows where the along-track position jumps by ``min_jump_m``."""
    a = np.asarray(along_m, dtype=np.float64).ravel()
    cuts = np.flatnonzero(np.abs(np.diff(a)) > min_jump_m) + 1
    edges = np.concatenate([[0], cuts, [a.size]])
    return [
        slice(int(s), int(e)) for s, e in zip(edges[:-1], edges[1:], strict=True) if e - s >= 10
    ]


@dataclass(frozen=True)
class RowFigures:
    """Figures of one row of a sweep file (values in the file's units)."""

    file: str
    row: int
    n: int
    across_m: float
    direction: int
    sigma: float
    snr: float
    peak: float
    baseline: float


@dataclass(frozen=True)
class SweepReport:
    """What :func:`characterize_sweeps` found (values in the files' units).

    ``hysteresis`` pairs each row of the first file with the row of the second whose
    cross-track position is nearest (``pairs`` holds ``(row_a, row_b, |d across| m)``).
    """

    rows: list[RowFigures]
    sigma: float
    sensitivity: Sensitivity
    hysteresis: list[Hysteresis] = field(default_factory=list)
    pairs: list[tuple[int, int, float]] = field(default_factory=list)
    trim_m: float = 0.0
    noise_window: int = 15


def characterize_sweeps(
    sweeps: list[DvrkSweep],
    *,
    trim_m: float = 2e-3,
    noise_window: int = 15,
    max_lag_m: float = 15e-3,
) -> SweepReport:
    """Noise, sensitivity, SNR per row, and hysteresis between two opposite sweep files.

    All files are put in one tissue frame (:func:`sweep_frame` on their joint positions),
    split into rows, and the first ``trim_m`` of each row (the probe settling into
    contact) is dropped; the lag between passes is searched over ``+-max_lag_m`` (the
    firmware's 50-sample average lags by about 25 samples, ~5 mm at these sample spacings,
    in each direction). ``sigma`` is the median of the rows' :func:`trace_noise` with
    ``window=noise_window``. With two files, rows are paired by cross-track position for
    :func:`hysteresis`.
    """
    if not sweeps:
        raise DataError("characterize_sweeps needs at least one sweep")
    allpos = np.concatenate([s.position_m for s in sweeps])
    along, across, _ = sweep_frame(allpos)
    rows: list[RowFigures] = []
    per_file: list[list[tuple[NDArray[np.float64], NDArray[np.float64], float]]] = []
    start = 0
    for s in sweeps:
        n = len(s)
        a, c, v = along[start : start + n], across[start : start + n], s.value
        start += n
        file_rows = []
        for i, sl in enumerate(split_rows(a)):
            ra, rv = a[sl], v[sl]
            direction = 1 if ra[-1] > ra[0] else -1
            keep = np.abs(ra - ra[0]) >= trim_m
            ra, rv = ra[keep], rv[keep]
            if ra.size < noise_window * 2:
                continue
            sig = trace_noise(rv, window=noise_window)
            smooth = median_filter(rv, size=noise_window, mode="nearest")
            rows.append(
                RowFigures(
                    s.path,
                    i,
                    int(ra.size),
                    float(np.median(c[sl])),
                    direction,
                    sig,
                    snr(rv, sig, window=noise_window) if sig > 0 else math.nan,
                    float(smooth.max()),
                    float(np.median(rv)),
                )
            )
            file_rows.append((ra, rv, float(np.median(c[sl]))))
        per_file.append(file_rows)
    if not rows:
        raise DataError("no usable rows in the sweeps")
    sigma = float(np.median([r.sigma for r in rows]))
    hyst: list[Hysteresis] = []
    pairs: list[tuple[int, int, float]] = []
    if len(per_file) >= 2 and per_file[0] and per_file[1]:
        b_across = np.array([r[2] for r in per_file[1]])
        for i, (fa, fv, fc) in enumerate(per_file[0]):
            j = int(np.argmin(np.abs(b_across - fc)))
            ba, bv, bc = per_file[1][j]
            hyst.append(hysteresis(fa, fv, ba, bv, sigma=sigma, max_lag_m=max_lag_m))
            pairs.append((i, j, abs(bc - fc)))
    return SweepReport(
        rows, sigma, sensitivity(sigma, metres=False), hyst, pairs, trim_m, noise_window
    )


@dataclass(frozen=True)
class SweepLag:
    """The filter lag measured on two opposite dVRK sweep files (:func:`sweep_lag`).

    ``passes``: :func:`palpate.probe.lag.pass_lag` of the mean profile of each file's
    ``rows`` rows crossing the inclusion (paired by cross-track position);
    ``step_m``: the median distance between consecutive samples of those rows, so
    ``samples`` = ``passes.distance_m / step_m`` is the lag in samples of the log;
    ``filter_s``: the lag the firmware filter's length and rate imply, seconds;
    ``windowed``: the same cross-correlation restricted to ``edge_window_m`` around the
    inclusion's edges (:func:`palpate.probe.lag.pass_lag`), None when not asked for.

    The estimate, :attr:`lag_m`, is the lag of the edges (``passes.edge_distance_m``:
    the one shift that brings the two directions' rising and falling edges together in
    the least-squares sense); the whole-profile cross-correlation (``passes.distance_m``)
    also aligns the profile's shape away from the edges, which differs between the
    directions on a robot, and is reported beside it.
    """

    passes: PassLag
    step_m: float
    rows: int
    filter_s: float
    windowed: PassLag | None = None

    @property
    def samples(self) -> float:
        """The cross-correlation's lag in samples of the log."""
        return self.passes.distance_m / self.step_m

    @property
    def lag_m(self) -> float:
        """The estimated one-way lag, metres along the direction of travel (the edges')."""
        return self.passes.edge_distance_m

    @property
    def lag_samples(self) -> float:
        """:attr:`lag_m` in samples of the log."""
        return self.lag_m / self.step_m


def sweep_lag(
    sweeps: list[DvrkSweep],
    *,
    rows: int = 4,
    trim_m: float = 2e-3,
    step_m: float = 0.1e-3,
    smooth_m: float = 0.5e-3,
    max_lag_m: float = 6e-3,
    edge_window_m: float | None = 1e-3,
) -> SweepLag:
    """The probe's lag from two sweep files run in opposite directions over the same
    lines: the ``rows`` rows of the first file with the most contrast (smoothed peak
    over median) are paired with the rows of the second nearest in cross-track
    position; each file's rows are averaged (each less its median) into one profile on
    a ``step_m`` grid, and the two profiles go to :func:`palpate.probe.lag.pass_lag`
    (once over the whole profile, and once within ``edge_window_m`` of the edges unless
    it is None)."""
    if len(sweeps) != 2:
        raise DataError(f"the lag needs exactly two sweep files (one each way); got {len(sweeps)}")
    allpos = np.concatenate([s.position_m for s in sweeps])
    along, across, _ = sweep_frame(allpos)
    per: list[list[tuple[NDArray[np.float64], NDArray[np.float64], float, float]]] = []
    start = 0
    for s in sweeps:
        a, c, v = along[start : start + len(s)], across[start : start + len(s)], s.value
        start += len(s)
        out = []
        for sl in split_rows(a):
            ra, rv = a[sl], v[sl]
            keep = np.abs(ra - ra[0]) >= trim_m
            if keep.sum() < 20:
                continue
            sm = median_filter(rv[keep], size=15, mode="nearest")
            out.append((ra[keep], rv[keep], float(np.median(c[sl])), float(sm.max() - np.median(sm))))
        per.append(out)
    if not per[0] or not per[1]:
        raise DataError("each sweep file needs at least one usable row")
    first = sorted(per[0], key=lambda r: -r[3])[: max(1, rows)]
    b_across = np.array([r[2] for r in per[1]])
    second = [per[1][int(np.argmin(np.abs(b_across - r[2])))] for r in first]
    dirs = []
    for group in (first, second):
        d = {int(np.sign(r[0][-1] - r[0][0])) for r in group}
        if len(d) != 1:
            raise DataError("the rows of one sweep file run in both directions; expected one direction per file")
        dirs.append(d.pop())
    lo = max(max(r[0].min() for r in g) for g in (first, second))
    hi = min(min(r[0].max() for r in g) for g in (first, second))
    if hi - lo < 10 * step_m:
        raise DataError("the two sweep files do not cover the same lines")
    grid = np.arange(lo, hi, step_m)
    profiles = []
    for group in (first, second):
        ps = []
        for ra, rv, _, _ in group:
            o = np.argsort(ra, kind="stable")
            p = np.interp(grid, ra[o], rv[o])
            ps.append(p - np.median(p))
        profiles.append(np.mean(ps, axis=0))
    g0 = grid if dirs[0] > 0 else grid[::-1]
    g1 = grid if dirs[1] > 0 else grid[::-1]
    p0 = profiles[0] if dirs[0] > 0 else profiles[0][::-1]
    p1 = profiles[1] if dirs[1] > 0 else profiles[1][::-1]
    passes = pass_lag(g0, p0, g1, p1, step_m=step_m / 2, smooth_m=smooth_m, max_lag_m=max_lag_m)
    windowed = None if edge_window_m is None else pass_lag(g0, p0, g1, p1, step_m=step_m / 2, smooth_m=smooth_m,
                                                           max_lag_m=max_lag_m, edge_window_m=edge_window_m)
    step = float(np.median(np.concatenate([np.abs(np.diff(r[0])) for r in (*first, *second)])))
    return SweepLag(passes, step, len(first), filter_lag(), windowed)
