"""palpate: autonomous robotic palpation.

The PALP probe's signal chain, Gaussian Process Adaptive Sampling of a buried tumor's
boundary (EVR, UCB, ILS-UCB and better), and palpation sessions on a simulated or real
robot. See the README for a tour.
"""

from palpate.errors import PalpateError

__version__ = "0.3.0"

__all__ = ["PalpateError", "__version__"]
