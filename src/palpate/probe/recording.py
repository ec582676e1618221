"""Probe recordings: palpate's own CSV, and the recorded dVRK sweep format.

**palpate probe recording** (written by :class:`RecordingWriter`, ``probe stream
--record``): UTF-8 CSV; first the metadata as ``# key: value`` lines (``format:
palpate.probe.recording``, ``version: 1``, ``url``, ``firmware``, ...), then the header
``seq,t_s,host_t,count,status,gap_before,deflection_m,force_n,flags`` and one row per
sample (SI units; ``nan`` where not usable).

**dVRK sweep** (the dVRK recording format, as in the shipped examples): header
``value,x_m,y_m,z_m,r11,...,r33``; ``value`` is the probe reading in the firmware's raw
linearized units (not millimetres), ``x_m, y_m, z_m`` the PSM tool tip in the robot base
frame, metres, and ``r11..r33`` its rotation, row-major.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from palpate.errors import DataError
from palpate.limits import check_csv_rows, check_file, read_text
from palpate.probe.device import Readings

__all__ = [
    "RECORDING_FORMAT",
    "RECORDING_COLUMNS",
    "RecordingWriter",
    "Recording",
    "read_recording",
    "DvrkSweep",
    "read_dvrk_sweep",
    "is_dvrk_sweep",
    "DVRK_COLUMNS",
    "DVRK_MIN_ROWS",
]

RECORDING_FORMAT = "palpate.probe.recording"
RECORDING_COLUMNS = (
    "seq",
    "t_s",
    "host_t",
    "count",
    "status",
    "gap_before",
    "deflection_m",
    "force_n",
    "flags",
)
DVRK_COLUMNS = ("value", "x_m", "y_m", "z_m") + tuple(
    f"r{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)
)


class RecordingWriter:
    """Append :class:`~palpate.probe.device.Readings` to a recording CSV; a context manager.

    Every block is flushed to the OS as it is written, so a crash loses at most the block
    being written.
    """

    def __init__(self, path: str | Path, *, metadata: dict[str, str] | None = None) -> None:
        self.path = Path(path)
        self._fh: TextIO = self.path.open("w", encoding="utf-8", newline="")
        meta = {"format": RECORDING_FORMAT, "version": "1"}
        meta.update({k: str(v) for k, v in (metadata or {}).items()})
        for k, v in meta.items():
            if "\n" in k or "\n" in v or ":" in k:
                raise DataError(
                    f"metadata key/value must be one line without ':' in the key: {k!r}"
                )
            self._fh.write(f"# {k}: {v}\n")
        self._fh.write(",".join(RECORDING_COLUMNS) + "\n")
        self.rows = 0

    def write(self, readings: Readings) -> None:
        """Append one block of samples."""
        buf = io.StringIO()
        for s in readings.samples():
            buf.write(
                f"{s.seq},{s.t_s!r},{s.host_t!r},{s.raw_count},{s.status},{s.gap_before},"
                f"{s.deflection_m!r},{s.force_n!r},{s.flags}\n"
            )
        self._fh.write(buf.getvalue())
        self._fh.flush()
        self.rows += len(readings)

    def close(self) -> None:
        """Flush and close; idempotent."""
        if not self._fh.closed:
            self._fh.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class Recording:
    """A palpate probe recording: ``columns[name]`` is an ``(n,)`` array."""

    metadata: dict[str, str]
    columns: dict[str, NDArray[np.float64]] = field(repr=False)

    def __len__(self) -> int:
        return int(self.columns["seq"].shape[0])


def _header_and_rows(path: Path) -> tuple[dict[str, str], list[str], list[list[str]]]:
    meta: dict[str, str] = {}
    lines = read_text(path, "recording", what="probe recording").splitlines()
    check_csv_rows(len(lines), path=path)
    body = []
    for line in lines:
        if line.startswith("#"):
            if ":" in line:
                k, v = line[1:].split(":", 1)
                meta[k.strip()] = v.strip()
        elif line.strip():
            body.append(line)
    if not body:
        raise DataError(f"{path}: no header row")
    try:
        reader = csv.reader(body)
        header = [h.strip() for h in next(reader)]
        return meta, header, list(reader)
    except csv.Error as exc:
        raise DataError(f"{path}: not a readable CSV ({exc})") from exc


def _to_array(path: Path, header: list[str], rows: list[list[str]]) -> NDArray[np.float64]:
    try:
        a = np.array(rows, dtype=np.float64)
    except ValueError as exc:
        raise DataError(f"{path}: non-numeric or ragged rows ({exc})") from exc
    if a.size == 0:
        a = np.zeros((0, len(header)))
    if a.ndim != 2 or a.shape[1] != len(header):
        raise DataError(f"{path}: rows do not have {len(header)} fields")
    return a


def read_recording(path: str | Path) -> Recording:
    """Read a file written by :class:`RecordingWriter`."""
    p = Path(path)
    meta, header, rows = _header_and_rows(p)
    if meta.get("format") != RECORDING_FORMAT:
        raise DataError(f"{p}: not a palpate probe recording (format {meta.get('format')!r})")
    if meta.get("version") != "1":
        raise DataError(f"{p}: unsupported recording version {meta.get('version')!r}")
    missing = [c for c in RECORDING_COLUMNS if c not in header]
    if missing:
        raise DataError(f"{p}: missing columns {missing}")
    a = _to_array(p, header, rows)
    return Recording(meta, {c: a[:, header.index(c)] for c in RECORDING_COLUMNS})


@dataclass(frozen=True)
class DvrkSweep:
    """A recorded dVRK sweep (``n`` samples).

    Attributes
    ----------
    value:
        ``(n,)`` probe reading in raw linearized encoder units (larger = more deflection).
    position_m:
        ``(n, 3)`` tool-tip positions in the robot base frame, metres.
    rotation:
        ``(n, 3, 3)`` tool orientations.
    """

    value: NDArray[np.float64]
    position_m: NDArray[np.float64]
    rotation: NDArray[np.float64]
    path: str = ""

    def __len__(self) -> int:
        return int(self.value.shape[0])


def is_dvrk_sweep(path: str | Path) -> bool:
    """True if the file's first line is the dVRK sweep header (comma, ``;`` or tab separated)."""
    check_file(path, "recording", what="recording")
    with Path(path).open("rb") as fh:
        head = fh.read(4096)
    first = head.decode("utf-8", errors="replace").lstrip("\ufeff").splitlines()[:1]
    if not first:
        return False
    line = first[0].strip()
    sep = _separator(line)
    return tuple(h.strip() for h in line.split(sep)) == DVRK_COLUMNS


def _separator(header: str) -> str:
    """The field separator of a CSV header line: ``,`` unless the line has none and holds
    ``;`` or a tab (as spreadsheets in many locales write)."""
    if "," not in header:
        for sep in (";", "\t"):
            if sep in header:
                return sep
    return ","


#: Fewest samples a dVRK sweep file may hold.
DVRK_MIN_ROWS = 10
#: Largest coordinate a dVRK sweep may hold, metres (larger ones are millimetres).
_DVRK_MAX_COORDINATE_M = 2.0


def read_dvrk_sweep(path: str | Path) -> DvrkSweep:
    """Read a dVRK sweep CSV (``value,x_m,y_m,z_m,r11..r33``): the one reader of the format.

    Checks: the header names every column of :data:`DVRK_COLUMNS` (in any order, more
    allowed); every row has a finite number in each; at least :data:`DVRK_MIN_ROWS`
    rows; positions in metres (no coordinate beyond 2 m); ``r11..r33`` rotation
    matrices. Raises :class:`~palpate.errors.DataError` naming the file and the line
    (blank lines and ``#`` comments are skipped). The file is read within the limits of
    :mod:`palpate.limits` (size, rows); a UTF-8 byte-order mark is dropped, and a header
    without commas that holds ``;`` or tabs sets that separator.
    """
    p = Path(path)
    text = read_text(p, "recording", what="dVRK sweep")
    lines = text.splitlines()
    check_csv_rows(len(lines), path=p)
    first = next((ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")), "")
    sep = _separator(first)
    del text
    try:
        header, data = _sweep_data(p, lines, sep)
    except csv.Error as exc:
        raise DataError(f"{p}: not a readable CSV ({exc}); a dVRK sweep holds numbers only") from exc
    if header is None:
        raise DataError(f"{p}: empty, no header row")
    if len(data) < DVRK_MIN_ROWS:
        raise DataError(f"{p}: {len(data)} samples; a dVRK sweep needs at least {DVRK_MIN_ROWS}")
    a = np.asarray(data, dtype=np.float64)
    big = float(np.max(np.abs(a[:, 1:4])))
    if big > _DVRK_MAX_COORDINATE_M:
        raise DataError(f"{p}: positions up to {big:.1f}; expected metres (millimetres?)")
    rot = a[:, 4:].reshape(-1, 3, 3)
    if not math.isclose(float(np.median(np.abs(np.linalg.det(rot)))), 1.0, abs_tol=0.05):
        raise DataError(f"{p}: r11..r33 are not rotation matrices (|det| far from 1)")
    return DvrkSweep(a[:, 0].copy(), a[:, 1:4].copy(), rot, str(p))


def _sweep_data(p: Path, lines: list[str], sep: str) -> tuple[list[str] | None, list[list[float]]]:
    """The header and the checked numeric rows of a dVRK sweep's ``lines``."""
    header: list[str] | None = None
    idx: list[int] = []
    data: list[list[float]] = []
    for lineno, row in enumerate(csv.reader(lines, delimiter=sep), start=1):
        if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [h.strip() for h in row]
            missing = [c for c in DVRK_COLUMNS if c not in header]
            if missing:
                seen = f" (fields separated by {sep!r})" if sep != "," else ""
                raise DataError(
                    f"{p} line {lineno}: not a dVRK sweep, missing columns {missing}{seen}; "
                    f"expected {','.join(DVRK_COLUMNS)}"
                )
            idx = [header.index(c) for c in DVRK_COLUMNS]
            continue
        try:
            vals = [float(row[i]) for i in idx]
        except (ValueError, IndexError) as exc:
            raise DataError(f"{p} line {lineno} (data row {len(data) + 1}): {exc}") from exc
        if not all(math.isfinite(v) for v in vals):
            bad = [c for c, v in zip(DVRK_COLUMNS, vals, strict=True) if not math.isfinite(v)]
            raise DataError(f"{p} line {lineno} (data row {len(data) + 1}): value not finite in {', '.join(bad)}")
        data.append(vals)
    return header, data
