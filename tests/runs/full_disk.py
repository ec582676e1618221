"""The driver of the real full-disk tests (run inside ``unshare -rm``, as root of a user
and mount namespace, by tests/runs/test_full_disk.py).

``python full_disk.py MODE WORKDIR SIZE [ARGS...]`` mounts a tmpfs of SIZE on
WORKDIR/mnt, puts a session log on it, fills the file system while the log is written,
frees the space, and reopens the log in new processes; it prints one JSON object with what
happened (acknowledged seqs, exit codes, messages) and copies the final log to
WORKDIR/final.db for the test to compare. Modes:

* ``store``: a writer process appends rows (no automatic checkpoints, so the WAL holds
  them all), the disk is filled, the writer closes (its checkpoint is cut short by
  ENOSPC), then a new process reopens the log and appends the rest;
* ``cli``: ``palpate session run --ack`` in a child, the disk filled after some
  acknowledgements, then ``session list`` and ``session resume`` in new processes.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

CHILD_ROWS = """
import json, sys
from palpate.errors import StoreError
from palpate.runs.store import SessionStore
sys.path.insert(0, sys.argv[4])
from full_disk import make_row
db, start, stop = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
acked, errors = [], []
s = SessionStore(db)
if "fd" not in [i.id for i in s.sessions()]:
    s.create_session("raster", {"full": "disk"}, session_id="fd")
if sys.argv[6] == "no-checkpoints":
    s.db.execute("PRAGMA wal_autocheckpoint=0")
s.acquire("fd")
for seq in range(start, stop):
    if seq == int(sys.argv[5]):
        print("FILL", flush=True)
        sys.stdin.readline()
    try:
        s.append("fd", make_row(seq))
        acked.append(seq)
    except StoreError as exc:
        errors.append(str(exc))
        break
close_error = ""
try:
    s.close()
except Exception as exc:
    close_error = f"{type(exc).__name__}: {exc}"
print(json.dumps({"acked": acked, "errors": errors[:1], "close_error": close_error}), flush=True)
"""


def make_row(seq: int):  # type: ignore[no-untyped-def]
    """The deterministic row ``seq`` of the store-mode session (metres, seconds)."""
    from palpate.runs.store import MeasurementRow

    return MeasurementRow(seq, 0.01 * seq, 0.1, 0.2, -0.1, 1e-5 * seq, 2e-3, 3e-3, 0.5 + 1e-4 * (seq % 97), None, 1e-4,
                          1e-5 * seq, 2e-3, seq // 50, seq // 10, seq % 10, seq % 13 != 0)


def fill(mnt: Path) -> int:
    """Write a filler file until the file system is full; returns its size (bytes)."""
    n = 0
    with open(mnt / "filler", "wb", buffering=0) as f:
        for chunk in (1 << 16, 1 << 12, 1 << 9, 1):
            try:
                while True:
                    n += f.write(b"\0" * chunk)
            except OSError:
                continue
    return n


def _py() -> list[str]:
    return [sys.executable]


def store_mode(mnt: Path, work: Path, total: int, fill_at: int) -> dict:  # type: ignore[type-arg]
    db = str(mnt / "l.db")
    here = str(Path(__file__).parent)
    p = subprocess.Popen([*_py(), "-c", CHILD_ROWS, db, "0", str(total), here, str(fill_at), "no-checkpoints"],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdin is not None
    line = p.stdout.readline()
    filled = 0
    if line.strip() == "FILL":
        filled = fill(mnt)
        p.stdin.write("\n")
        p.stdin.flush()
        line = p.stdout.readline()
    p.wait()
    if p.returncode != 0:
        return {"error": f"writer exited {p.returncode}: {p.stderr.read()[-3000:]}"}  # type: ignore[union-attr]
    first = json.loads(line)
    files_full = {f.name: f.stat().st_size for f in mnt.iterdir()}
    (mnt / "filler").unlink()
    for f in mnt.iterdir():  # the log as the full disk left it
        if f.name.startswith("l.db"):
            shutil.copy(f, work / f.name.replace("l.db", "full.db"))
    start = max(first["acked"], default=-1) + 1
    # The writer may have committed one row it could not acknowledge (journal write
    # failed): the reopening writer finds it, identical, and goes on.
    q = subprocess.run([*_py(), "-c", CHILD_ROWS, db, str(start), str(total), here, "-1", "checkpoints"],
                       capture_output=True, text=True)
    second = json.loads(q.stdout.strip().splitlines()[-1]) if q.returncode == 0 else {"stderr": q.stderr[-2000:]}
    for f in mnt.iterdir():
        if f.name.startswith("l.db"):
            shutil.copy(f, work / f.name.replace("l.db", "final.db"))
    return {"first": first, "second": second, "filled": filled, "files_when_full": files_full, "rc2": q.returncode}


def cli_mode(mnt: Path, work: Path, fill_after: int, spec: list[str]) -> dict:  # type: ignore[type-arg]
    db = str(mnt / "l.db")
    cli = [*_py(), "-m", "palpate.cli.session"]
    p = subprocess.Popen([*cli, "run", "--db", db, "--id", "fd", "--ack", *spec], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stderr is not None
    acked: list[int] = []
    filled = 0
    for line in p.stdout:
        if line.startswith("ack "):
            acked.append(int(line.split()[1]))
            if len(acked) == fill_after:
                filled = fill(mnt)
    rc = p.wait()
    err = p.stderr.read()
    files_full = {f.name: f.stat().st_size for f in mnt.iterdir()}
    (mnt / "filler").unlink()
    ls = subprocess.run([*cli, "list", "--db", db, "--json"], capture_output=True, text=True)
    res = subprocess.run([*cli, "resume", "fd", "--db", db, "--ack"], capture_output=True, text=True)
    acked2 = [int(x.split()[1]) for x in res.stdout.splitlines() if x.startswith("ack ")]
    for f in mnt.iterdir():
        if f.name.startswith("l.db"):
            shutil.copy(f, work / f.name.replace("l.db", "final.db"))
    return {"acked": acked, "rc": rc, "stderr": err[-3000:], "filled": filled, "files_when_full": files_full,
            "list_rc": ls.returncode, "list": ls.stdout, "list_err": ls.stderr[-2000:],
            "resume_rc": res.returncode, "resume_err": res.stderr[-3000:], "resume_out": res.stdout[-500:], "acked2": acked2}


def main() -> None:
    mode, work, size = sys.argv[1], Path(sys.argv[2]), sys.argv[3]
    mnt = work / "mnt"
    mnt.mkdir(exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], check=True)
    try:
        if mode == "store":
            out = store_mode(mnt, work, int(sys.argv[4]), int(sys.argv[5]))
        else:
            out = cli_mode(mnt, work, int(sys.argv[4]), sys.argv[5:])
    finally:
        os.chdir(work)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
