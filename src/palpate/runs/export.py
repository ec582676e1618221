"""Export a stored session's measurements to CSV or Parquet (read-only on the log).

Both write through :func:`palpate.runs.outputs.atomic_output`: the output appears
complete or not at all, an older file of that name is kept on any error, and the log and
its companion files are never a valid target. An unknown session is an error (nothing is
written). CSV text cells are escaped against formula injection.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any, Protocol

from palpate.errors import ConfigError
from palpate.runs.outputs import atomic_output
from palpate.runs.schema import COLUMNS, MeasurementRow, SessionInfo

__all__ = ["export_csv", "export_parquet", "csv_cell"]

#: First characters that make a spreadsheet read a text cell as a formula (OWASP).
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


class SessionSource(Protocol):
    """What export reads of a store (:class:`~palpate.runs.store.SessionStore`)."""

    def rows(self, session_id: str) -> list[MeasurementRow]: ...

    def info(self, session_id: str) -> SessionInfo: ...

    def files(self) -> list[Path]: ...


def csv_cell(v: Any) -> Any:
    """A CSV cell: None as empty, booleans as 0/1, numbers unchanged, and text that a
    spreadsheet would run as a formula (starting with ``= + - @``, tab or CR) prefixed
    with ``'``."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, int | float):
        return v
    text = v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)
    return "'" + text if text.startswith(_FORMULA_START) else text


def export_csv(store: SessionSource, session_id: str, path: str | os.PathLike[str]) -> int:
    """Write the measurements to CSV (one row each, columns :data:`COLUMNS`); returns rows."""
    store.info(session_id)  # an unknown session raises before anything is written
    rows = store.rows(session_id)
    with atomic_output(path, protect=store.files()) as tmp, open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([csv_cell(v) for v in r.as_tuple()])
    return len(rows)


def export_parquet(store: SessionSource, session_id: str, path: str | os.PathLike[str]) -> int:
    """Write the measurements to Parquet (needs ``pyarrow``: ``pip install palpate[parquet]``)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise ConfigError("Parquet export needs pyarrow: pip install 'palpate[parquet]'") from exc
    info = store.info(session_id)
    rows = store.rows(session_id)
    cols: dict[str, list[Any]] = {c: [getattr(r, c) for r in rows] for c in COLUMNS}
    table = pa.table(cols).replace_schema_metadata(
        {"palpate_session": session_id, "palpate_spec": json.dumps(info.spec), "palpate_code_hash": info.code_hash}
    )
    with atomic_output(path, protect=store.files()) as tmp:
        pq.write_table(table, str(tmp))
    return len(rows)
