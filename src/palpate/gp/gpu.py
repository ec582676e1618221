"""Optional GPU path (PyTorch, CUDA): the exact GP posterior on a grid for large n.

Never required: ``torch`` is imported only inside these functions (install the
``[gpu]`` extra), and the CPU models are the default and what the tests check. On a GPU
the exact GP needs no approximation at the thesis's raster size: K for 11,774 samples is
1.03 GiB in float64, well within a data-centre GPU's memory, and its Cholesky is seconds.
The computation is float64 throughout (G4: single precision is not the default) and the
grid is processed in chunks so no (N grid x n samples) block exceeds ``chunk_bytes``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import ConfigError, NumericalFailure
from palpate.geometry import as_points
from palpate.gp.model import GPHyperparameters

__all__ = ["cuda_available", "exact_grid_posterior_torch"]

F64 = NDArray[np.float64]


def cuda_available() -> bool:
    """True when PyTorch is installed and sees a CUDA device."""
    try:
        import torch
    except ImportError:
        return False
    return bool(torch.cuda.is_available())


def _torch_kernel(torch: Any, name: str, A: Any, B: Any) -> Any:
    d2 = torch.cdist(A, B, compute_mode="donot_use_mm_for_euclid_dist").square_()
    if name == "se":
        return d2.mul_(-0.5).exp_()
    r = d2.sqrt_()
    if name == "matern12":
        return r.neg_().exp_()
    if name == "matern32":
        s = r.mul_(math.sqrt(3.0))
        return (1.0 + s) * torch.exp(-s)
    s = r.mul_(math.sqrt(5.0))
    return (1.0 + s + s * s / 3.0) * torch.exp(-s)


def exact_grid_posterior_torch(
    X: ArrayLike,
    y: ArrayLike,
    grid: ArrayLike,
    hyper: GPHyperparameters | None = None,
    *,
    mean: str = "zero",
    baseline_quantile: float = 0.1,
    with_variance: bool = True,
    device: str = "cuda",
    jitter: float = 1e-8,
    chunk_bytes: int = 512 * 2**20,
) -> tuple[F64, F64 | None]:
    """Exact GP mean (N,) and latent variance (N,) or None on ``grid`` (N, 2), on ``device``.

    ``X`` (n, 2) metres and ``y`` (n,) as for :class:`~palpate.gp.model.GaussianProcess`
    with ``scale="range"`` and ``mean="zero"`` or ``"baseline"``; the result equals it
    to rounding. ``device="cpu"`` runs the same code on the CPU (for tests and
    comparison). Raises ``ConfigError`` without PyTorch or the device, and
    ``NumericalFailure`` when the Cholesky fails.
    """
    try:
        import torch
    except ImportError as exc:
        raise ConfigError("the GPU path needs PyTorch: pip install 'palpate[gpu]'") from exc
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("no CUDA device is visible to PyTorch; use device='cpu' or a CPU model")
    if mean not in ("zero", "baseline"):
        raise ConfigError(f"mean must be 'zero' or 'baseline'; got {mean!r}")
    hp = hyper or GPHyperparameters()
    Xa = as_points(X, name="X")
    ya = np.asarray(y, dtype=np.float64).reshape(-1)
    G = as_points(grid, name="grid")
    if len(ya) != len(Xa) or not np.all(np.isfinite(ya)):
        raise ConfigError(f"y must be finite and match X; got {len(Xa)} points and y of shape {ya.shape}")
    n = len(Xa)
    rng = float(ya.max() - ya.min()) if n else 1.0
    scale = rng if rng > 0 else 1.0
    r2 = max((hp.noise_std / hp.signal_std) ** 2, jitter)
    beta = float(np.quantile(ya, baseline_quantile)) if (mean == "baseline" and n) else 0.0
    ls = np.broadcast_to(np.asarray(hp.lengthscale, dtype=np.float64), (2,))
    dev = torch.device(device)
    Xs = torch.as_tensor(Xa / ls, dtype=torch.float64, device=dev)
    Gs = torch.as_tensor(G / ls, dtype=torch.float64, device=dev)
    yt = torch.as_tensor(ya - beta, dtype=torch.float64, device=dev)
    K = _torch_kernel(torch, hp.kernel, Xs, Xs)
    K.diagonal().add_(r2)
    L, info = torch.linalg.cholesky_ex(K)
    del K
    if int(info.item()) != 0:
        raise NumericalFailure(f"GPU Cholesky of the {n} x {n} kernel matrix failed at column {int(info.item())}; try a larger noise_std")
    alpha = torch.cholesky_solve(yt[:, None], L)[:, 0]
    step = max(1, int(chunk_bytes // (8 * max(n, 1) * 2)))
    mu = np.empty(len(G))
    var = np.empty(len(G)) if with_variance else None
    for c0 in range(0, len(G), step):
        Kg = _torch_kernel(torch, hp.kernel, Gs[c0 : c0 + step], Xs)  # (c, n)
        mu[c0 : c0 + step] = (Kg @ alpha).cpu().numpy() + beta
        if var is not None:
            V = torch.linalg.solve_triangular(L, Kg.T, upper=False)
            s0 = (1.0 - V.square().sum(dim=0)).clamp_(min=0.0)
            var[c0 : c0 + step] = s0.cpu().numpy() * (hp.signal_std * scale) ** 2
        del Kg
    return mu, var
