"""The probe's filter lag: what it is, how to measure it, and how to undo it.

The firmware's 50-sample moving average (:mod:`palpate.probe.filter`) reports, at time
``t``, the mean of the samples taken over ``[t - (N - 1)/f, t]``: a feature under the tip
shows up ``(N - 1) / (2 f)`` seconds late (the centre of the window; 81.7 ms for
``N = 50`` at ``f = 300`` Hz, about ``N / (2 f)`` = 83 ms), that is further along the
direction of travel by ``speed * lag``. A forward and a backward pass over the same line
are therefore shifted against each other by twice that distance.

* :func:`filter_lag` - the lag implied by the filter's length and rate, seconds;
* :func:`pass_lag` - the lag measured from a forward and a backward pass over one line:
  the one-way shift, metres, that best aligns the two profiles' derivatives
  (cross-correlation; the derivative ignores the baseline offset between passes);
* :func:`edge_positions` - where a profile rises and falls most steeply (the edges of an
  inclusion), metres;
* :func:`place_at_filter_centre` - the positions (m, d) the probe had ``lag`` seconds
  before each sample, interpolated along the measured path (the correction);
* :func:`shift_back` - the same for a trace without timestamps, by sample count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import gaussian_filter1d, median_filter

from palpate.errors import ConfigError, DataError
from palpate.probe.spec import FILTER_WINDOW, SAMPLE_RATE_HZ

__all__ = [
    "filter_lag",
    "FILTER_LAG_S",
    "PassLag",
    "pass_lag",
    "edge_positions",
    "place_at_filter_centre",
    "shift_back",
]

F64 = NDArray[np.float64]


def filter_lag(window: int = FILTER_WINDOW, rate_hz: float = SAMPLE_RATE_HZ) -> float:
    """The delay, seconds, of a ``window``-sample causal moving average at ``rate_hz``:
    ``(window - 1) / (2 rate_hz)``, the age of its window's centre."""
    if not (isinstance(window, int | np.integer) and window >= 1):
        raise ConfigError(f"filter window must be an integer >= 1 samples; got {window!r}")
    if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"sample rate must be a positive number of Hz; got {rate_hz!r}")
    return (int(window) - 1) / (2.0 * float(rate_hz))


#: The PALP probe's lag: the 50-sample moving average at 300 Hz, seconds.
FILTER_LAG_S = filter_lag()


def _profile(pos: F64, val: F64, grid: F64, smooth_m: float, step_m: float) -> F64:
    """``val`` at ``pos`` resampled on ``grid`` (NaN outside), despiked and smoothed."""
    o = np.argsort(pos, kind="stable")
    p, v = pos[o], val[o]
    v = median_filter(v, size=min(15, max(1, len(v) // 4) | 1), mode="nearest")
    out = np.interp(grid, p, v, left=np.nan, right=np.nan)
    ok = np.isfinite(out)
    if ok.sum() > 3 and smooth_m > 0:
        out[ok] = gaussian_filter1d(out[ok], smooth_m / step_m, mode="nearest")
    return out


def _direction(pos: F64) -> float:
    d = float(pos[-1] - pos[0])
    if d == 0:
        raise DataError("a pass must move along its line (first and last position are equal)")
    return math.copysign(1.0, d)


def _clean(pos: ArrayLike, val: ArrayLike, name: str) -> tuple[F64, F64]:
    p = np.asarray(pos, dtype=np.float64).reshape(-1)
    v = np.asarray(val, dtype=np.float64).reshape(-1)
    if p.shape != v.shape:
        raise DataError(f"the {name} pass has {p.size} positions but {v.size} values")
    ok = np.isfinite(p) & np.isfinite(v)
    if ok.sum() < 10:
        raise DataError(f"the {name} pass needs at least 10 finite samples, got {int(ok.sum())}")
    return p[ok], v[ok]


@dataclass(frozen=True)
class PassLag:
    """The lag between a forward and a backward pass over one line.

    ``distance_m``: the one-way lag along the direction of travel, metres (a reading
    sits that far past where it was measured), by cross-correlation; ``correlation``:
    the normalized correlation of the aligned derivative profiles (1 = identical shape);
    ``edges_before`` / ``edges_after``: the largest distance, metres, between the two
    passes' edge positions (:func:`edge_positions`) before and after moving each pass
    back by ``distance_m``. ``edge_distance_m``: the lag the edges alone imply (half
    their mean shift between the passes) and ``edges_after_edge`` the largest edge
    distance left after correcting by it (one parameter for two edges).
    """

    distance_m: float
    correlation: float
    edges_before: float
    edges_after: float
    edge_distance_m: float = math.nan
    edges_after_edge: float = math.nan

    def seconds(self, speed: float) -> float:
        """The lag in seconds at ``speed`` m/s."""
        if not (math.isfinite(speed) and speed > 0):
            raise ConfigError(f"speed must be a positive number of m/s; got {speed!r}")
        return self.distance_m / speed


def edge_positions(pos: ArrayLike, val: ArrayLike, *, step_m: float = 0.05e-3, smooth_m: float = 0.5e-3) -> tuple[float, float]:
    """Where the profile ``val`` (n,) over ``pos`` (n,) m rises and falls most steeply:
    ``(rise, fall)`` in metres, increasing-position coordinates (the two edges of a
    stiff inclusion crossed by the line), refined to a fraction of ``step_m``."""
    p, v = _clean(pos, val, "profile")
    grid = np.arange(p.min(), p.max(), step_m)
    f = _profile(p, v, grid, smooth_m, step_m)
    g = np.gradient(f, step_m)
    g = np.where(np.isfinite(g), g, 0.0)
    out = []
    for s in (g, -g):
        i = int(np.argmax(s))
        x = grid[i]
        if 0 < i < len(s) - 1:
            a, b, c = s[i - 1], s[i], s[i + 1]
            den = a - 2 * b + c
            if den < 0:
                x += 0.5 * (a - c) / den * step_m
        out.append(float(x))
    return out[0], out[1]


def _edges_gap(fp: F64, fv: F64, bp: F64, bv: F64, d: float, step_m: float, smooth_m: float) -> tuple[float, float]:
    """The largest edge distance after moving both passes back by ``d``, and the
    residual one-way shift ``d_edge`` the edges still show (forward minus backward,
    along the forward direction, halved)."""
    df, db = _direction(fp), _direction(bp)
    ef = np.array(edge_positions(fp - df * d, fv, step_m=step_m, smooth_m=smooth_m))
    eb = np.array(edge_positions(bp - db * d, bv, step_m=step_m, smooth_m=smooth_m))
    return float(np.max(np.abs(ef - eb))), float(df * np.mean(ef - eb) / 2)


def pass_lag(
    forward_pos: ArrayLike,
    forward: ArrayLike,
    backward_pos: ArrayLike,
    backward: ArrayLike,
    *,
    step_m: float = 0.05e-3,
    max_lag_m: float = 6e-3,
    smooth_m: float = 0.5e-3,
    edge_window_m: float | None = None,
) -> PassLag:
    """The one-way lag between two passes over the same line in opposite directions.

    Each pass is its positions along the line (n_i,) m **in the order they were
    sampled** (the direction of travel follows from it) and values (n_i,). A lagged
    reading lies ``d`` further along its direction of travel than where it was taken,
    so the passes agree once each is moved back by ``d``: the ``d`` in ``[0,
    max_lag_m]`` maximizing the correlation of the two profiles' derivatives on a
    ``step_m`` grid (smoothed over ``smooth_m``), refined by a parabola through the best
    three. ``edge_window_m``: correlate only within that distance of the inclusion's two
    edges (each the midpoint of the two passes' :func:`edge_positions`, which the lag
    does not move), so that the shape of the profile away from its edges does not
    weigh in; None: the whole profile.
    """
    fp, fv = _clean(forward_pos, forward, "forward")
    bp, bv = _clean(backward_pos, backward, "backward")
    df, db = _direction(fp), _direction(bp)
    if df == db:
        raise DataError("the two passes run in the same direction; the lag needs one each way")
    lo = max(fp.min(), bp.min()) - max_lag_m
    hi = min(fp.max(), bp.max()) + max_lag_m
    if hi - lo < 8 * step_m + 2 * max_lag_m:
        raise DataError("the passes barely overlap; they must cover the same line")
    grid = np.arange(lo, hi, step_m)
    window = np.ones(len(grid), dtype=bool)
    if edge_window_m is not None:
        if not (math.isfinite(edge_window_m) and edge_window_m > 0):
            raise ConfigError(f"edge_window_m must be None or a positive length in metres; got {edge_window_m!r}")
        mid = (np.array(edge_positions(fp, fv, step_m=step_m, smooth_m=smooth_m))
               + np.array(edge_positions(bp, bv, step_m=step_m, smooth_m=smooth_m))) / 2
        window = np.min(np.abs(grid[:, None] - mid[None, :]), axis=1) <= edge_window_m
    ks = np.arange(0, int(round(max_lag_m / step_m)) + 1)
    scores = np.full(len(ks), -np.inf)
    for j, k in enumerate(ks):
        d = k * step_m
        gf = np.gradient(_profile(fp - df * d, fv, grid, smooth_m, step_m))
        gb = np.gradient(_profile(bp - db * d, bv, grid, smooth_m, step_m))
        ok = np.isfinite(gf) & np.isfinite(gb) & window
        if ok.sum() < 8:
            continue
        a, b = gf[ok] - gf[ok].mean(), gb[ok] - gb[ok].mean()
        den = float(np.sqrt((a * a).sum() * (b * b).sum()))
        scores[j] = float((a * b).sum() / den) if den > 0 else -np.inf
    j = int(np.argmax(scores))
    if not np.isfinite(scores[j]):
        raise DataError("the passes have no overlapping structure to align")
    d = ks[j] * step_m
    if 0 < j < len(ks) - 1 and np.isfinite(scores[j - 1]) and np.isfinite(scores[j + 1]):
        a, b, c = scores[j - 1], scores[j], scores[j + 1]
        den = a - 2 * b + c
        if den < 0:
            d += 0.5 * (a - c) / den * step_m
    before, d_edge = _edges_gap(fp, fv, bp, bv, 0.0, step_m, smooth_m)
    after, _ = _edges_gap(fp, fv, bp, bv, float(d), step_m, smooth_m)
    after_edge, _ = _edges_gap(fp, fv, bp, bv, d_edge, step_m, smooth_m)
    return PassLag(float(d), float(scores[j]), before, after, d_edge, after_edge)


def place_at_filter_centre(t: ArrayLike, positions: ArrayLike, lag: float) -> F64:
    """Where the probe was ``lag`` seconds before each sample: ``positions`` (n, d) at
    times ``t`` (n,) s (increasing; one continuous slide), interpolated linearly along
    the sampled path and extrapolated along its first segment before the first sample.
    ``lag = 0`` returns a copy."""
    T = np.asarray(t, dtype=np.float64).reshape(-1)
    P = np.asarray(positions, dtype=np.float64)
    P2 = P.reshape(len(T), -1) if P.size else P.reshape(0, 1)
    if len(P2) != len(T):
        raise DataError(f"{len(T)} times but {len(P2)} positions")
    if not (math.isfinite(lag) and lag >= 0):
        raise ConfigError(f"lag must be a non-negative number of seconds; got {lag!r}")
    if lag == 0 or len(T) == 0:
        return P.copy()
    if np.any(np.diff(T) < 0):
        raise DataError("sample times must not decrease within a slide")
    if len(T) == 1:
        return P.copy()
    q = T - lag
    out = np.empty_like(P2)
    for c in range(P2.shape[1]):
        out[:, c] = np.interp(q, T, P2[:, c])
    early = q < T[0]
    if early.any():
        dt = T[1] - T[0]
        vel = (P2[1] - P2[0]) / dt if dt > 0 else np.zeros(P2.shape[1])
        out[early] = P2[0] + (q[early] - T[0])[:, None] * vel
    return out.reshape(P.shape)


def shift_back(positions: ArrayLike, samples: float) -> F64:
    """Positions (n, d) moved back by ``samples`` (fractional) along a trace sampled at a
    constant rate: the position of the sample ``samples`` earlier, extrapolated along
    the first steps before the trace began."""
    P = np.asarray(positions, dtype=np.float64)
    n = len(P)
    return place_at_filter_centre(np.arange(n, dtype=np.float64), P, float(samples)) if n else P.copy()
