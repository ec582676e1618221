"""Outputs never destroy inputs (requirement L5): atomic writes, the log's files refused as
targets, missing directories refused, session ids validated and file names sanitized."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.errors import ConfigError, StoreError
from palpate.runs.outputs import (
    atomic_output,
    check_output_path,
    check_session_id,
    log_files,
    output_name,
)
from palpate.runs.store import MeasurementRow, SessionStore


def row(seq: int) -> MeasurementRow:
    return MeasurementRow(seq, 0.01 * seq, 0.1, 0.2, -0.1, 1e-4 * seq, 2e-3, 3e-3, 0.5, None, 1e-4, 1e-4 * seq, 2e-3, 0, 0, -1, True)


@pytest.fixture
def log(tmp_path: Path) -> Path:
    path = tmp_path / "log.db"
    with SessionStore(path) as s:
        s.create_session("raster", {}, session_id="s0")
        s.acquire("s0")
        s.append_many("s0", [row(i) for i in range(25)])
    return path


def _files(d: Path) -> dict[str, bytes]:
    out = {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file() and not p.name.endswith("-shm")}
    return {k: v for k, v in out.items() if v or not k.endswith("-wal")}


def test_atomic_output_keeps_the_old_file_on_error_and_leaves_no_temporary(tmp_path: Path) -> None:
    out = tmp_path / "result.csv"
    out.write_text("old\n")
    os.chmod(out, 0o640)
    with pytest.raises(RuntimeError), atomic_output(out) as tmp:
        tmp.write_text("half of the new")
        raise RuntimeError("the disk filled")
    assert out.read_text() == "old\n" and sorted(p.name for p in tmp_path.iterdir()) == ["result.csv"]
    with atomic_output(out) as tmp:
        assert tmp.parent == out.parent and tmp.suffix == ".csv" and not out.read_text().startswith("new")
        tmp.write_text("new\n")
    assert out.read_text() == "new\n" and stat.S_IMODE(out.stat().st_mode) == 0o640  # the replaced file's mode
    fresh = tmp_path / "fresh.png"
    with atomic_output(fresh) as tmp:
        tmp.write_bytes(b"x")
    assert stat.S_IMODE(fresh.stat().st_mode) & 0o044 == 0o044 & ~_umask()  # not the temporary's 0600


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_a_missing_directory_is_an_error_and_is_not_created(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        check_output_path(tmp_path / "nope" / "x.csv")
    with pytest.raises(ConfigError, match="is a directory"):
        check_output_path(tmp_path)
    assert not (tmp_path / "nope").exists()


@pytest.mark.hazard("L5", "C3")
@pytest.mark.parametrize("target", ["log", "wal", "acks", "stop-file", "symlink", "hardlink", "other-db", "relative"])
def test_export_onto_the_log_or_any_of_its_files_is_refused(tmp_path: Path, log: Path, target: str, reliability, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    with SessionStore(log) as s:  # an open writer: its -wal and -shm exist
        s.acquire("s0")
        before = _files(tmp_path)
        if target == "log":
            out = log
        elif target == "wal":
            out = Path(str(log) + "-wal")
        elif target == "acks":
            out = Path(str(log) + "-acks")
        elif target == "stop-file":  # the live view's stop request, beside the log
            out = Path(str(log) + ".s0.stop")
            out.write_text("operator\n")
        elif target == "symlink":
            out = tmp_path / "link.csv"
            out.symlink_to(log)
        elif target == "hardlink":
            out = tmp_path / "hard.csv"
            os.link(log, out)
        elif target == "other-db":
            out = tmp_path / "other.db"
            SessionStore(out).close()
        else:
            monkeypatch.chdir(tmp_path)
            out = Path("log.db")
        before = _files(tmp_path)
        for fmt in ("csv", "parquet"):
            r = CliRunner().invoke(session_group, ["export", "s0", "--db", str(log), "--format", fmt, "-o", str(out)])
            assert r.exit_code == 2, r.output
            assert len(r.stderr.strip().splitlines()) == 1 and "refusing" in r.stderr
        with pytest.raises(ConfigError, match="refusing"):
            s.export_csv("s0", out)
        destroyed = int(_files(tmp_path) != before)
    reliability.record("log_integrity", "inputs_destroyed", destroyed, of=1, cls=target)
    assert not destroyed
    with SessionStore.open_readonly(log) as s:
        assert len(s.rows("s0")) == 25 and not s.tampered


def test_export_of_an_unknown_session_or_into_a_missing_directory_is_an_error(tmp_path: Path, log: Path) -> None:
    r = CliRunner().invoke(session_group, ["export", "nope", "--db", str(log), "-o", str(tmp_path / "n.csv")])
    assert r.exit_code == 2 and "no session 'nope'" in r.stderr and not (tmp_path / "n.csv").exists()
    r = CliRunner().invoke(session_group, ["export", "s0", "--db", str(log), "-o", str(tmp_path / "missing" / "n.csv")])
    assert r.exit_code == 2 and "does not exist" in r.stderr and not (tmp_path / "missing").exists()
    r = CliRunner().invoke(session_group, ["show", "s0", "--db", str(log), "-o", str(tmp_path / "missing" / "n.png")])
    assert r.exit_code == 2 and "does not exist" in r.stderr and not (tmp_path / "missing").exists()


def test_a_failed_export_leaves_an_older_export_as_it_was(tmp_path: Path, log: Path) -> None:
    out = tmp_path / "s0.csv"
    with SessionStore.open_readonly(log) as s:
        assert s.export_csv("s0", out) == 25
        old = out.read_bytes()
        with pytest.raises(StoreError, match="no session"):
            s.export_csv("gone", out)
        pytest.importorskip("pyarrow")
        pq = tmp_path / "s0.parquet"
        s.export_parquet("s0", pq)
        old_pq = pq.read_bytes()
        with pytest.raises(StoreError):
            s.export_parquet("gone", pq)
        assert pq.read_bytes() == old_pq
    assert out.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temporaries left


@pytest.mark.hazard("L5", "C1")
@pytest.mark.parametrize("bad", ["../x", "a/b", "/etc/passwd", "..", ".hidden", "-rf", "", "a" * 65, "a\nb", "é"])
def test_session_ids_are_validated_before_any_session_exists(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigError, match="invalid session id"):
        check_session_id(bad)
    with SessionStore(tmp_path / "log.db") as s:
        with pytest.raises(ConfigError, match="invalid session id"):
            s.create_session("raster", {}, session_id=bad)
        assert s.sessions() == []
    r = CliRunner().invoke(session_group, ["run", "--db", str(tmp_path / "log.db"), "--id", bad, "--grid", "10", "--iterations", "1"])
    assert r.exit_code == 2 and "invalid session id" in r.stderr
    with SessionStore.open_readonly(tmp_path / "log.db") as s:
        assert s.sessions() == []


@pytest.mark.parametrize("crafted", ["../../evil", "/abs/path", "..", "a/../../b", "x\\..\\y"])
def test_file_names_derived_from_ids_stay_in_the_chosen_directory(crafted: str) -> None:
    name = output_name(crafted, ".png")
    assert name.parent == Path(".") and len(name.parts) == 1 and not name.name.startswith(".")
    assert name.suffix == ".png"


def test_log_files_names_every_companion(tmp_path: Path) -> None:
    names = [p.name for p in log_files(tmp_path / "a.db")]
    assert names == ["a.db", "a.db-wal", "a.db-shm", "a.db-journal", "a.db-acks"]


FULL_EXPORT = """
set -e
mount -t tmpfs -o size=$2 tmpfs "$1/m"
cd "$1"
"$PY" - <<'END'
import json
from palpate.errors import PalpateError
from palpate.runs.store import SessionStore
out = {}
with SessionStore.open_readonly("log.db") as s:
    for fmt in ("csv", "parquet"):
        target = f"m/old.{fmt}"
        with open(target, "wb") as f:
            f.write(b"an older export\\n")
        try:
            (s.export_csv if fmt == "csv" else s.export_parquet)("big", target)
            err = ""
        except (OSError, PalpateError) as exc:
            err = f"{type(exc).__name__}: {exc}"
        import os
        out[fmt] = {"err": err, "old": open(target, "rb").read().decode(), "files": sorted(os.listdir("m"))}
print(json.dumps(out))
END
"""


@pytest.mark.long
@pytest.mark.hazard("L3", "L5")
@pytest.mark.timeout(120)
def test_an_export_onto_a_full_file_system_leaves_the_older_export_as_it_was(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """A real ENOSPC: the export's directory is a 64 kB tmpfs (in a user and mount
    namespace), too small for the session; the export fails and the older file is intact."""
    import json
    import shutil
    import subprocess
    import sys

    if shutil.which("unshare") is None:
        pytest.skip("no unshare(1) (util-linux): cannot mount a small file system")
    (tmp_path / "m").mkdir()
    probe = subprocess.run(["unshare", "-rm", "mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(tmp_path / "m")], capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"mounting a tmpfs in a user+mount namespace is not allowed here: {probe.stderr.strip()[:200]}")
    with SessionStore(tmp_path / "log.db") as s:
        s.create_session("raster", {}, session_id="big")
        s.acquire("big")
        s.append_many("big", [row(i) for i in range(4000)])  # about 500 kB of CSV
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2] / "src"), "PY": sys.executable}
    p = subprocess.run(["unshare", "-rm", "sh", "-c", FULL_EXPORT, "sh", str(tmp_path), "64k"], env=env, capture_output=True, text=True, timeout=110)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    destroyed = 0
    for fmt in ("csv", "parquet"):
        g = got[fmt]
        if fmt == "parquet" and "pyarrow" in g["err"]:
            continue
        assert "No space left" in g["err"] or "full" in g["err"].lower() or "space" in g["err"].lower(), g
        temporaries = [f for f in g["files"] if f.startswith(".")]
        destroyed += g["old"] != "an older export\n" or bool(temporaries)
    reliability.record("log_integrity", "inputs_destroyed", destroyed, of=2, cls="full disk")
    assert destroyed == 0
