"""Gaussian-process regression for stiffness maps."""

from palpate.gp.factory import make_model
from palpate.gp.kernels import Kernel, Matern, SquaredExponential, make_kernel
from palpate.gp.local import LocalFantasy, LocalGP, LocalGPOptions
from palpate.gp.model import Fantasy, GaussianProcess, GPHyperparameters
from palpate.gp.protocol import GridModel, VarianceFantasy

__all__ = [
    "Kernel",
    "SquaredExponential",
    "Matern",
    "make_kernel",
    "GaussianProcess",
    "GPHyperparameters",
    "Fantasy",
    "GridModel",
    "VarianceFantasy",
    "LocalGP",
    "LocalGPOptions",
    "LocalFantasy",
    "make_model",
]
