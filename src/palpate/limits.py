"""The limits on what palpate reads and allocates: one memory budget, every maximum derived from it.

Every reader of a user's file and every option that sizes an allocation or a loop asks
this module before it reads or allocates anything, so no input, of any size, makes a
command use more memory than the budget allows (docs/requirements.md, "Limits").

* The **memory budget** is 512 MiB (:data:`DEFAULT_MEMORY_BUDGET_MB`), changed with the
  environment variable ``PALPATE_MEMORY_BUDGET_MB`` (the root option
  ``palpate --memory-budget-mb N`` sets it for one command). The interpreter and the
  libraries come on top of it; the whole process stays within about twice the budget.
* **Files** (:func:`read_text`, :func:`check_file`): only regular files are read (a device
  such as ``/dev/zero``, a FIFO or a directory is refused before it is opened), each no
  larger than its kind's share of the budget (:data:`FILE_SHARES`): a recording 1/8, a
  shape or an image file 1/64, a sweep configuration or a JSON spec 1/128, a calibration
  or a calibration-points file 1/512. Text is UTF-8 (a byte-order mark is dropped); a
  binary or UTF-16 file is refused with a message that says so.
* **Images** (:func:`check_image_pixels`): the pixel count is read from the header before
  any pixel is decoded: at most one pixel per :data:`BYTES_PER_PIXEL` bytes of the budget.
* **CSV** (:func:`check_csv_rows`, :data:`MAX_CSV_FIELD`): at most one row per
  :data:`BYTES_PER_CSV_ROW` bytes of the budget, no field longer than
  :data:`MAX_CSV_FIELD` characters.
* **Sessions** (:func:`session_bytes`, :func:`require_budget`): a candidate grid, the
  samples a session will hold and the largest tour it plans are priced before the
  session starts; **sweeps and tables** (:func:`check_trials`) at most one trial per
  :data:`BYTES_PER_TRIAL` bytes.

Each refusal is one line that states the limit and how to raise it (:data:`RAISE_HINT`).
"""

from __future__ import annotations

import codecs
import math
import os
import stat
from pathlib import Path

from palpate.errors import ConfigError, DataError

__all__ = [
    "MEMORY_BUDGET_ENV", "DEFAULT_MEMORY_BUDGET_MB", "RAISE_HINT", "FILE_SHARES", "BYTES_PER_PIXEL",
    "BYTES_PER_CSV_ROW", "MAX_CSV_FIELD", "MAX_RANGE_FRACTION", "BYTES_PER_CANDIDATE", "BYTES_PER_SIM_CANDIDATE", "BYTES_PER_TRIAL", "BYTES_PER_SLIDE_SAMPLE", "BYTES_PER_SAMPLE",
    "memory_budget", "file_limit", "check_file", "read_text", "read_bytes", "check_image_pixels", "max_csv_rows",
    "check_csv_rows", "session_bytes", "require_budget", "max_trials", "check_trials", "mib",
]

#: Environment variable holding the memory budget, MiB.
MEMORY_BUDGET_ENV = "PALPATE_MEMORY_BUDGET_MB"
#: The memory budget when the environment does not set one, MiB.
DEFAULT_MEMORY_BUDGET_MB = 512
#: Smallest and largest budget accepted, MiB.
_BUDGET_RANGE_MB = (16, 1 << 20)
#: How a refusal says the limit can be raised.
RAISE_HINT = f"raise the memory budget with palpate --memory-budget-mb N or ${MEMORY_BUDGET_ENV}"

#: Largest file of each kind, as a fraction of the memory budget.
FILE_SHARES: dict[str, float] = {
    "recording": 1 / 8,  # dVRK sweeps and probe recordings (CSV)
    "shape": 1 / 64,  # WKT and GeoJSON tumor files
    "image": 1 / 64,  # mask images (compressed size; the pixel count is checked separately)
    "config": 1 / 128,  # sweep configurations (JSON, TOML)
    "spec": 1 / 128,  # JSON specs
    "calibration": 1 / 512,  # probe calibration JSON
    "points": 1 / 512,  # calibration points CSV
}
#: Bytes of the budget each decoded mask-image pixel is charged (RGB, the mask, the contours).
BYTES_PER_PIXEL = 32
#: Bytes of the budget each CSV row is charged (its text, the parsed floats, the arrays).
BYTES_PER_CSV_ROW = 1024
#: Longest CSV field, characters (numbers and short names only).
MAX_CSV_FIELD = 4096
#: Bytes of the budget each candidate-grid point of a session is charged (the posterior
#: mean and sigma, the acquisition, the boundary and the scalable GP's tiles).
BYTES_PER_CANDIDATE = 12 * 1024
#: Bytes each candidate-grid point of a simulated session (measurements at the batch
#: points only, the exact GP priced separately) is charged.
BYTES_PER_SIM_CANDIDATE = 4 * 1024
#: Bytes each sample a session holds is charged (its position, value and the models' rows).
BYTES_PER_SAMPLE = 64
#: Bytes each sample along a sliding tour is charged (the planned points, the readings).
BYTES_PER_SLIDE_SAMPLE = 256
#: Bytes of the budget each trial of a sweep or a table is charged (its spec and result).
BYTES_PER_TRIAL = 4096
#: Largest noise std or bias of a simulated tissue, fractions of its stiffness range
#: (a stated maximum: beyond it the numbers overflow, and nothing physical is that noisy).
MAX_RANGE_FRACTION = 100.0


def mib(n_bytes: float) -> str:
    """``n_bytes`` as the messages print it: ``'512 MiB'``, ``'11.9 GiB'``."""
    if n_bytes >= 2**30:
        return f"{n_bytes / 2**30:.1f} GiB"
    return f"{n_bytes / 2**20:.0f} MiB" if n_bytes >= 2**20 else f"{n_bytes / 2**10:.0f} KiB"


def memory_budget() -> int:
    """The memory budget, bytes: ``$PALPATE_MEMORY_BUDGET_MB`` MiB, else 512 MiB."""
    text = os.environ.get(MEMORY_BUDGET_ENV, "").strip()
    if not text:
        return DEFAULT_MEMORY_BUDGET_MB * 2**20
    try:
        mb = float(text)
    except ValueError:
        mb = math.nan
    lo, hi = _BUDGET_RANGE_MB
    if not (math.isfinite(mb) and lo <= mb <= hi):
        raise ConfigError(f"{MEMORY_BUDGET_ENV} must be a number of MiB in {lo}..{hi}; got {text!r}")
    return int(mb * 2**20)


def file_limit(kind: str) -> int:
    """Largest file of ``kind`` (a key of :data:`FILE_SHARES`), bytes."""
    try:
        share = FILE_SHARES[kind]
    except KeyError:
        raise ConfigError(f"unknown file kind {kind!r}; expected one of {', '.join(FILE_SHARES)}") from None
    return int(memory_budget() * share)


def check_file(path: str | Path, kind: str, *, what: str | None = None) -> int:
    """Refuse ``path`` unless it is a regular file no larger than :func:`file_limit`;
    returns its size, bytes. A missing file raises ``FileNotFoundError`` (an ``OSError``)."""
    p = Path(path)
    label = what or f"{kind} file"
    st = os.stat(p)
    if not stat.S_ISREG(st.st_mode):
        sort = ("a directory" if stat.S_ISDIR(st.st_mode) else "a FIFO" if stat.S_ISFIFO(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise DataError(f"{str(p)!r} is {sort}; a {label} must be a regular file")
    limit = file_limit(kind)
    if st.st_size > limit:
        raise DataError(f"{str(p)!r} is {mib(st.st_size)}; a {label} may be at most {mib(limit)} "
                        f"({FILE_SHARES[kind]:.3g} of the {mib(memory_budget())} memory budget); {RAISE_HINT}")
    return int(st.st_size)


def read_bytes(path: str | Path, kind: str, *, what: str | None = None) -> bytes:
    """The bytes of ``path`` after :func:`check_file`; never more than the limit, even if
    the file grows while it is read."""
    check_file(path, kind, what=what)
    limit = file_limit(kind)
    with open(path, "rb") as fh:
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise DataError(f"{str(path)!r} grew beyond {mib(limit)} while it was read; {RAISE_HINT}")
    return data


def read_text(path: str | Path, kind: str, *, what: str | None = None) -> str:
    """The UTF-8 text of ``path`` (a leading byte-order mark dropped) after :func:`check_file`.

    A file with NUL bytes is refused as binary, a UTF-16/32 file (by its byte-order mark)
    as such, other undecodable bytes with their offset: each a :class:`DataError`.
    """
    data = read_bytes(path, kind, what=what)
    label = what or f"{kind} file"
    for bom, name in ((codecs.BOM_UTF32_LE, "UTF-32"), (codecs.BOM_UTF32_BE, "UTF-32"),
                      (codecs.BOM_UTF16_LE, "UTF-16"), (codecs.BOM_UTF16_BE, "UTF-16")):
        if data.startswith(bom):
            raise DataError(f"{str(path)!r} is {name} text; a {label} must be UTF-8 (save it as UTF-8)")
    if b"\x00" in data[:65536]:
        raise DataError(f"{str(path)!r} is a binary file (it holds NUL bytes); a {label} is UTF-8 text")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{str(path)!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); "
                        f"a {label} must be UTF-8") from None
    return text[1:] if text.startswith("\ufeff") else text


def check_image_pixels(width: int, height: int, *, path: str | Path = "") -> None:
    """Refuse an image of ``width`` x ``height`` pixels that would not fit the budget
    (call it with the size from the header, before decoding)."""
    if width <= 0 or height <= 0:
        raise DataError(f"image {str(path)!r} has no pixels ({width} x {height})")
    most = memory_budget() // BYTES_PER_PIXEL
    if width * height > most:
        raise DataError(f"image {str(path)!r} has {width} x {height} = {width * height / 1e6:.1f} Mpx; at most "
                        f"{most / 1e6:.1f} Mpx fit the {mib(memory_budget())} memory budget; {RAISE_HINT}")


def max_csv_rows() -> int:
    """Most rows a CSV file may hold."""
    return memory_budget() // BYTES_PER_CSV_ROW


def check_csv_rows(n_rows: int, *, path: str | Path = "") -> None:
    """Refuse a CSV file once it holds more than :func:`max_csv_rows` rows."""
    most = max_csv_rows()
    if n_rows > most:
        raise DataError(f"{str(path)!r} has more than {most} rows, the most that fit the "
                        f"{mib(memory_budget())} memory budget; {RAISE_HINT}")


def session_bytes(*, n_grid: int, n_samples: int, largest_tour: int, exact_gp: bool,
                  slide_samples: int = 0, batch: int = 0, per_candidate: int = BYTES_PER_CANDIDATE) -> int:
    """Estimated memory of one session, bytes: ``n_grid`` candidate points (``per_candidate``
    bytes each), ``n_samples`` samples in the end, tours of up to ``largest_tour`` points
    (their pairwise distances), the exact GP's matrices (``exact_gp``: n x n and n x N),
    ``slide_samples`` samples along one sliding tour and a ``batch`` selected on the grid
    (the pending points' covariance rows, batch x N)."""
    n_grid, n, t = int(n_grid), int(n_samples), int(largest_tour)
    gp = 8 * (3 * n * n + 2 * n * n_grid) if exact_gp else 0
    return n_grid * int(per_candidate) + BYTES_PER_SAMPLE * n + gp + 16 * int(batch) * n_grid + 48 * (t + 1) ** 2 + BYTES_PER_SLIDE_SAMPLE * int(slide_samples)


def require_budget(need_bytes: float, what: str, *, most: str | None = None) -> None:
    """Refuse ``what`` (e.g. ``"--grid 5000 (25,000,000 candidates)"``) when it needs more
    than the memory budget; ``most`` says the largest value that fits."""
    budget = memory_budget()
    if need_bytes > budget:
        fits = f" (at most {most} fits)" if most else ""
        raise ConfigError(f"{what} needs about {mib(need_bytes)}, over the {mib(budget)} memory budget{fits}; {RAISE_HINT}")


def max_trials() -> int:
    """Most trials a sweep or a table may run."""
    return memory_budget() // BYTES_PER_TRIAL


def check_trials(n_trials: int, what: str) -> None:
    """Refuse a sweep or a table of more than :func:`max_trials` trials (count them
    before building any)."""
    most = max_trials()
    if n_trials > most:
        raise ConfigError(f"{what} is {n_trials:,} trials; at most {most:,} fit the {mib(memory_budget())} "
                          f"memory budget; {RAISE_HINT}")
