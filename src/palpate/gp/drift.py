"""A drift-aware measurement model for sliding samples: map + per-slide baseline.

A sliding probe's reading is the tissue's map plus a baseline that belongs to the slide
(a contact): it jumps between slides (a whole-row offset), may step inside one (a
partial-row offset) and creeps (a ramp). The model fitted here is one GP on the samples
of all slides,

``y_i = c + f(x_i) + a_{r_i} + g_{r_i}(s_i) + e_i``

with ``f`` the map (Matern 3/2 in the tissue plane, one lengthscale per axis), ``a_r`` one
offset per slide (variance ``s_o^2``), ``g_r`` a slowly varying baseline along each
slide (Matern 3/2 in the path length ``s``, lengthscale ``l_d``, independent between
slides) and ``e`` the noise. Three nested models are fitted by type-II maximum
likelihood (analytic gradients, L-BFGS-B in log parameters):

* ``"none"``: no baseline term (``c + f + e``),
* ``"offset"``: ``+ a_r``,
* ``"drift"``: ``+ a_r + g_r(s)``.

The model is chosen by the Bayesian information criterion on the log evidence
(``log p(y) - k/2 log n``, ``k`` the hyperparameters, ``n`` the binned observations): a
baseline term is kept only when the evidence pays for it, so sweeps without drift keep
the plain map. Samples are first binned per slide into ``cell`` m of path length (the
mean of a bin with noise variance ``s_n^2 / count``), which keeps the exact GP small; the
fitted baseline is then evaluated at every sample (``DriftFit.baseline``), and
``y - baseline`` is the drift-corrected reading.

The map and the baseline are told apart by what they are: the map is continuous across
slides, the baseline is private to a slide and slower than ``drift_lengthscale_min``
along it. A smooth map cannot follow an inclusion's flat top and steep edge, and a
baseline fitted on every bin takes up that misfit on the slides that cross the
inclusion; so the chosen baseline is refitted on the bins the drift-corrected map calls
healthy (map and baseline alternated, an EM-like loop), where the baseline is the only
thing that differs between slides. A step inside a slide (a partial-row offset) is
found in the residuals over a straight line and fitted as one more baseline term of
that slide (a broad prior of one normalised unit). Values are normalised (median, robust range) inside the fit; every output is in
the caller's units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from palpate.errors import ConfigError, DataError

__all__ = ["DRIFT_MODELS", "DriftModel", "DriftOptions", "DriftFit", "fit_drift", "path_length"]

F64 = NDArray[np.float64]
DriftModel = Literal["none", "offset", "drift"]
DRIFT_MODELS: tuple[DriftModel, ...] = ("none", "offset", "drift")

_S3 = math.sqrt(3.0)
#: Hyperparameter names of each model, in the order of the log-parameter vector.
_PARAMS: dict[str, tuple[str, ...]] = {
    "none": ("signal_std", "lengthscale_u", "lengthscale_v", "noise_std"),
    "offset": ("signal_std", "lengthscale_u", "lengthscale_v", "noise_std", "offset_std"),
    "drift": ("signal_std", "lengthscale_u", "lengthscale_v", "noise_std", "offset_std", "drift_std", "drift_lengthscale"),
}


@dataclass(frozen=True)
class DriftOptions:
    """Settings of :func:`fit_drift` (lengths in metres).

    ``models``: the candidates (a subset of ``"none"``, ``"offset"``, ``"drift"``;
    ``("none",)`` turns the model off). ``cell``: bin length along a slide, m.
    ``lengthscale_bounds``: the map's lengthscale range, m. ``drift_lengthscale_min`` /
    ``_max``: the baseline's lengthscale range along a slide, m (the lower bound is what
    keeps the baseline slower than an inclusion). ``max_bins``: the cell grows until the
    bins are at most this many. ``penalty``: nats per hyperparameter and unit of
    ``log n`` (0.5 is BIC).

    The baseline of a chosen ``"offset"`` or ``"drift"`` model is then anchored on
    healthy tissue: ``healthy_passes`` alternations of map and baseline, each taking as
    healthy the bins whose denoised, drift-corrected map is below ``healthy_level`` of
    its range and further than ``healthy_margin`` m along the slide from such a bin (the
    inclusion's skirt; a slide with fewer than ``healthy_min_fraction`` of its bins healthy keeps
    them all), the baseline hyperparameters refitted there (``healthy_refit``). With
    ``steps``, a slide whose residual shows a step over a straight line (``step_min_gain``
    times what the line and the step leave unexplained, at least ``step_min_noise``
    times the probe's noise high, ``step_min_bins`` bins on each side) gains one step
    term (at most one per slide). ``slope``: whether the refitted ``"drift"`` baseline also
    carries a straight line per slide (its own variance), which a ramp is interpolated
    by across the inclusion: ``"evidence"`` (the default) keeps the line where the
    anchored bins' BIC-penalised evidence gains by it (``penalty`` per extra parameter),
    ``True`` always, ``False`` never.
    """

    models: tuple[DriftModel, ...] = DRIFT_MODELS
    cell: float = 2e-3
    lengthscale_bounds: tuple[float, float] = (2.5e-3, 12e-3)
    drift_lengthscale_min: float = 8e-3
    drift_lengthscale_max: float = 0.5
    max_bins: int = 400
    penalty: float = 0.5
    healthy_passes: int = 4
    healthy_level: float = 0.3
    healthy_min_fraction: float = 0.2
    healthy_margin: float = 0.0
    healthy_refit: bool = True
    steps: bool = True
    slope: bool | Literal["evidence"] = "evidence"
    step_min_gain: float = 100.0
    step_min_noise: float = 6.0
    step_min_bins: int = 3

    def __post_init__(self) -> None:
        if not self.models or any(m not in DRIFT_MODELS for m in self.models):
            raise ConfigError(f"DriftOptions.models must be a non-empty subset of {DRIFT_MODELS}; got {self.models!r}")
        if not (self.cell > 0 and math.isfinite(self.cell)):
            raise ConfigError(f"DriftOptions.cell must be > 0 metres; got {self.cell!r}")
        lo, hi = self.lengthscale_bounds
        if not (0 < lo < hi):
            raise ConfigError(f"DriftOptions.lengthscale_bounds must be 0 < low < high metres; got {self.lengthscale_bounds!r}")
        if not (0 < self.drift_lengthscale_min < self.drift_lengthscale_max):
            raise ConfigError(
                "DriftOptions.drift_lengthscale_min must be in (0, drift_lengthscale_max); got "
                f"{self.drift_lengthscale_min!r}, {self.drift_lengthscale_max!r}"
            )
        if self.slope not in (True, False, "evidence"):
            raise ConfigError(f"DriftOptions.slope must be True, False or 'evidence'; got {self.slope!r}")
        if self.max_bins < 10:
            raise ConfigError(f"DriftOptions.max_bins must be >= 10; got {self.max_bins!r}")
        if self.healthy_passes < 0:
            raise ConfigError(f"DriftOptions.healthy_passes must be >= 0; got {self.healthy_passes!r}")
        if not (0 < self.healthy_level < 1):
            raise ConfigError(f"DriftOptions.healthy_level must be in (0, 1); got {self.healthy_level!r}")
        if not (self.healthy_margin >= 0 and math.isfinite(self.healthy_margin)):
            raise ConfigError(f"DriftOptions.healthy_margin must be >= 0 metres; got {self.healthy_margin!r}")
        if not (0 <= self.healthy_min_fraction <= 1):
            raise ConfigError(f"DriftOptions.healthy_min_fraction must be in [0, 1]; got {self.healthy_min_fraction!r}")
        if not (self.step_min_gain > 0 and self.step_min_noise >= 0 and self.step_min_bins >= 1):
            raise ConfigError("DriftOptions.step_min_gain must be > 0, step_min_noise >= 0 and step_min_bins >= 1; got "
                              f"{self.step_min_gain!r}, {self.step_min_noise!r}, {self.step_min_bins!r}")
        if not (self.penalty >= 0 and math.isfinite(self.penalty)):
            raise ConfigError(f"DriftOptions.penalty must be >= 0; got {self.penalty!r}")


@dataclass(frozen=True)
class DriftFit:
    """What :func:`fit_drift` found.

    ``model``: the chosen model. ``scores``: BIC-penalised log evidence of each fitted
    model (nats). ``hyper``: each model's hyperparameters (lengths in m, standard
    deviations in reading units). ``baseline`` (m,): the chosen model's posterior mean
    baseline at every sample, reading units, zero for ``"none"``. ``n_bins``: binned
    observations the evidence was computed on. ``steps``: the steps inside slides
    found, ``(slide, path length m)``. ``slope``: whether the baseline carries a straight
    line per slide; ``slope_gain``: the penalised log evidence (nats) the line gained on
    the anchored bins where ``DriftOptions.slope`` is ``"evidence"`` and ``"drift"`` was
    chosen (``None`` otherwise).
    """

    model: DriftModel
    scores: dict[str, float]
    hyper: dict[str, dict[str, float]]
    baseline: F64 = field(repr=False)
    n_bins: int
    steps: tuple[tuple[int, float], ...] = ()
    slope: bool = False
    slope_gain: float | None = None

    @property
    def lengthscale(self) -> float:
        """The chosen model's map lengthscale, m (the geometric mean of its two axes)."""
        h = self.hyper[self.model]
        return float(math.sqrt(h["lengthscale_u"] * h["lengthscale_v"]))

    def corrected(self, y: ArrayLike) -> F64:
        """``y - baseline`` (m,): the drift-corrected readings."""
        return np.asarray(y, dtype=np.float64) - self.baseline

    def to_dict(self) -> dict[str, object]:
        return {"model": self.model, "scores": dict(self.scores), "hyper": {k: dict(v) for k, v in self.hyper.items()}, "n_bins": self.n_bins,
                "steps": [[k, at] for k, at in self.steps], "slope": self.slope, "slope_gain": self.slope_gain}


def path_length(points: ArrayLike, slide: ArrayLike) -> F64:
    """Path length (m,) m travelled since the start of each slide, for ``points`` (m, 2)
    in the order they were taken and their ``slide`` index (m,)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(slide).reshape(-1)
    step = np.concatenate([[0.0], np.hypot(*np.diff(p, axis=0).T)])
    step[np.concatenate([[True], r[1:] != r[:-1]])] = 0.0
    out = np.empty(len(p))
    for k in np.unique(r):
        m = r == k
        out[m] = np.cumsum(step[m])
    return out


def _step_basis(steps: tuple[tuple[int, float], ...], slide: NDArray[np.intp], s: F64) -> F64:
    """Indicators (m, J) of the samples past each step ``(slide, path length m)``."""
    H = np.zeros((len(s), len(steps)))
    for j, (k, at) in enumerate(steps):
        H[:, j] = (slide == k) & (s > at)
    return H


def _find_steps(z: F64, var: F64, slide: NDArray[np.intp], s: F64, *, min_gain: float, min_step: float,
                min_bins: int) -> tuple[tuple[int, float], ...]:
    """The best single step of each slide in the residuals ``z`` (n,) with variances
    ``var`` (n,), over a straight line along the slide (so a ramp is not taken for a
    step): kept where it explains more than ``min_gain`` times what the line and the step
    leave per degree of freedom (chi-square units, at least 1) and its height is at least
    ``min_step``; each side keeps ``min_bins`` bins."""
    out = []
    for k in np.unique(slide):
        idx = np.flatnonzero(slide == k)
        idx = idx[np.argsort(s[idx])]
        n = len(idx)
        if n < 2 * min_bins + 2:
            continue
        sw = 1.0 / np.sqrt(var[idx])
        A = np.column_stack([np.ones(n), s[idx] - s[idx].mean()]) * sw[:, None]
        Q, _ = np.linalg.qr(A)
        rz = z[idx] * sw
        rz = rz - Q @ (Q.T @ rz)
        best = (0.0, 0.0, -1)
        for j in range(min_bins, n - min_bins + 1):
            h = np.zeros(n)
            h[j:] = 1.0
            rh = h * sw
            rh = rh - Q @ (Q.T @ rh)
            hh = float(rh @ rh)
            if hh <= 0:
                continue
            c = float(rh @ rz) / hh
            g = c * c * hh
            if g > best[0]:
                best = (g, c, j)
        g, c, j = best
        # the gain against what the line and the step leave unexplained (per degree of
        # freedom, at least the noise): a curved baseline is not taken for a step
        left = max((float(rz @ rz) - g) / (n - 3), 1.0)
        if j > 0 and g / left > min_gain and abs(c) >= min_step:
            out.append((int(k), 0.5 * float(s[idx[j - 1]] + s[idx[j]])))
    return tuple(out)


def _m32(d: F64, ell: float) -> tuple[F64, F64]:
    """Matern 3/2 correlation of distances ``d`` and its derivative in log ``ell``."""
    a = _S3 * d / ell
    e = np.exp(-a)
    return (1.0 + a) * e, a * a * e


def _pairwise(A: F64) -> F64:
    if A.ndim == 1:
        return np.abs(A[:, None] - A[None, :])
    sq = np.sum(A * A, axis=1)
    return np.sqrt(np.maximum(sq[:, None] + sq[None, :] - 2.0 * (A @ A.T), 0.0))


class _Problem:
    """The binned observations and their fixed distance matrices."""

    def __init__(self, X: F64, y: F64, w: F64, slide: NDArray[np.intp], s: F64,
                 steps: tuple[tuple[int, float], ...] = ()) -> None:
        self.X, self.y, self.w, self.slide, self.s, self.steps = X, y, w, slide, s, steps
        self.n = len(y)
        self.Du2 = (X[:, 0][:, None] - X[:, 0][None, :]) ** 2
        self.Dv2 = (X[:, 1][:, None] - X[:, 1][None, :]) ** 2
        self.H = _step_basis(steps, slide, s)
        self.same = (slide[:, None] == slide[None, :]).astype(np.float64)
        # the steps: a fixed, broad prior (unit variance in normalised readings)
        self.KH = self.H @ self.H.T
        self.Ds = np.abs(s[:, None] - s[None, :])
        self.Ls = self.same * np.outer(s, s)

    def nll(self, theta: F64, model: str) -> tuple[float, F64]:
        """Negative log evidence and its gradient in the log parameters."""
        p = np.exp(theta)
        sf, lu, lv, sn = p[0], p[1], p[2], p[3]
        qu, qv = self.Du2 / (lu * lu), self.Dv2 / (lv * lv)
        a = _S3 * np.sqrt(qu + qv)
        e = np.exp(-a)
        kf = (1.0 + a) * e
        K = 1.0 + sf * sf * kf
        grads = [2 * sf * sf * kf, sf * sf * 3 * e * qu, sf * sf * 3 * e * qv, np.diag(2 * sn * sn / self.w)]
        K = K + np.diag(sn * sn / self.w) + self.KH
        if model in ("offset", "drift"):
            so = p[4]
            K = K + so * so * self.same
            grads.append(2 * so * so * self.same)
        if model == "drift":
            sd, ld = p[5], p[6]
            kd, dkd = _m32(self.Ds, ld)
            kd = kd * self.same
            K = K + sd * sd * kd
            grads += [2 * sd * sd * kd, sd * sd * dkd * self.same]
            if len(p) > 7:  # the anchored refit: a straight line along each slide
                K = K + p[7] ** 2 * self.Ls
                grads.append(2 * p[7] ** 2 * self.Ls)
        K[np.diag_indices_from(K)] += 1e-8
        try:
            c = cho_factor(K, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            return 1e10, np.zeros_like(theta)
        alpha = cho_solve(c, self.y, check_finite=False)
        nll = 0.5 * float(self.y @ alpha) + float(np.sum(np.log(np.diag(c[0])))) + 0.5 * self.n * math.log(2 * math.pi)
        W = np.outer(alpha, alpha) - cho_solve(c, np.eye(self.n), check_finite=False)
        g = np.array([-0.5 * float(np.sum(W * G)) for G in grads])
        return nll, g

    def subset(self, keep: NDArray[np.bool_]) -> _Problem:
        """The problem on the bins ``keep`` only."""
        return _Problem(self.X[keep], self.y[keep], self.w[keep], self.slide[keep], self.s[keep], self.steps)

    def with_steps(self, steps: tuple[tuple[int, float], ...]) -> _Problem:
        return _Problem(self.X, self.y, self.w, self.slide, self.s, steps)

    def map_mean(self, theta: F64, y: F64, noise: float = 0.0) -> F64:
        """Posterior mean (n,) of ``c + f`` at the bins given bin values ``y`` with the
        map part of ``theta`` only (no baseline terms) and a noise of at least ``noise``: a
        smooth, denoised map."""
        p = np.exp(theta)
        a = _S3 * np.sqrt(self.Du2 / p[1] ** 2 + self.Dv2 / p[2] ** 2)
        Kf = 1.0 + p[0] ** 2 * (1.0 + a) * np.exp(-a)
        K = Kf + np.diag(max(p[3], noise) ** 2 / self.w)
        K[np.diag_indices_from(K)] += 1e-8
        return np.asarray(Kf @ cho_solve(cho_factor(K, lower=True, check_finite=False), y, check_finite=False))

    def posterior_alpha(self, theta: F64, model: str) -> F64:
        p = np.exp(theta)
        a = _S3 * np.sqrt(self.Du2 / p[1] ** 2 + self.Dv2 / p[2] ** 2)
        K = 1.0 + p[0] ** 2 * (1.0 + a) * np.exp(-a) + np.diag(p[3] ** 2 / self.w) + self.KH
        if model in ("offset", "drift"):
            K = K + p[4] ** 2 * self.same
        if model == "drift":
            K = K + p[5] ** 2 * _m32(self.Ds, p[6])[0] * self.same + (p[7] ** 2 * self.Ls if len(p) > 7 else 0.0)
        K[np.diag_indices_from(K)] += 1e-8
        return np.asarray(cho_solve(cho_factor(K, lower=True, check_finite=False), self.y, check_finite=False))


def _bin(X: F64, y: F64, slide: NDArray[np.intp], s: F64, cell: float) -> tuple[F64, F64, F64, NDArray[np.intp], F64]:
    key = np.column_stack([slide, np.floor(s / cell).astype(np.int64)])
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    cnt = np.bincount(inv).astype(np.float64)
    mean = lambda v: np.bincount(inv, v) / cnt  # noqa: E731
    Xb = np.column_stack([mean(X[:, 0]), mean(X[:, 1])])
    rb = np.zeros(len(cnt), dtype=np.intp)
    rb[inv] = slide
    return Xb, mean(y), cnt, rb, mean(s)


def _bin_noise(y: F64, slide: NDArray[np.intp]) -> float:
    """The samples' noise (robust deviation of consecutive differences over sqrt 2, median
    over slides), in the units of ``y``."""
    est = []
    for k in np.unique(slide):
        d = np.diff(y[slide == k])
        if len(d) >= 4:
            est.append(1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0))
    return float(np.median(est)) if est else 0.0


def fit_drift(
    points: ArrayLike,
    values: ArrayLike,
    slide: ArrayLike,
    *,
    along: ArrayLike | None = None,
    options: DriftOptions | None = None,
) -> DriftFit:
    """Fit the drift-aware model to sliding samples and choose its baseline by evidence.

    ``points`` (m, 2) m in the tissue plane, ``values`` (m,) readings, ``slide`` (m,)
    the slide (contact) each sample belongs to, ``along`` (m,) m the path length within
    its slide (default: :func:`path_length` of ``points`` in their order). Non-finite
    values are left out of the fit and get the baseline of their place.
    """
    opt = options or DriftOptions()
    P = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    r = np.asarray(slide).reshape(-1).astype(np.intp)
    if not (len(P) == len(v) == len(r)):
        raise DataError(f"points, values and slide must have one entry per sample; got {len(P)}, {len(v)}, {len(r)}")
    s = path_length(P, r) if along is None else np.asarray(along, dtype=np.float64).reshape(-1)
    ok = np.isfinite(v) & np.all(np.isfinite(P), axis=1) & np.isfinite(s)
    if ok.sum() < 10:
        raise DataError(f"the drift model needs at least 10 finite samples; got {int(ok.sum())}")
    center = float(np.median(v[ok]))
    lo, hi = np.quantile(v[ok], [0.01, 0.99])
    scale = float(hi - lo) or float(np.std(v[ok])) or 1.0
    cell = opt.cell
    while True:
        Xb, yb, cnt, rb, sb = _bin(P[ok], (v[ok] - center) / scale, r[ok], s[ok], cell)
        if len(yb) <= opt.max_bins:
            break
        cell *= 1.5
    prob = _Problem(Xb, yb - float(np.median(yb)), cnt, rb, sb)
    span = float(np.ptp(sb)) if len(sb) > 1 else 1.0
    lf_lo, lf_hi = opt.lengthscale_bounds
    ld_hi = max(opt.drift_lengthscale_max, 2 * opt.drift_lengthscale_min)
    bounds = {
        "signal_std": (1e-3, 10.0),
        "lengthscale_u": (lf_lo, lf_hi),
        "lengthscale_v": (lf_lo, lf_hi),
        "noise_std": (1e-4, 2.0),
        "offset_std": (1e-4, 10.0),
        "drift_std": (1e-4, 10.0),
        "drift_lengthscale": (opt.drift_lengthscale_min, ld_hi),
        "slope_std": (1e-3, 1e3),
    }
    init = {"signal_std": 0.3, "lengthscale_u": min(max(3e-3, lf_lo), lf_hi),
            "lengthscale_v": min(max(3e-3, lf_lo), lf_hi), "noise_std": 0.05, "offset_std": 0.1,
            "drift_std": 0.1, "drift_lengthscale": min(max(0.5 * span, opt.drift_lengthscale_min), ld_hi),
            "slope_std": 1.0}
    fitted: dict[str, F64] = {}
    scores: dict[str, float] = {}
    hyper: dict[str, dict[str, float]] = {}
    for model in DRIFT_MODELS:
        if model not in opt.models:
            continue
        names = _PARAMS[model]
        prev = fitted.get("offset") if model == "drift" else fitted.get("none") if model == "offset" else None
        starts = [np.log([init[k] for k in names])]
        if prev is not None:
            starts.append(np.concatenate([prev, np.log([init[k] for k in names[len(prev):]])]))
        best: tuple[float, F64] | None = None
        for x0 in starts:
            res = minimize(prob.nll, x0, args=(model,), jac=True, method="L-BFGS-B",
                           bounds=[tuple(np.log(bounds[k])) for k in names], options={"maxiter": 80})
            if best is None or res.fun < best[0]:
                best = (float(res.fun), np.asarray(res.x))
        assert best is not None
        fitted[model] = best[1]
        scores[model] = -best[0] - opt.penalty * len(names) * math.log(prob.n)
        p = np.exp(best[1])
        hyper[model] = {k: float(val) * (scale if k.endswith("_std") else 1.0) for k, val in zip(names, p, strict=True)}
    chosen: DriftModel = max(scores, key=lambda m: scores[m])  # type: ignore[arg-type]
    baseline = np.zeros(len(v))
    steps: tuple[tuple[int, float], ...] = ()
    slope, slope_gain = False, None
    if chosen != "none":
        theta, names_h = fitted[chosen], _PARAMS[chosen]
        line = (*names_h, "slope_std")
        theta_line = np.concatenate([theta, [math.log(init["slope_std"])]])
        noise = _bin_noise(v[ok] / scale, r[ok])
        slope = chosen == "drift" and opt.slope is True  # the anchored baseline may also run straight along a slide
        anchored = _anchor(prob, theta, theta_line if slope else theta, line if slope else names_h, chosen,
                           noise, opt, bounds)
        if chosen == "drift" and opt.slope == "evidence":
            # the line per slide, kept where it pays for its parameter on the anchored bins
            sub, theta_h = anchored[1], anchored[2]
            res = minimize(sub.nll, np.concatenate([theta_h, theta_line[-1:]]), args=(chosen,), jac=True,
                           method="L-BFGS-B", bounds=[tuple(np.log(bounds[k])) for k in line], options={"maxiter": 80})
            slope_gain = sub.nll(theta_h, chosen)[0] - float(res.fun) - opt.penalty * math.log(sub.n)
            if slope_gain > 0:
                slope = True
                anchored = _anchor(prob, theta, theta_line, line, chosen, noise, opt, bounds)
        prob, sub, theta_h, steps = anchored
        baseline = _baseline_at(sub, theta_h, chosen, r, s) * scale
    return DriftFit(chosen, scores, hyper, baseline, prob.n, steps, slope, slope_gain)


def _anchor(prob: _Problem, theta: F64, theta_h: F64, names_h: tuple[str, ...], chosen: str, noise: float,
            opt: DriftOptions, bounds: dict[str, tuple[float, float]]
            ) -> tuple[_Problem, _Problem, F64, tuple[tuple[int, float], ...]]:
    """The healthy anchoring and the steps (see :class:`DriftOptions`): the problem with
    its steps, the anchored bins, the baseline's refitted log parameters ``names_h``
    (starting from ``theta_h``; ``theta`` the chosen model's, which the map keeps) and
    the steps found."""
    rb, sb = prob.slide, prob.s
    sub, theta_h = prob, np.asarray(theta_h)
    keep = np.ones(prob.n, dtype=bool)
    steps: tuple[tuple[int, float], ...] = ()
    for _ in range(opt.healthy_passes):
        bb = _baseline_at(sub, theta_h, chosen, rb, sb)
        fmap = prob.map_mean(theta, prob.y - bb, noise)
        lo_m, hi_m = np.quantile(fmap, [0.02, 0.98])
        new = fmap < lo_m + opt.healthy_level * (hi_m - lo_m)
        for k in np.unique(rb):
            mb = rb == k
            if opt.healthy_margin > 0 and not new[mb].all():
                sk = sb[mb]
                near = np.abs(sk[:, None] - sk[~new[mb]][None, :]).min(axis=1) <= opt.healthy_margin
                new[np.flatnonzero(mb)[near]] = False
            if new[mb].sum() < max(3, opt.healthy_min_fraction * mb.sum()):
                new[mb] = True
        found: tuple[tuple[int, float], ...] = ()
        if opt.steps and noise > 0:
            z = prob.y - fmap
            found = _find_steps(z, noise**2 / prob.w, rb, sb, min_gain=opt.step_min_gain,
                                min_step=opt.step_min_noise * noise, min_bins=opt.step_min_bins)
            found = tuple(st for st in found if all(st[0] != o[0] for o in steps))  # one step per slide
        if np.array_equal(new, keep) and not found:
            break
        keep = new
        if found:
            steps = steps + found
            prob = prob.with_steps(steps)
        sub = prob.subset(keep)
        if opt.healthy_refit:
            res = minimize(sub.nll, theta_h, args=(chosen,), jac=True, method="L-BFGS-B",
                           bounds=[tuple(np.log(bounds[k])) for k in names_h], options={"maxiter": 80})
            theta_h = np.asarray(res.x)
    return prob, sub, theta_h, steps


def _baseline_at(prob: _Problem, theta: F64, model: str, slide: NDArray[np.intp], s: F64) -> F64:
    """Posterior mean baseline (m,) of ``model`` at samples on ``slide`` (m,) at path
    length ``s`` (m,), given the bins of ``prob`` (normalised units)."""
    p = np.exp(theta)
    alpha = prob.posterior_alpha(theta, model)
    out = np.zeros(len(slide))
    for k in np.unique(slide):
        m = slide == k
        mb = prob.slide == k
        if not mb.any():
            continue
        b = np.full(int(m.sum()), p[4] ** 2 * float(alpha[mb].sum()))
        if model == "drift":
            kd, _ = _m32(np.abs(s[m][:, None] - prob.s[mb][None, :]), p[6])
            b = b + p[5] ** 2 * (kd @ alpha[mb]) + (p[7] ** 2 * s[m] * float(prob.s[mb] @ alpha[mb]) if len(p) > 7 else 0.0)
        out[m] = b
    if prob.steps:
        out = out + _step_basis(prob.steps, slide, s) @ (prob.H.T @ alpha)
    return out
