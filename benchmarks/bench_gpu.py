"""CPU vs GPU for the same work: the exact GP on the thesis's 11,774-sample raster.

Self-contained and short: run from the repository root on a machine with a GPU,

    PYTHONPATH=src python benchmarks/bench_gpu.py            # about a minute

It needs numpy and torch (palpate, scipy and shapely are used when importable, for the
LocalGP comparison and boundary errors). It prints one line per computation: seconds,
and how far each map is from the CPU float64 exact mean. Without CUDA it says so and
exits 0.
"""

from __future__ import annotations

import math
import os
import sys
import time

import numpy as np

N_SAMPLES = 11_774
W, H, NX, NY = 0.054, 0.049, 200, 200  # physical protocol region (m) and grid
LS, NOISE, SIGNAL = 2.5e-3, 0.01, 0.5  # Matern 3/2 lengthscale (m); GP noise/signal (fractions of the range)


def raster(n: int) -> np.ndarray:
    """n points evenly along a boustrophedon with 2 mm rows over W x H."""
    ys = np.arange(0.0, H + 1e-12, 2e-3)
    way = []
    for i, y in enumerate(ys):
        a, b = (0.0, W) if i % 2 == 0 else (W, 0.0)
        way += [(a, y), (b, y)]
    w = np.array(way)
    seg = np.linalg.norm(np.diff(w, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, cum[-1], n)
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    f = np.where(seg[i] > 0, (s - cum[i]) / np.where(seg[i] > 0, seg[i], 1.0), 0.0)
    return w[i] + f[:, None] * (w[i + 1] - w[i])


def tissue(P: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A stiff disk of 1.84 cm^2 under a sigmoid edge (slope 14 /cm), 1 % noise."""
    r = math.sqrt(1.84e-4 / math.pi)
    d = r - np.hypot(P[:, 0] - W / 2, P[:, 1] - H / 2)
    return 1.0 / (1.0 + np.exp(-1400.0 * d)) + NOISE * rng.normal(size=len(P))


def matern32_np(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    d = np.sqrt(((A[:, None, :] - B[None, :, :]) ** 2).sum(-1)) * (math.sqrt(3.0) / LS)
    return (1.0 + d) * np.exp(-d)


def exact_cpu(X: np.ndarray, y: np.ndarray, G: np.ndarray) -> np.ndarray:
    from numpy.linalg import cholesky

    n = len(X)
    K = np.empty((n, n))
    for i in range(0, n, 512):
        K[i : i + 512] = matern32_np(X[i : i + 512], X)
    K[np.diag_indices(n)] += (NOISE / SIGNAL) ** 2
    L = cholesky(K)
    del K
    try:
        from scipy.linalg import cho_solve

        alpha = cho_solve((L, True), y)
    except ImportError:
        alpha = np.linalg.solve(L.T, np.linalg.solve(L, y))
    return np.concatenate([matern32_np(G[i : i + 1024], X) @ alpha for i in range(0, len(G), 1024)])


def exact_torch(X: np.ndarray, y: np.ndarray, G: np.ndarray, device: str, dtype: object) -> tuple[np.ndarray, np.ndarray]:
    import torch

    def k(A: object, B: object) -> object:
        d = torch.cdist(A, B, compute_mode="donot_use_mm_for_euclid_dist") * (math.sqrt(3.0) / LS)
        return (1.0 + d) * torch.exp(-d)

    Xt = torch.as_tensor(X, device=device, dtype=dtype)
    Gt = torch.as_tensor(G, device=device, dtype=dtype)
    yt = torch.as_tensor(y, device=device, dtype=dtype)
    K = k(Xt, Xt)
    K.diagonal().add_((NOISE / SIGNAL) ** 2)
    L = torch.linalg.cholesky(K)
    del K
    alpha = torch.cholesky_solve(yt[:, None], L)[:, 0]
    mu, s0 = [], []
    for i in range(0, len(G), 4096):
        Kg = k(Gt[i : i + 4096], Xt)
        mu.append(Kg @ alpha)
        V = torch.linalg.solve_triangular(L, Kg.T, upper=False)
        s0.append((1.0 - V.square().sum(0)).clamp(min=0.0))
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    return torch.cat(mu).cpu().numpy(), torch.cat(s0).cpu().numpy()


def main() -> int:
    try:
        import torch
    except ImportError:
        print("bench_gpu: PyTorch is not installed; nothing to compare (pip install 'palpate[gpu]')")
        return 0
    if not torch.cuda.is_available():
        print(f"bench_gpu: no CUDA device visible to PyTorch {torch.__version__}; CPU only, nothing to compare")
        return 0
    dev = torch.cuda.get_device_name(0)
    print(f"bench_gpu: torch {torch.__version__}, {dev}, {os.cpu_count()} CPU cores; raster of {N_SAMPLES} samples, {NX}x{NY} grid")
    xs = (np.arange(NX) + 0.5) * W / NX
    ys = (np.arange(NY) + 0.5) * H / NY
    gx, gy = np.meshgrid(xs, ys)
    G = np.column_stack([gx.ravel(), gy.ravel()])
    X = raster(N_SAMPLES)
    y = tissue(X, np.random.default_rng(0))

    t = time.perf_counter()
    mu_cpu = exact_cpu(X, y, G)
    t_cpu = time.perf_counter() - t
    print(f"exact GP, CPU numpy float64 (mean only)     {t_cpu:8.2f} s")

    exact_torch(X[:512], y[:512], G[:4096], "cuda", torch.float64)  # warm-up (CUDA context, kernels)
    for name, dtype in (("float64", torch.float64), ("float32", torch.float32)):
        t = time.perf_counter()
        try:
            mu, _ = exact_torch(X, y, G, "cuda", dtype)
        except Exception as exc:  # float32 Cholesky may fail at this conditioning
            print(f"exact GP, GPU {name} (mean + variance)       failed: {type(exc).__name__}: {str(exc)[:80]}")
            continue
        dt = time.perf_counter() - t
        print(f"exact GP, GPU {name} (mean + variance)      {dt:8.2f} s   x{t_cpu / dt:6.1f} vs CPU   max|mu - CPU| {np.abs(mu - mu_cpu).max():.2e}")

    try:
        sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))
        from palpate.gp import GPHyperparameters, LocalGP
        from palpate.gp.gpu import exact_grid_posterior_torch

        hp = GPHyperparameters(noise_std=NOISE, signal_std=SIGNAL, lengthscale=LS)
        t = time.perf_counter()
        gp = LocalGP(hp, grid=G, bounds=(0.0, 0.0, W, H)).add(X, y)
        mu_l = gp.grid_mean
        dt = time.perf_counter() - t
        print(f"LocalGP, CPU (palpate default, mean)        {dt:8.2f} s   x{t_cpu / dt:6.1f} vs CPU exact   max|mu - exact| {np.abs(mu_l - mu_cpu).max():.2e}")
        t = time.perf_counter()
        mu_p, _ = exact_grid_posterior_torch(X, y, G, hp, device="cuda")
        dt = time.perf_counter() - t
        print(f"palpate.gp.gpu exact, GPU float64           {dt:8.2f} s   x{t_cpu / dt:6.1f} vs CPU   max|mu - CPU| {np.abs(mu_p - mu_cpu).max():.2e}")
    except ImportError as exc:
        print(f"(palpate comparison skipped: {exc})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
