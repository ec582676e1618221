"""Choosing the GP model by problem size: the exact GP as the reference, LocalGP at scale."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Literal

from numpy.typing import ArrayLike

from palpate.errors import ConfigError
from palpate.geometry import as_points
from palpate.gp.local import LocalGP, LocalGPOptions
from palpate.gp.model import DEFAULT_MEMORY_BUDGET, GaussianProcess, GPHyperparameters, MeanBasis
from palpate.gp.protocol import GridModel

__all__ = ["make_model", "EXACT_MAX", "choose_kind"]

#: Largest expected number of samples for which ``make_model`` picks the exact GP.
#: Measured (docs/scale.md): at 1,000 samples on the 40,000-point grid one live
#: iteration with the exact GP costs several times LocalGP's.
EXACT_MAX = 500

ModelKind = Literal["auto", "exact", "local"]


def choose_kind(n_expected: int, n_grid: int, *, mean: str = "zero", memory_budget: int = DEFAULT_MEMORY_BUDGET,
                exact_max: int = EXACT_MAX) -> Literal["exact", "local"]:
    """``"exact"`` when ``n_expected`` samples fit ``exact_max`` and the memory budget
    (an (n_expected x n_grid) float64 matrix), or the mean needs the exact GP; else ``"local"``."""
    if mean not in ("zero", "baseline"):
        return "exact"
    fits = n_expected * max(n_grid, 1) * 8 <= memory_budget
    return "exact" if (n_expected <= exact_max and fits) else "local"


def make_model(
    n_expected: int,
    grid: ArrayLike,
    *,
    hyper: GPHyperparameters | None = None,
    mean: MeanBasis = "zero",
    bounds: tuple[float, float, float, float] | None = None,
    kind: ModelKind = "auto",
    sample_spacing: float | None = None,
    options: LocalGPOptions | None = None,
    memory_budget: int = DEFAULT_MEMORY_BUDGET,
    exact_max: int = EXACT_MAX,
) -> GridModel:
    """A GP for about ``n_expected`` samples on ``grid`` (N, 2), metres.

    ``kind="auto"`` picks the exact :class:`GaussianProcess` up to ``exact_max`` samples
    (and only while its (n x N) grid rows fit ``memory_budget``), :class:`LocalGP`
    beyond; ``"exact"`` or ``"local"`` forces one. ``sample_spacing`` (metres between
    consecutive samples along the probe's path: 1e-3 for sliding at 1 sample/mm) sets
    LocalGP's aggregation cell to that spacing, clipped to [lengthscale / 10,
    lengthscale / 2.5], unless ``options.cell`` is given; without it the cell is
    lengthscale / 10 (the accurate choice for dense rasters).
    """
    if not (isinstance(n_expected, int) and n_expected >= 0):
        raise ConfigError(f"n_expected must be an integer >= 0; got {n_expected!r}")
    if kind not in ("auto", "exact", "local"):
        raise ConfigError(f"kind must be 'auto', 'exact' or 'local'; got {kind!r}")
    if sample_spacing is not None and not (math.isfinite(sample_spacing) and sample_spacing > 0):
        raise ConfigError(f"sample_spacing must be > 0 metres; got {sample_spacing!r}")
    g = as_points(grid, name="grid")
    hp = hyper or GPHyperparameters()
    chosen = choose_kind(n_expected, len(g), mean=mean, memory_budget=memory_budget, exact_max=exact_max) if kind == "auto" else kind
    if chosen == "exact":
        return GaussianProcess(hp, grid=g, mean=mean, bounds=bounds, memory_budget=memory_budget)
    if mean not in ("zero", "baseline"):
        raise ConfigError(f"the scalable LocalGP supports mean='zero' or 'baseline'; got {mean!r}")
    opts = options or LocalGPOptions()
    if sample_spacing is not None and opts.cell is None:
        ls = float(sum(hp.lengthscale) / 2) if isinstance(hp.lengthscale, tuple) else float(hp.lengthscale)
        opts = replace(opts, cell=min(max(sample_spacing, ls / 10), ls / 2.5))
    return LocalGP(hp, grid=g, mean=mean, bounds=bounds, options=opts, memory_budget=memory_budget)
