"""Linearization: unwrapped counts -> tip deflection, by a per-segment polynomial.

The air gaps between magnets make the counts-to-position map non-linear with a period of
4 mm (two pole pairs, 8192 unwrapped counts). Following thesis section 2.2.3, one
degree-6 polynomial is fitted over the 4 mm repeating segment and applied per segment:

``phase = frac((u - origin) / 8192)``, ``k = floor((u - origin) / 8192)``,
``t = 2 phase - 1`` (in [-1, 1), for conditioning),
``deflection = k * 4 mm + p(t)``, ``p(t) = sum_j c_j t**j`` (metres).

The polynomial absorbs the offset between the rest position (deflection 0) and the
segment start. Calibration data are pairs (known tip deflection from a reference stage,
metres; *unwrapped* counts averaged while the tip is held there, e.g. 10,000 samples as
in the thesis). Unwrapped counts assume the stream started with the tip at rest (see
:mod:`palpate.probe.unwrap`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.errors import CalibrationError, DataError
from palpate.probe.spec import POLE_PAIR_M, SEGMENT_COUNTS, SEGMENT_M

__all__ = ["Calibration", "fit_calibration", "read_calibration_points", "FORMAT", "VERSION"]

#: ``format`` field of a calibration file.
FORMAT = "palpate.probe.calibration"
#: Version of the calibration file format written by this code.
VERSION = 1


@dataclass(frozen=True)
class Calibration:
    """A fitted (or nominal) counts-to-deflection map; see the module docstring.

    Attributes
    ----------
    coefficients:
        Power-series coefficients ``c_0..c_d`` of ``p(t)``, metres (degree ``d <= 6``).
    origin_counts:
        Unwrapped count at which segment 0 starts.
    segment_counts, segment_m:
        Length of the repeating segment in counts (8192) and metres (4e-3).
    residual_rms_m, residual_max_m:
        Fit residuals over the calibration points, metres (NaN for a nominal map).
    n_points:
        Number of calibration points fitted (0 for a nominal map).
    note:
        Free text (where and how it was measured).
    lag_s:
        The probe's filter lag, seconds: a reading belongs where the tip was this long
        before it (:mod:`palpate.probe.lag`; the 50-sample average at 300 Hz gives
        81.7 ms); NaN when not measured (the file key is optional).
    """

    coefficients: tuple[float, ...]
    origin_counts: float = 0.0
    segment_counts: float = float(SEGMENT_COUNTS)
    segment_m: float = SEGMENT_M
    residual_rms_m: float = math.nan
    residual_max_m: float = math.nan
    n_points: int = 0
    note: str = field(default="", compare=False)
    lag_s: float = math.nan

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in self.coefficients)
        object.__setattr__(self, "coefficients", c)
        if not 1 <= len(c) <= 7:
            raise CalibrationError(
                f"a calibration polynomial has 1..7 coefficients (degree <= 6), got {len(c)}"
            )
        if not all(math.isfinite(v) for v in c):
            raise CalibrationError(f"calibration coefficients must be finite, got {c!r}")
        if not math.isfinite(self.origin_counts):
            raise CalibrationError(f"origin_counts must be finite, got {self.origin_counts!r}")
        if not (math.isfinite(self.segment_counts) and self.segment_counts > 0):
            raise CalibrationError(f"segment_counts must be positive, got {self.segment_counts!r}")
        if not (math.isfinite(self.segment_m) and self.segment_m > 0):
            raise CalibrationError(f"segment_m must be positive, got {self.segment_m!r}")
        if not (math.isnan(self.lag_s) or (math.isfinite(self.lag_s) and self.lag_s >= 0)):
            raise CalibrationError(f"lag_s must be a non-negative number of seconds (or NaN: not measured), got {self.lag_s!r}")

    @classmethod
    def nominal(cls) -> Calibration:
        """The uncalibrated map: 2 mm per 4096 counts, deflection 0 at ``u = 0``.

        Off by the magnets' non-linearity (a fraction of a millimetre) and by the rest
        offset; use only when no calibration file exists, and say so.
        """
        half = SEGMENT_M / 2
        return cls((half, half), note="nominal: 2 mm per 4096 counts, no linearization")

    @property
    def degree(self) -> int:
        """Degree of the segment polynomial."""
        return len(self.coefficients) - 1

    def linearize(self, u: ArrayLike) -> NDArray[np.float64]:
        """Tip deflection, metres, for ``(n,)`` unwrapped counts (NaN stays NaN)."""
        a = np.asarray(u, dtype=np.float64)
        q = (a - self.origin_counts) / self.segment_counts
        k = np.floor(q)
        t = 2.0 * (q - k) - 1.0
        c = self.coefficients
        p = np.full_like(t, c[-1])
        for coef in c[-2::-1]:  # Horner
            p *= t
            p += coef
        p += k * self.segment_m
        return p

    # -- file format ------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready dictionary written by :meth:`save`."""
        d = asdict(self)
        return {
            "format": FORMAT,
            "version": VERSION,
            "basis": "deflection_m = floor(q) * segment_m + sum_j coefficients_m[j] * t**j, "
            "q = (u - origin_counts) / segment_counts, t = 2 * frac(q) - 1",
            "coefficients_m": list(d["coefficients"]),
            "origin_counts": d["origin_counts"],
            "segment_counts": d["segment_counts"],
            "segment_m": d["segment_m"],
            "residual_rms_m": _or_none(self.residual_rms_m),
            "residual_max_m": _or_none(self.residual_max_m),
            "n_points": d["n_points"],
            "note": d["note"],
            "lag_s": _or_none(self.lag_s),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Calibration:
        """Inverse of :meth:`to_dict`; refuses another format or a newer version."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise CalibrationError(f"not a palpate probe calibration (format {got!r})")
        if d.get("version") != VERSION:
            raise CalibrationError(
                f"unsupported calibration file version {d.get('version')!r}; "
                f"this palpate reads version {VERSION}"
            )
        try:
            return cls(
                tuple(d["coefficients_m"]),
                origin_counts=float(d["origin_counts"]),
                segment_counts=float(d["segment_counts"]),
                segment_m=float(d["segment_m"]),
                residual_rms_m=_or_nan(d.get("residual_rms_m")),
                residual_max_m=_or_nan(d.get("residual_max_m")),
                n_points=int(d.get("n_points", 0)),
                note=str(d.get("note", "")),
                lag_s=_or_nan(d.get("lag_s")),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            if isinstance(exc, CalibrationError):
                raise
            raise CalibrationError(f"malformed calibration file: {exc!r}") from exc

    def save(self, path: str | Path) -> None:
        """Write the calibration as a small JSON file."""
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a file written by :meth:`save`."""
        from palpate.limits import read_text

        text = read_text(path, "calibration", what="calibration file")
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CalibrationError(f"{path}: not JSON ({exc})") from exc
        except RecursionError:
            raise CalibrationError(f"{path}: JSON nested too deeply; not a palpate probe calibration") from None
        try:
            return cls.from_dict(d)
        except CalibrationError as exc:
            raise CalibrationError(f"{path}: {exc}") from exc


def read_calibration_points(path: str | Path) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``position_m`` (n,) metres and ``counts`` (n,) of a calibration-points CSV with the
    columns ``position_m,counts`` (more columns allowed; ``#`` lines skipped), read within
    the limits of :mod:`palpate.limits`. Raises :class:`DataError` naming the file and line."""
    import csv

    from palpate.limits import check_csv_rows, read_text

    lines = read_text(path, "points", what="calibration-points file").splitlines()
    check_csv_rows(len(lines), path=path)
    header: list[str] | None = None
    pos: list[float] = []
    cnt: list[float] = []
    try:
        for lineno, row in enumerate(csv.reader(lines), start=1):
            if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                continue
            if header is None:
                header = [h.strip() for h in row]
                if "position_m" not in header or "counts" not in header:
                    raise DataError(f"{path} line {lineno}: need columns position_m,counts; got {','.join(header)[:120]!r}")
                i, j = header.index("position_m"), header.index("counts")
                continue
            try:
                x, c = float(row[i]), float(row[j])
            except (ValueError, IndexError) as exc:
                raise DataError(f"{path} line {lineno}: {exc}") from exc
            if not (math.isfinite(x) and math.isfinite(c)):
                raise DataError(f"{path} line {lineno}: position_m and counts must be finite; got {row[i]!r}, {row[j]!r}")
            pos.append(x)
            cnt.append(c)
    except csv.Error as exc:
        raise DataError(f"{path}: not a readable CSV ({exc})") from exc
    if header is None:
        raise DataError(f"{path}: empty, no header row (expected position_m,counts)")
    return np.asarray(pos, dtype=np.float64), np.asarray(cnt, dtype=np.float64)


def _or_none(v: float) -> float | None:
    return None if not math.isfinite(v) else v


def _or_nan(v: Any) -> float:
    return math.nan if v is None else float(v)


def fit_calibration(
    positions_m: ArrayLike,
    counts: ArrayLike,
    *,
    degree: int = 6,
    origin_counts: float = 0.0,
    max_rms_m: float = 10e-6,
    max_abs_m: float = 50e-6,
    max_phase_gap: float = 0.125,
    note: str = "",
) -> Calibration:
    """Fit the per-segment polynomial from reference points.

    Parameters
    ----------
    positions_m:
        ``(n,)`` known tip deflections from the reference stage, metres.
    counts:
        ``(n,)`` unwrapped counts averaged at each position.
    degree:
        Polynomial degree (6 in the thesis).
    origin_counts:
        Unwrapped count where segment 0 starts.
    max_rms_m, max_abs_m:
        Refuse the fit if the residual RMS or largest residual exceeds these (metres).
    max_phase_gap:
        Largest allowed gap between calibration points, as a fraction of the segment
        (0.125 = 0.5 mm): the points must cover a whole period without holes.

    Raises
    ------
    CalibrationError
        Too few points, not a whole period, a gap, a non-monotonic fit, or a residual
        over the limits; the message names the value.
    """
    x = np.asarray(positions_m, dtype=np.float64).reshape(-1)
    u = np.asarray(counts, dtype=np.float64).reshape(-1)
    if x.shape != u.shape:
        raise DataError(f"positions_m {x.shape} and counts {u.shape} must have the same shape")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise DataError("calibration positions and counts must be finite (found NaN or inf)")
    if not 1 <= degree <= 6:
        raise CalibrationError(f"degree must be in 1..6, got {degree!r}")
    need = 2 * (degree + 1)
    if x.size < need:
        raise CalibrationError(
            f"a degree-{degree} calibration needs at least {need} points, got {x.size}"
        )
    span_m = float(x.max() - x.min())
    if span_m < SEGMENT_M:
        raise CalibrationError(
            f"calibration points span {span_m * 1e3:.3f} mm of tip travel; a whole "
            f"{SEGMENT_M * 1e3:.0f} mm segment (two {POLE_PAIR_M * 1e3:.0f} mm pole pairs) "
            "is needed"
        )
    q = (u - origin_counts) / SEGMENT_COUNTS
    k = np.floor(q)
    phase = q - k
    ph = np.sort(phase)
    gaps = np.diff(np.concatenate([ph, [ph[0] + 1.0]]))
    gap = float(gaps.max())
    if gap > max_phase_gap:
        raise CalibrationError(
            f"calibration points leave a gap of {gap * SEGMENT_M * 1e3:.3f} mm in the "
            f"{SEGMENT_M * 1e3:.0f} mm segment (allowed {max_phase_gap * SEGMENT_M * 1e3:.3f} "
            "mm): add positions in the gap"
        )
    t = 2.0 * phase - 1.0
    y = x - k * SEGMENT_M
    coef = np.polynomial.polynomial.polyfit(t, y, degree)
    deriv = np.polynomial.polynomial.polyval(
        np.linspace(-1, 1, 1001), np.polynomial.polynomial.polyder(coef)
    )
    if np.any(deriv <= 0):
        raise CalibrationError(
            "the fitted segment polynomial is not increasing over the segment (min slope "
            f"{deriv.min():.3g} m per unit phase): the counts do not grow with the tip position"
        )
    cal = Calibration(tuple(coef), origin_counts=origin_counts, n_points=int(x.size), note=note)
    r = x - cal.linearize(u)
    rms = float(np.sqrt(np.mean(r**2)))
    mx = float(np.max(np.abs(r)))
    if rms > max_rms_m or mx > max_abs_m:
        raise CalibrationError(
            f"calibration residual RMS {rms * 1e6:.2f} um (max {mx * 1e6:.2f} um) exceeds the "
            f"limits of {max_rms_m * 1e6:.2f} um RMS / {max_abs_m * 1e6:.2f} um max: check the "
            "reference positions, that counts are unwrapped and averaged, and the degree"
        )
    return Calibration(
        tuple(coef),
        origin_counts=origin_counts,
        residual_rms_m=rms,
        residual_max_m=mx,
        n_points=int(x.size),
        note=note,
    )
