"""A bounded, robust least-squares fit of the plateau sigmoid, without scipy's driver.

The plateau fit (:func:`palpate.gpas.plateau.fit_plateaus`) minimises, over
``t = (low, high, log k, d0)`` within box bounds,

    cost(t) = sum_i rho(r_i(t)),   r_i = (low + (high - low) expit(k (d_i - d0)) - y_i) / spread

with ``rho(r) = r^2 / 2`` (``loss="linear"``) or ``rho(r) = C^2 (sqrt(1 + (r / C)^2) - 1)``
(``loss="soft_l1"``, ``C = f_scale``): the objectives of ``scipy.optimize.least_squares``
with those losses. scipy's trust-region reflective driver spends most of a plateau fit's
time in its own Python; this module minimises the same cost with a few Levenberg-Marquardt
steps on the analytic Jacobian (the Gauss-Newton model of scipy's robust loss: rows
weighted by ``rho''`` along the residual, gradient by ``rho'``), in the scaled variables
``t / x_scale``, with the bounds kept by projection and the variables at a bound whose
gradient points outward held there. It ends where scipy's driver does up to scipy's
tolerances, or closer to the optimum (tests compare the two).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.special import expit

from palpate.errors import ConfigError

__all__ = ["SigmoidSolution", "solve_sigmoid", "sigmoid_residual", "robust_scale"]

F64 = NDArray[np.float64]

#: Solvable losses (the others go to scipy).
LOSSES = ("linear", "soft_l1")

#: Stop when a step moves no scaled variable by more than XTOL, or lowers the cost by
#: less than FTOL of it (scipy's defaults are 1e-8 for both: this ends nearer the optimum).
XTOL = 1e-10
FTOL = 1e-12


@dataclass(frozen=True)
class SigmoidSolution:
    """The minimiser ``x`` (4,) = ``(low, high, log k, d0)``, the residuals ``fun`` (n,)
    (unitless, divided by ``spread``), the Jacobian ``jac`` (n, 4) weighted as scipy's
    ``least_squares`` reports it for the loss (``J^T J`` its Gauss-Newton Hessian), the
    ``cost``, the number of iterations ``nit`` and whether it ``converged``."""

    x: F64
    fun: F64
    jac: F64
    cost: float
    nit: int
    converged: bool


def _residual_and_jacobian(t: F64, d: F64, y: F64, spread: float) -> tuple[F64, F64]:
    """Residuals (n,) and their Jacobian (n, 4) with respect to ``t``."""
    k = math.exp(t[2])
    u = d - t[3]
    s = expit(k * u)
    r = (t[0] + (t[1] - t[0]) * s - y) / spread
    g = ((t[1] - t[0]) / spread) * s * (1.0 - s)
    J = np.empty((len(d), 4))
    J[:, 0] = (1.0 - s) / spread
    J[:, 1] = s / spread
    J[:, 2] = g * k * u
    J[:, 3] = -g * k
    return r, J


def sigmoid_residual(t: F64, d: F64, y: F64, spread: float) -> F64:
    """Residuals (n,) of the sigmoid ``t`` (4,) at distances ``d`` (n,) against ``y``, in
    units of ``spread``."""
    return np.asarray((t[0] + (t[1] - t[0]) * expit(math.exp(t[2]) * (d - t[3])) - y) / spread)


def robust_scale(r: F64) -> float:
    """``f_scale`` of the robust second stage from the plain fit's residuals ``r``: 1.5
    times their MAD-based standard deviation (at least 1e-6)."""
    mad = float(np.median(np.abs(r - np.median(r)))) * 1.4826
    return max(1.5 * mad, 1e-6)


def _loss(r: F64, loss: str, c: float) -> tuple[float, F64, F64]:
    """``(cost, rho', rho'' along r)``: the cost and the per-row gradient and curvature
    weights (scipy's ``rho[1]`` and ``rho[1] + 2 rho[2] r^2``, floored at machine epsilon)."""
    if loss == "linear":
        one = np.ones_like(r)
        return 0.5 * float(r @ r), one, one
    z = (r / c) ** 2
    q = 1.0 + z
    sq = np.sqrt(q)
    cost = c * c * float(np.sum(sq - 1.0))
    w1 = 1.0 / sq
    wh = np.maximum(w1 / q, np.finfo(float).eps)
    return cost, w1, wh


def solve_sigmoid(
    d: F64,
    y: F64,
    spread: float,
    x0: F64,
    lb: F64,
    ub: F64,
    x_scale: F64,
    *,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_iter: int = 50,
) -> SigmoidSolution:
    """Minimise the plateau sigmoid's cost (module docstring) from ``x0`` (4,) within
    ``[lb, ub]`` (4,); ``d`` (n,) metres, ``y`` (n,) values, ``spread`` the values' range,
    ``x_scale`` (4,) the variables' typical sizes (as scipy's ``x_scale``)."""
    if loss not in LOSSES:
        raise ConfigError(f"solve_sigmoid supports losses {LOSSES}; got {loss!r}")
    t = np.minimum(np.maximum(np.asarray(x0, dtype=np.float64), lb), ub)
    r, J = _residual_and_jacobian(t, d, y, spread)
    cost, w1, wh = _loss(r, loss, f_scale)
    lam = 1e-3
    converged = False
    nit = 0
    eye = np.eye(4, dtype=bool)
    for nit in range(1, max_iter + 1):  # noqa: B007 - the count is reported
        Js = J * x_scale  # scaled variables u = t / x_scale
        g = Js.T @ (w1 * r)
        H = (Js.T * wh) @ Js
        # variables at a bound whose descent direction leaves the box stay there
        held = ((t <= lb) & (g > 0)) | ((t >= ub) & (g < 0))
        if held.any():
            free = ~held
            gf, Hf = g[free], H[np.ix_(free, free)]
            if not len(gf):
                converged = True
                break
        else:
            free, gf, Hf = None, g, H
        if float(np.abs(gf).max()) <= 1e-14 * max(1.0, cost):
            converged = True
            break
        dg = Hf[eye[: len(gf), : len(gf)]]
        dg = np.maximum(dg, 1e-12 * max(float(dg.max()), 1e-300))
        improved = False
        for _ in range(40):
            A = Hf.copy()
            A[eye[: len(gf), : len(gf)]] += lam * dg
            try:
                step = np.linalg.solve(A, gf)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            tn = t.copy()
            if free is None:
                tn -= step * x_scale
            else:
                tn[free] -= step * x_scale[free]
            np.minimum(np.maximum(tn, lb, out=tn), ub, out=tn)
            cn = _loss(sigmoid_residual(tn, d, y, spread), loss, f_scale)[0]
            if cn <= cost:  # False for NaN
                improved = True
                break
            lam *= 4.0
        if not improved:
            converged = True  # no descent step left at this precision: a minimum
            break
        dt = float(np.abs((tn - t) / x_scale).max())
        drop = cost - cn
        t = tn
        r, J = _residual_and_jacobian(t, d, y, spread)
        cost, w1, wh = _loss(r, loss, f_scale)
        lam = max(lam / 3.0, 1e-12)
        if dt <= XTOL or drop <= FTOL * cost:
            converged = True
            break
    jac = J * np.sqrt(wh)[:, None] if loss != "linear" else J
    return SigmoidSolution(x=t, fun=r, jac=jac, cost=cost, nit=nit, converged=converged)
