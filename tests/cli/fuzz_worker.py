"""Runs command-line fuzz cases in one process and reports each as a JSON line.

Started by tests/cli/test_fuzz.py as ``python -m tests.cli.fuzz_worker SCRATCH`` with an
address-space limit (``resource.RLIMIT_AS``) and the cases as a JSON list on stdin; each
case runs through click's CliRunner in this process (one interpreter start for all),
with the scratch folder as the working directory. For each case it reports the exit
status, stderr, whether an exception escaped the command, whether any file under the
scratch folder changed (sizes and modification times of all files; for every ``.db``
file, SHA-256 of its schema and rows, or of its bytes when it is not SQLite; SQLite's ``-shm`` index and an empty ``-wal`` that opening a log may leave hold no
data and are not counted), and the process's peak resident memory so far.
"""

from __future__ import annotations

import hashlib
import json
import os
import resource
import sys
import time
import traceback
from pathlib import Path


def log_digest(path: Path) -> str:
    """SHA-256 of what a log holds: its schema and every row of every table, read through
    SQLite read-only (the WAL included); of the bytes when the file is not SQLite."""
    import sqlite3

    h = hashlib.sha256()
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type = 'table' ORDER BY name")]
            for row in con.execute("SELECT type, name, sql FROM sqlite_master ORDER BY type, name"):
                h.update(repr(row).encode())
            for t in tables:
                for row in sorted(repr(r) for r in con.execute(f'SELECT * FROM "{t}"')):
                    h.update(row.encode())
        finally:
            con.close()
        return "rows:" + h.hexdigest()
    except sqlite3.Error:
        return "bytes:" + hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot(root: Path) -> dict[str, str]:
    """Every file under ``root`` (not following links): size and mtime, and the SHA-256 of logs."""
    out: dict[str, str] = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            out[str((Path(dirpath) / name).relative_to(root))] = "dir"
        for name in filenames:
            p = Path(dirpath) / name
            try:
                st = p.lstat()
            except OSError:
                continue
            if name.endswith("-shm") or (name.endswith("-wal") and st.st_size == 0):
                continue  # SQLite's shared-memory index and an empty WAL hold no data
            sig = f"{st.st_mode:o}:{st.st_size}:{st.st_mtime_ns}"
            if p.suffix == ".db" and p.is_file() and st.st_size < 2**24:
                sig = f"{st.st_mode:o}:" + log_digest(p)  # a log: its rows, not SQLite's page bookkeeping
            out[str(p.relative_to(root))] = sig
    return out


def main() -> None:
    from click.testing import CliRunner

    from palpate.cli.main import main as cli

    scratch = Path(sys.argv[1])
    os.chdir(scratch)
    cases = json.load(sys.stdin)
    for args in cases:
        before = snapshot(scratch)
        t0 = time.perf_counter()
        env = {"PALPATE_DB": str(scratch / "default.db")}
        try:
            r = CliRunner().invoke(cli, args, env=env, catch_exceptions=True)
            exc = r.exception
            escaped = exc is not None and not isinstance(exc, SystemExit)
            tb = "".join(traceback.format_exception(exc)) if escaped and exc is not None else ""
            report = {"args": args, "exit": r.exit_code, "stdout": r.stdout[-2000:], "stderr": r.stderr[-2000:],
                      "escaped": escaped, "traceback": tb[-3000:]}
        except BaseException as exc:  # noqa: BLE001 - reported, the test fails on it
            report = {"args": args, "exit": None, "stdout": "", "stderr": "", "escaped": True,
                      "traceback": "".join(traceback.format_exception(exc))[-3000:]}
        report["seconds"] = time.perf_counter() - t0
        after = snapshot(scratch)
        report["changed"] = sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))
        report["maxrss"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
        sys.stdout.write("FUZZ " + json.dumps(report) + "\n")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
