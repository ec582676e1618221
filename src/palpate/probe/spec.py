"""The PALP probe's hardware constants (thesis Table 2.1), in SI units.

The encoder (NSE5310) reports a position within one magnet pole pair as an integer
``0..4095``. Pole pairs are 2 mm long, so one count is ``2 mm / 4096 = 0.488 um`` of
magnet travel; the air gaps between magnets make the counts-to-position map non-linear
with a period of two pole pairs, 4 mm (8192 counts). Hard stops limit the tip to 12 mm.
"""

from __future__ import annotations

__all__ = [
    "COUNTS_PER_POLE_PAIR",
    "MAX_COUNT",
    "WRAP_THRESHOLD",
    "POLE_PAIR_M",
    "SEGMENT_M",
    "SEGMENT_COUNTS",
    "HARD_STOP_M",
    "SPRING_RATE_N_PER_M",
    "TIP_RADIUS_M",
    "SAMPLE_RATE_HZ",
    "NOISE_SIGMA_M",
    "FILTER_WINDOW",
    "DETECTION_SIGMAS",
    "METRES_PER_COUNT",
]

#: Counts per pole pair reported by the encoder (values 0..4095).
COUNTS_PER_POLE_PAIR: int = 4096
#: Largest valid raw count.
MAX_COUNT: int = COUNTS_PER_POLE_PAIR - 1
#: A consecutive difference strictly beyond +-4000 counts is a pole-pair crossing.
WRAP_THRESHOLD: int = 4000
#: Length of one magnet pole pair, metres.
POLE_PAIR_M: float = 2e-3
#: Length of the repeating non-linear segment (two pole pairs), metres.
SEGMENT_M: float = 4e-3
#: Unwrapped counts in one repeating segment.
SEGMENT_COUNTS: int = 2 * COUNTS_PER_POLE_PAIR
#: Nominal magnet travel per count, metres (before linearization).
METRES_PER_COUNT: float = POLE_PAIR_M / COUNTS_PER_POLE_PAIR
#: Mechanical range of the tip (hard stop), metres.
HARD_STOP_M: float = 12e-3
#: Spring rate k: 0.08 N/mm = 80 N/m.
SPRING_RATE_N_PER_M: float = 80.0
#: Radius of the spherical tip, metres.
TIP_RADIUS_M: float = 2.25e-3
#: Encoder sample rate over I2C, hertz.
SAMPLE_RATE_HZ: float = 300.0
#: Standard deviation of the raw (unfiltered) tip position, metres.
NOISE_SIGMA_M: float = 12.9e-6
#: Taps of the moving-average filter.
FILTER_WINDOW: int = 50
#: Contact / detection threshold in multiples of the baseline noise.
DETECTION_SIGMAS: float = 4.0
