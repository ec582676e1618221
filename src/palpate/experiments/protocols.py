"""The thesis's experiments as data: Table 3.1's cells and published numbers."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Table31Row", "TABLE31_ROWS", "TABLE31_THESIS", "ALGORITHMS", "TUMORS"]

ALGORITHMS = ("evr", "ucb", "ils-ucb")
TUMORS = ("disk", "horseshoe")


@dataclass(frozen=True)
class Table31Row:
    """One row of Table 3.1: a noise level or a bias level (fractions of the range).

    The thesis does not state the noise of its bias rows; palpate simulates them
    without noise (the GP still assumes its 1 % noise floor).
    """

    factor: str  # "noise" or "bias"
    value: float

    @property
    def noise(self) -> float:
        return self.value if self.factor == "noise" else 0.0

    @property
    def bias(self) -> float:
        return self.value if self.factor == "bias" else 0.0

    @property
    def label(self) -> str:
        return f"{self.factor} {self.value * 100:g}%"


TABLE31_ROWS: tuple[Table31Row, ...] = tuple(
    [Table31Row("noise", v) for v in (0.01, 0.05, 0.10, 0.25)] + [Table31Row("bias", v) for v in (0.01, 0.05, 0.10, 1.00)]
)

#: The thesis's Table 3.1 (error, % of search area): row label -> tumor -> algorithm -> value.
TABLE31_THESIS: dict[str, dict[str, dict[str, float]]] = {}
_raw = {
    "noise 1%": (0.840, 0.567, 0.056, 1.467, 1.001, 0.175),
    "noise 5%": (0.807, 0.672, 0.177, 1.525, 1.256, 0.373),
    "noise 10%": (1.189, 0.951, 0.393, 2.155, 2.135, 0.749),
    "noise 25%": (2.610, 2.870, 1.314, 3.987, 5.116, 2.210),
    "bias 1%": (0.759, 0.573, 0.060, 1.255, 1.093, 0.141),
    "bias 5%": (0.667, 0.818, 0.267, 1.460, 1.186, 0.305),
    "bias 10%": (5.064, 5.085, 3.906, 4.212, 4.881, 3.234),
    "bias 100%": (11.084, 10.818, 9.810, 10.084, 10.085, 10.091),
}
for _label, _v in _raw.items():
    TABLE31_THESIS[_label] = {
        "disk": dict(zip(ALGORITHMS, _v[:3], strict=True)),
        "horseshoe": dict(zip(ALGORITHMS, _v[3:], strict=True)),
    }
