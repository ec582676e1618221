"""Stationary correlation kernels (unit prior variance) on 2D surface points.

A kernel here is a *correlation*: ``k(x, x) = 1``. The GP multiplies it by the signal
variance, so the posterior mean depends only on the kernel and the noise-to-signal ratio
(see :mod:`palpate.gp.model`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError

__all__ = ["Kernel", "SquaredExponential", "Matern", "make_kernel", "KERNELS", "lattice_axes", "on_lattice"]

F64 = NDArray[np.float64]


@runtime_checkable
class Kernel(Protocol):
    """A unit-variance stationary kernel.

    ``k(A, B)`` maps ``A`` (m, 2) and ``B`` (n, 2), metres, to the (m, n) correlations.
    """

    @property
    def lengthscale(self) -> tuple[float, float]: ...

    def __call__(self, A: F64, B: F64) -> F64: ...

    def with_lengthscale(self, lengthscale: float | tuple[float, float]) -> Kernel: ...


def _lengthscale(value: float | tuple[float, float] | list[float]) -> tuple[float, float]:
    if isinstance(value, int | float):
        ls = (float(value), float(value))
    else:
        vals = tuple(float(v) for v in value)
        if len(vals) != 2:
            raise ConfigError(f"lengthscale must be a number or an (lx, ly) pair in metres; got {value!r}")
        ls = (vals[0], vals[1])
    if not all(math.isfinite(v) and v > 0 for v in ls):
        raise ConfigError(f"lengthscale must be positive and finite (metres); got {value!r}")
    return ls


def _scaled_sqdist(A: F64, B: F64, ls: tuple[float, float]) -> F64:
    """Squared distances (m, n) between rows of A and B after dividing by the lengthscales."""
    ax = A[:, 0:1] / ls[0]
    ay = A[:, 1:2] / ls[1]
    bx = B[:, 0] / ls[0]
    by = B[:, 1] / ls[1]
    dx = ax - bx
    dy = ay - by
    out: F64 = dx * dx
    out += dy * dy
    return out


@dataclass(frozen=True)
class SquaredExponential:
    """``k(x, x') = exp(-r^2 / 2)`` with ``r`` the lengthscale-scaled distance."""

    lengthscale: tuple[float, float]

    def __init__(self, lengthscale: float | tuple[float, float]) -> None:
        object.__setattr__(self, "lengthscale", _lengthscale(lengthscale))

    def __call__(self, A: F64, B: F64) -> F64:
        d2 = _scaled_sqdist(A, B, self.lengthscale)
        d2 *= -0.5
        return np.exp(d2, out=d2)

    def with_lengthscale(self, lengthscale: float | tuple[float, float]) -> SquaredExponential:
        return SquaredExponential(lengthscale)

    @property
    def name(self) -> str:
        return "se"


@dataclass(frozen=True)
class Matern:
    """Matern kernel of smoothness ``nu`` in {0.5, 1.5, 2.5} (scikit-learn's convention)."""

    lengthscale: tuple[float, float]
    nu: float

    def __init__(self, lengthscale: float | tuple[float, float], nu: float = 2.5) -> None:
        if nu not in (0.5, 1.5, 2.5):
            raise ConfigError(f"Matern nu must be 0.5, 1.5 or 2.5; got {nu!r}")
        object.__setattr__(self, "lengthscale", _lengthscale(lengthscale))
        object.__setattr__(self, "nu", float(nu))

    def __call__(self, A: F64, B: F64) -> F64:
        r = np.sqrt(_scaled_sqdist(A, B, self.lengthscale))
        if self.nu == 0.5:
            return np.exp(-r)
        if self.nu == 1.5:
            s = math.sqrt(3.0) * r
            return (1.0 + s) * np.exp(-s)
        s = math.sqrt(5.0) * r
        return (1.0 + s + s * s / 3.0) * np.exp(-s)

    def with_lengthscale(self, lengthscale: float | tuple[float, float]) -> Matern:
        return Matern(lengthscale, self.nu)

    @property
    def name(self) -> str:
        return {0.5: "matern12", 1.5: "matern32", 2.5: "matern52"}[self.nu]


KERNELS = ("se", "matern12", "matern32", "matern52")


def make_kernel(name: str, lengthscale: float | tuple[float, float]) -> Kernel:
    """A kernel by name: ``se``, ``matern12``, ``matern32`` or ``matern52``."""
    if name == "se":
        return SquaredExponential(lengthscale)
    nus = {"matern12": 0.5, "matern32": 1.5, "matern52": 2.5}
    if name in nus:
        return Matern(lengthscale, nus[name])
    raise ConfigError(f"unknown kernel {name!r}; expected one of {', '.join(KERNELS)}")


def lattice_axes(points: F64) -> tuple[F64, F64] | None:
    """``(xs, ys)`` when ``points`` (N, 2) are exactly the lattice ``xs x ys`` in row-major
    order in y (index = iy * nx + ix, as :attr:`palpate.geometry.Workspace.grid`), else None."""
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 4:
        return None
    # the first row ends where y first changes; its x values and the rows' y values must
    # increase strictly (then they are the sorted distinct values of each coordinate)
    changes = np.flatnonzero(points[:, 1] != points[0, 1])
    nx = int(changes[0]) if len(changes) else len(points)
    if len(points) % nx:
        return None
    xs = np.array(points[:nx, 0])
    ys = np.array(points[::nx, 1])
    if not (np.all(np.diff(xs) > 0) and np.all(np.diff(ys) > 0)):
        return None
    grid = points.reshape(len(ys), nx, 2)
    if not (np.array_equal(grid[:, :, 0], np.broadcast_to(xs, (len(ys), nx)))
            and np.array_equal(grid[:, :, 1], np.broadcast_to(ys[:, None], (len(ys), nx)))):
        return None
    return xs, ys


def on_lattice(kernel: Kernel, A: F64, xs: F64, ys: F64) -> F64:
    """``kernel(A, lattice)`` (m, ny * nx) for the lattice of :func:`lattice_axes`.

    The squared distances are outer sums of per-axis terms (no (m, N) differences per
    coordinate), and the arithmetic runs in place, in the same order as the kernel's own
    ``__call__``: the values are bitwise those of ``kernel(A, grid)``.
    """
    lx, ly = kernel.lengthscale
    dx = A[:, 0:1] / lx - xs / lx
    dy = A[:, 1:2] / ly - ys / ly
    m, nx, ny = len(A), len(xs), len(ys)
    if not isinstance(kernel, SquaredExponential | Matern):
        return kernel(A, np.column_stack([np.tile(xs, ny), np.repeat(ys, nx)]))
    dx *= dx
    dy *= dy
    r = np.empty((m, ny, nx))
    np.add(dx[:, None, :], dy[:, :, None], out=r)
    if isinstance(kernel, SquaredExponential):
        r *= -0.5
        return np.exp(r, out=r).reshape(m, ny * nx)
    np.sqrt(r, out=r)
    if kernel.nu == 0.5:
        np.negative(r, out=r)
        return np.exp(r, out=r).reshape(m, ny * nx)
    if kernel.nu == 1.5:
        r *= math.sqrt(3.0)
        e = np.exp(-r)
        r += 1.0
        r *= e
        return r.reshape(m, ny * nx)
    r *= math.sqrt(5.0)
    e = np.exp(-r)
    t = r * r
    t /= 3.0
    r += 1.0
    r += t
    r *= e
    out = r
    return out.reshape(m, ny * nx)
