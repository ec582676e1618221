"""Gaussian-process regression for stiffness maps."""

from palpate.gp.kernels import Kernel, Matern, SquaredExponential, make_kernel
from palpate.gp.model import Fantasy, GaussianProcess, GPHyperparameters

__all__ = ["Kernel", "SquaredExponential", "Matern", "make_kernel", "GaussianProcess", "GPHyperparameters", "Fantasy"]
