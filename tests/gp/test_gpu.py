"""The optional PyTorch path: checked on the CPU device when torch is installed."""

from __future__ import annotations

import numpy as np
import pytest

from palpate.errors import ConfigError
from palpate.geometry import Workspace
from palpate.gp import GaussianProcess, GPHyperparameters
from palpate.gp.gpu import cuda_available, exact_grid_posterior_torch


def test_cuda_available_is_a_bool_without_raising() -> None:
    assert isinstance(cuda_available(), bool)


@pytest.mark.parametrize("mean", ["zero", "baseline"])
def test_torch_exact_posterior_equals_numpy_on_cpu(mean: str) -> None:
    pytest.importorskip("torch", reason="the [gpu] extra (PyTorch) is not installed here")
    ws = Workspace(0.01, 0.01, nx=25, ny=20)
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 0.01, (120, 2))
    y = rng.normal(size=120)
    for kernel in ("se", "matern32"):
        hp = GPHyperparameters(noise_std=0.05, kernel=kernel)
        gp = GaussianProcess(hp, grid=ws.grid, mean=mean).add(X, y)  # type: ignore[arg-type]
        mu, var = exact_grid_posterior_torch(X, y, ws.grid, hp, mean=mean, device="cpu", chunk_bytes=8 * 120 * 2 * 7)
        np.testing.assert_allclose(mu, gp.grid_mean, atol=1e-8)
        assert var is not None
        np.testing.assert_allclose(var, gp.grid_variance, atol=1e-8)


def test_missing_torch_or_device_is_a_clear_error() -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        with pytest.raises(ConfigError, match="PyTorch"):
            exact_grid_posterior_torch([[0.0, 0.0]], [1.0], [[0.0, 0.0]])
        return
    if not cuda_available():
        with pytest.raises(ConfigError, match="CUDA"):
            exact_grid_posterior_torch([[0.0, 0.0]], [1.0], [[0.0, 0.0]], device="cuda")
