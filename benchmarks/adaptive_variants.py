"""Variants of the default method ``adaptive`` at the noise rows of Table 3.1, paired against it.

    python benchmarks/adaptive_variants.py ROWS SEEDS TRIALS VARIANTS [--tumor NAME ...] [--diagnose]

``ROWS``: Table 3.1 row labels separated by ``;`` (``"noise 5%;noise 25%"``); ``SEEDS``:
base seeds separated by ``,`` (the tuning seeds ``7,8,9``); ``TRIALS``: trials per cell
and seed (trial ``t`` of a cell has the table's seed, so ``base`` here is
``palpate table31 -m adaptive --seed S`` trial by trial); ``VARIANTS``: names of
:data:`VARIANTS` separated by ``;``. Prints, per cell, each variant's mean error ± standard
error and its paired difference against ``base`` with the number of trials it wins.
``--plateau-solver scipy`` fits the plateau level with scipy's ``least_squares`` (the
figures of docs/methods.md were measured with it).

The variants change internals of :mod:`palpate.gpas` for the duration of one variant's
trials (``unittest.mock.patch``), so that the ones not adopted need no configuration
field: they are a record of what was tried (docs/methods.md, "The default method on
Table 3.1"), not features. They run in one process (one BLAS thread).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import replace
from typing import Any
from unittest import mock

import numpy as np
from scipy.special import ndtr

import palpate.gpas.acquisition as acquisition
import palpate.gpas.levels as levels
import palpate.gpas.picks as picks
import palpate.gpas.session as session
from palpate.errors import NumericalFailure
from palpate.experiments.protocols import TABLE31_ROWS
from palpate.experiments.table31 import table31_specs
from palpate.experiments.trial import simulate
from palpate.gpas.config import apply_overrides

NOMINAL: dict[str, float] = {}


def _noise_by_evidence(factors: tuple[float, ...], floor: float = 0.01) -> Callable[..., None]:
    """A kernel choice that also chooses the GP's noise std among ``factors`` times the
    nominal one (floored at ``floor`` of the range) by the largest marginal likelihood."""

    def select(gp: Any, candidates: Any) -> None:
        if gp.n < 10:
            return
        hp, nominal = gp.hyper, NOMINAL["noise"]
        best, best_lml = None, -math.inf
        for k in candidates:
            for f in factors:
                h = replace(hp, kernel=k, noise_std=max(nominal * f, floor))
                try:
                    v = gp.log_marginal_likelihood(h)
                except (NumericalFailure, np.linalg.LinAlgError):
                    continue
                if math.isfinite(v) and v > best_lml + 1e-9:
                    best, best_lml = h, v
        if best is not None and best != hp:
            gp.set_hyperparameters(best)

    return select


def _interior_always(orig: Callable[..., int]) -> Callable[..., int]:
    def count(per_batch: int, acq: Any, level: Any, *, plateau: bool) -> int:
        return orig(per_batch, acq, level, plateau=True)
    return count


def _interior_in_evr(orig: Callable[..., int], k: int) -> Callable[..., int]:
    def count(per_batch: int, acq: Any, level: Any, *, plateau: bool) -> int:
        return k if acq.name == "evr" else orig(per_batch, acq, level, plateau=plateau)
    return count


def _interior_while_unfitted(orig: Callable[..., int], k: int) -> Callable[..., int]:
    from palpate.gpas.plateau import PlateauFit

    def count(per_batch: int, acq: Any, level: Any, *, plateau: bool) -> int:
        n = orig(per_batch, acq, level, plateau=plateau)
        return k if n and not isinstance(level.fit, PlateauFit) else n
    return count


def _misclassification_with_level_std(self: Any, mu: Any, sigma: Any, *, level: float, scale: float) -> Any:
    z = -np.abs(mu - level) / np.sqrt(sigma ** 2 + LEVEL_STD["value"] ** 2)
    return np.asarray(ndtr(z), dtype=np.float64) + 1e-9 * sigma / scale


LEVEL_STD = {"value": 0.0}


def _level_estimate_recording(orig: Callable[..., Any]) -> Callable[..., Any]:
    def level_estimate(self: Any) -> Any:
        lvl = orig(self)
        LEVEL_STD["value"] = float(lvl.std or 0.0)
        return lvl
    return level_estimate


def _inner_contour_picks(orig: Callable[..., Any], q: float) -> Callable[..., Any]:
    """Interior picks at the contour ``h + q (max mu - h)`` instead of the deepest point."""

    def pick_score(self: Any, j: int, sigma: Any, idx: Any = None) -> Any:
        if self.kind(j) != 0:
            return orig(self, j, sigma, idx)
        mean = self.mean if idx is None else self.mean[idx]
        h_in = self.h + q * (float(self.mean.max()) - self.h)
        return np.asarray(ndtr(-np.abs(mean - h_in) / sigma)) + 1e-9 * sigma
    return pick_score


def _start_from_sample_means(orig: Callable[..., Any]) -> Callable[..., Any]:
    """The plateau level's fallback: the implicit level of the mean clipped to the range of
    the mean at the samples (not of the samples' values, which the noise widens)."""
    from palpate.gpas.boundary import implicit_level
    from palpate.gpas.snapshot import Level

    def compute(self: Any, mu: Any, workspace: Any, X: Any, y: Any) -> Any:
        lvl = orig(self, mu, workspace, X, y)
        if lvl.fit is not None:
            return lvl
        m, grid = np.asarray(mu), np.asarray(workspace.grid)
        at = m[np.argmin(((grid[None, :, :] - np.asarray(X)[:, None, :]) ** 2).sum(-1), axis=1)]
        if np.ptp(at) <= 0:
            return lvl
        return Level(implicit_level(np.clip(m, float(at.min()), float(at.max())), self.alpha), lvl.std, None,
                     lvl.fallback)
    return compute


INTERIOR: list[int] = []


def _timse_batches(orig: Callable[..., Any], near: float, bands: int = 2000, candidates: int = 500) -> Callable[..., Any]:
    """Boundary picks by targeted IMSE (Picheny et al., "Adaptive designs of experiments for
    accurate approximation of a target region", J. Mech. Des. 2010) instead of the
    misclassification probability: each pick maximises ``sum_g w_g c(g, x)^2 / (s^2(x) +
    s_n^2)``, the variance its noisy measurement removes at the grid points ``g`` near the
    level, weighted by the level's density there ``w_g = phi((mu_g - h) / s_g) / s_g``, with
    variance-only updates between picks. ``g`` and ``x`` are limited to the grid points
    within ``near`` m of the current contour (without that limit the unexplored tissue,
    one prior sigma from the level, draws every pick), the ``bands`` largest ``w_g s_g^2``
    and the ``candidates`` largest ``phi((mu - h) / 2 s) s``. A batch's interior picks come
    first, as in ``adaptive``, and condition the rest."""
    from scipy.ndimage import distance_transform_edt

    from palpate.gpas.planning import Batch

    def select(gp: Any, acq: Any, level: float, size: int, *, allowed: Any = None, score_fn: Any = None,
               pruned_candidates: int = 2000) -> Any:
        own = type(score_fn) is picks.BatchScore
        if acq.name != "misclassification" or (score_fn is not None and not own):
            return orig(gp, acq, level, size, allowed=allowed, score_fn=score_fn, pruned_candidates=pruned_candidates)
        mean = score_fn.mean if own else gp.grid_mean
        k_in = score_fn.k_in if own else 0
        mask = np.ones(gp.n_grid, dtype=bool) if allowed is None else allowed.copy()
        interior = np.zeros(0, dtype=np.intp)
        if k_in:
            b = orig(gp, acq, level, k_in, allowed=mask, score_fn=picks.BatchScore(acq, mean, gp.scale, level, k_in))
            interior = np.asarray(b.indices, dtype=np.intp)
            mask[interior] = False
        xs, ys = np.unique(gp.grid[:, 0]), np.unique(gp.grid[:, 1])
        inside = (mean > level).reshape(len(ys), len(xs))
        step = (ys[1] - ys[0], xs[1] - xs[0])
        dist = np.zeros(gp.n_grid)
        if inside.any() and not inside.all():
            dist = np.where(inside, distance_transform_edt(inside, sampling=step),
                            distance_transform_edt(~inside, sampling=step)).ravel()
        close = dist <= near
        s0 = np.maximum(gp._s0, 1e-12)  # latent variance / signal variance
        sf2 = gp.signal_variance
        u = (mean - level) / np.sqrt(s0 * sf2)
        weight = np.where(close, np.exp(-0.5 * u * u) / np.sqrt(s0 * sf2) * s0, 0.0)
        wide = np.where(mask & close, np.exp(-0.125 * u * u) * np.sqrt(s0), -np.inf)
        M = np.sort(np.argpartition(-wide, candidates)[:candidates])
        G = np.union1d(np.argpartition(-weight, bands)[:bands], M)
        G = np.union1d(G[close[G]], M)
        rows, cols = np.concatenate([G, interior]), np.concatenate([M, interior])
        C = gp.kernel(gp.grid[rows], gp.grid[cols])  # posterior covariance / signal variance
        V = gp._V[: gp.n]
        C -= V[:, rows].astype(np.float64).T @ V[:, cols].astype(np.float64)
        var = s0[rows].copy()
        r = gp.jitter_used  # noise variance / signal variance
        at = {int(g): i for i, g in enumerate(rows)}
        rowM = np.array([at[int(m)] for m in M])

        def condition(j: int, i: int) -> None:
            col, row = C[:, j].copy(), C[i, :].copy()
            d = row[j] + r
            var[:] = np.maximum(var - col**2 / d, 1e-12)
            C[:] -= np.outer(col, row) / d

        for k in range(len(interior)):
            condition(len(M) + k, len(G) + k)
        mrow = mean[rows]
        free = np.ones(len(M), dtype=bool)
        chosen: list[int] = []
        for _ in range(size - len(interior)):
            sg = np.sqrt(var * sf2)
            w = np.exp(-0.5 * ((mrow - level) / sg) ** 2) / sg
            w[len(G):] = 0.0
            score = np.where(free, (w @ C[:, : len(M)] ** 2) / (C[rowM, np.arange(len(M))] + r), -np.inf)
            j = int(np.argmax(score))
            chosen.append(int(M[j]))
            free[j] = False
            condition(j, int(rowM[j]))
        idx = np.concatenate([interior, np.asarray(chosen, dtype=np.intp)])
        return Batch(points=np.asarray(gp.grid[idx]), indices=idx, fantasy=None)

    return select


def _interior_counted(orig: Callable[..., int]) -> Callable[..., int]:
    def count(*args: Any, **kwargs: Any) -> int:
        n = orig(*args, **kwargs)
        INTERIOR.append(n)
        return n
    return count


def diagnosis(sim: Any) -> dict[str, float]:
    """What limits one finished trial (see the module docstring)."""
    from palpate.gpas.boundary import evaluate, region

    ses = sim.session
    m = ses.metrics(sim.truth)
    gp, hp = ses.gp, ses.gp.hyper
    lml = {f: gp.log_marginal_likelihood(replace(hp, noise_std=hp.noise_std * f)) for f in (0.5, 0.7, 1.0, 1.4, 2.0)}
    return {"level": ses.level(),
            "error_true_level": evaluate(region(ses.posterior().mean, ses.workspace, 0.5), sim.truth,
                                         ses.workspace).error_percent,
            "area_diff_mm2": m.estimated_area_mm2 - m.true_area_mm2, "hausdorff_mm": m.hausdorff_mm,
            "gp_noise": hp.noise_std * gp.scale, "noise_factor": max(lml, key=lambda f: lml[f]),
            "interior": float(sum(INTERIOR))}


def final_evidence_average(sim: Any) -> float:
    """The error of the final region ``{mu_bar > h}``, ``mu_bar`` the posterior means under SE
    and Matern 5/2 at 3, 3.5, 4 and 4.5 mm weighted by their marginal likelihoods (the
    session's samples and level)."""
    from palpate.gpas.boundary import evaluate, region

    ses = sim.session
    gp, hp0, h = ses.gp, ses.gp.hyper, ses.level()
    means, lml = [], []
    for k in ("se", "matern52"):
        for ls in (3e-3, 3.5e-3, 4e-3, 4.5e-3):
            hp = replace(hp0, kernel=k, lengthscale=ls)
            lml.append(gp.log_marginal_likelihood(hp))
            gp.set_hyperparameters(hp)
            means.append(np.array(gp.grid_mean))
    gp.set_hyperparameters(hp0)
    w = np.exp(np.array(lml) - max(lml))
    mu = np.tensordot(w / w.sum(), np.array(means), 1)
    return float(evaluate(region(mu, ses.workspace, h), sim.truth, ses.workspace).error_percent)


def edge_model(sim: Any, tau: float, ell: float = 3e-3, band: float = 4e-3, iterations: int = 8) -> float:
    """The error of the final region refitted with a model of the edge itself, from the
    session's samples: each sample within ``band`` m of the contour ``{mu = h}`` reads
    ``low + (high - low) sigmoid(k (d_i + delta(x_i)))``, ``d_i`` its signed distance to
    that contour and ``low``, ``high``, ``k`` the session's plateau fit (the simulator's
    own edge profile), with a displacement field ``delta ~ GP(0, tau^2 SE(ell))``; its
    posterior mode (Gauss-Newton, the noise the GP's) moves the contour to
    ``{d + delta = 0}``. Without an accepted plateau fit the session's region stands."""
    from scipy.special import expit

    from palpate.gp.kernels import SquaredExponential
    from palpate.gpas.boundary import evaluate, region, supported_components
    from palpate.gpas.plateau import signed_distance_to_level

    ses = sim.session
    post, lvl = ses.posterior(), ses.level_estimate()
    if lvl.fit is None:
        return float(ses.metrics(sim.truth).error_percent)
    ws, h, fit = ses.workspace, float(lvl.value), lvl.fit
    X, y = np.asarray(post.X), np.asarray(post.values)
    noise = ses.gp.hyper.noise_std * ses.gp.scale
    c, k, se = fit.high - fit.low, fit.slope, SquaredExponential(ell)
    d = signed_distance_to_level(X, post.mean, ws, h)
    near = np.abs(d) < band
    Xs, ds, ys = X[near], d[near], y[near]
    K, delta, alpha = tau**2 * se(Xs, Xs), np.zeros(len(Xs)), np.zeros(len(Xs))
    for it in range(iterations):
        sg = expit(k * (ds + delta))
        J = np.maximum(c * k * sg * (1.0 - sg), 1e-9)  # d reading / d displacement
        z = delta + (ys - fit.low - c * sg) / J
        alpha = np.linalg.solve(K + np.diag((noise / J) ** 2), z)
        new = K @ alpha
        done = float(np.max(np.abs(new - delta), initial=0.0)) < 1e-9
        delta = new if it < 4 else 0.5 * (delta + new)
        if done:
            break
    grid = np.asarray(ws.grid)
    phi = signed_distance_to_level(grid, post.mean, ws, h)
    moved = np.abs(phi) < band + 2 * ell
    if len(Xs):
        phi[moved] += tau**2 * se(grid[moved], Xs) @ alpha
    est = region(phi, ws, 0.0)
    if ses.config.region_needs_support and post.n:
        est = supported_components(est, X, y, h)
    return float(evaluate(est, sim.truth, ws).error_percent)


@contextlib.contextmanager
def _patched(name: str) -> Iterator[list[str]]:
    """The overrides of variant ``name``, with its patches applied while in the block."""
    with contextlib.ExitStack() as stack:
        def patch(target: Any, attr: str, new: Any) -> None:
            stack.enter_context(mock.patch.object(target, attr, new))

        overrides: list[str] = []
        if name in ("base", "final-evidence-average") or name.startswith("edge-model-"):
            pass
        elif name == "start-from-sample-means":
            patch(levels.PlateauLevel, "compute", _start_from_sample_means(levels.PlateauLevel.compute))
        elif name == "known":
            overrides = ["level.known=0.5", "level.rule=known"]
        elif name == "known-interior":
            overrides = ["level.known=0.5", "level.rule=known"]
            patch(session, "interior_count", _interior_always(picks.interior_count))
        elif name.startswith("noise-factor-"):
            patch(session, "select_kernel", _noise_by_evidence((float(name.rsplit("-", 1)[1]),), floor=0.0))
        elif name == "noise-evidence":
            patch(session, "select_kernel", _noise_by_evidence((0.35, 0.5, 0.71, 1.0, 1.41, 2.0)))
        elif name == "lengthscale-evidence":
            overrides = ["model.lengthscale_select=3e-3,3.5e-3,4.5e-3"]
        elif name == "level-std-in-acquisition":
            patch(acquisition.MisclassificationProbability, "__call__", _misclassification_with_level_std)
            patch(session.Session, "level_estimate", _level_estimate_recording(session.Session.level_estimate))
        elif name.startswith("interior-above-"):
            patch(picks, "INTERIOR_ABOVE", float(name.rsplit("-", 1)[1]))
        elif name.startswith("interior-unfitted-"):
            patch(session, "interior_count", _interior_while_unfitted(picks.interior_count, int(name.rsplit("-", 1)[1])))
        elif name.startswith("interior-in-evr-"):
            patch(session, "interior_count", _interior_in_evr(picks.interior_count, int(name.rsplit("-", 1)[1])))
        elif name.startswith("timse-"):
            patch(session, "select_batch", _timse_batches(session.select_batch, float(name.rsplit("-", 1)[1]) * 1e-3))
        elif name.startswith("inner-contour-"):
            patch(picks.BatchScore, "pick_score", _inner_contour_picks(picks.BatchScore.pick_score,
                                                                      float(name.rsplit("-", 1)[1])))
        else:
            raise SystemExit(f"unknown variant {name!r}; expected one of {', '.join(VARIANTS)}")
        yield overrides


#: The variants (``name``: what it changes); names ending in ``-X`` take a number.
VARIANTS = {
    "base": "adaptive as it is",
    "known": "the level known, 0.5 (not data-driven; no interior picks follow)",
    "known-interior": "the level known, with 2 interior picks in every boundary batch",
    "noise-evidence": "the GP noise std chosen with the kernel by evidence, 0.35 to 2 times the nominal",
    "noise-factor-X": "the GP noise std X times the nominal from the 10th measurement on",
    "lengthscale-evidence": "the lengthscale chosen with the kernel by evidence among 3, 3.5 and 4.5 mm",
    "level-std-in-acquisition": "misclassification probability Phi(-|mu - h| / sqrt(sigma^2 + sigma_h^2))",
    "interior-above-X": "interior picks while the level's standard error exceeds X of the contrast (0.01)",
    "interior-unfitted-X": "X interior picks (not 2) while no plateau fit is accepted",
    "interior-in-evr-X": "X interior picks in each EVR batch too",
    "inner-contour-X": "interior picks at the contour h + X (max mu - h), not the deepest point",
    "timse-X": "boundary picks by targeted IMSE over the grid within X mm of the contour (not the misclassification "
               "probability)",
    "start-from-sample-means": "the plateau level's fallback from the range of the mean at the samples",
    "final-evidence-average": "the final region from the evidence-weighted mean over kernels and lengthscales",
    "edge-model-X": "the final region refitted with the sigmoid edge and a displacement field of prior std X mm (same "
                    "samples)",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows")
    ap.add_argument("seeds")
    ap.add_argument("trials", type=int)
    ap.add_argument("variants")
    ap.add_argument("--tumor", action="append", default=None)
    ap.add_argument("--diagnose", action="store_true")
    ap.add_argument("--plateau-solver", choices=("lm", "scipy"), default="lm",
                    help="the plateau level's fit: palpate's Levenberg-Marquardt solver (the default) or scipy's "
                         "least_squares, which the figures of docs/methods.md were measured with")
    a = ap.parse_args()
    from threadpoolctl import threadpool_limits

    labels = a.rows.split(";")
    rows = [r for r in TABLE31_ROWS if r.label in labels]
    tumors = a.tumor or ["disk", "horseshoe"]
    variants = a.variants.split(";")
    errors: dict[tuple[str, str, str], list[float]] = {}
    diagnoses: dict[tuple[str, str], list[dict[str, float]]] = {}
    warnings.simplefilter("ignore")
    solver = functools.partial(levels.fit_plateaus, solver=a.plateau_solver)
    with threadpool_limits(1), mock.patch.object(levels, "fit_plateaus", solver):
        for variant in variants:
            with _patched(variant) as overrides, mock.patch.object(
                    session, "interior_count", _interior_counted(session.interior_count)):
                for seed in (int(s) for s in a.seeds.split(",")):
                    for spec in table31_specs(trials=a.trials, seed=seed, methods=["adaptive"]):
                        row = next((r for r in rows if (r.noise, r.bias) == (spec.noise, spec.bias)), None)
                        if row is None or spec.tumor not in tumors:
                            continue
                        if overrides:
                            spec = replace(spec, config=apply_overrides(spec.config, overrides))
                        NOMINAL["noise"] = spec.config.model.noise_std
                        INTERIOR.clear()
                        sim = simulate(spec)
                        if a.diagnose and variant == "base":
                            diagnoses.setdefault((row.label, spec.tumor), []).append(diagnosis(sim))
                        if variant == "final-evidence-average":
                            err = final_evidence_average(sim)
                        elif variant.startswith("edge-model-"):
                            err = edge_model(sim, float(variant.rsplit("-", 1)[1]) * 1e-3)
                        else:
                            err = sim.session.metrics(sim.truth).error_percent
                        errors.setdefault((variant, row.label, spec.tumor), []).append(err)
    for row in rows:
        for tumor in tumors:
            line = f"{row.label} {tumor}:"
            base = np.array(errors.get(("base", row.label, tumor), []))
            for v in variants:
                e = np.array(errors[(v, row.label, tumor)])
                line += f"  {v} {e.mean():.3f} ± {e.std(ddof=1) / math.sqrt(len(e)):.3f}"
                if v != "base" and len(base) == len(e):
                    d = e - base
                    line += f" (paired {d.mean():+.3f} ± {d.std(ddof=1) / math.sqrt(len(d)):.3f}, wins {int((d < 0).sum())}/{len(d)})"
            print(line)
            if (row.label, tumor) in diagnoses:
                d = {k: np.array([x[k] for x in diagnoses[(row.label, tumor)]]) for k in diagnoses[(row.label, tumor)][0]}
                n = len(d["level"])
                print(f"  base: level {d['level'].min():.3f} to {d['level'].max():.3f}; error at the true level "
                      f"{d['error_true_level'].mean():.3f}; area difference {d['area_diff_mm2'].mean():+.2f} ± "
                      f"{d['area_diff_mm2'].std(ddof=1) / math.sqrt(n):.2f} mm2; Hausdorff {d['hausdorff_mm'].mean():.2f} mm; "
                      f"GP noise {d['gp_noise'].min():.3f} to {d['gp_noise'].max():.3f}; evidence's noise factor "
                      + ", ".join(f"{f:g} in {int((d['noise_factor'] == f).sum())}" for f in sorted(set(d["noise_factor"])))
                      + f" of {n}; interior picks {d['interior'].mean():.1f} ({d['interior'].min():.0f} to "
                      f"{d['interior'].max():.0f})")


if __name__ == "__main__":
    main()
