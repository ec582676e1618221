"""Progress on a terminal, nothing on a pipe or with ``--json``: the real command in its own
process, its standard error on a pseudo-terminal (python's ``pty``) or on a pipe."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from palpate.cli.progress import Tracker, progress_shown, tracked

REPO = Path(__file__).resolve().parents[2]
TINY = ["--grid", "20", "--width-mm", "20", "--height-mm", "20", "--area-cm2", "0.8", "--n-initial", "4",
        "--iterations", "1", "--batch-size", "3"]


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OPENBLAS_NUM_THREADS": "1", "COLUMNS": "100"}
    env.pop("PALPATE_PROGRESS", None)
    return env


def _run_on_pty(args: list[str], timeout: float = 120) -> tuple[int, str, str]:
    """Run ``palpate ARGS`` with stderr on a pty (stdout a pipe); (status, stdout, what the pty got)."""
    master, slave = pty.openpty()
    p = subprocess.Popen([sys.executable, "-m", "palpate", *args], stdout=subprocess.PIPE, stderr=slave,
                         stdin=subprocess.DEVNULL, env=_env())
    os.close(slave)
    got = bytearray()
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r, _, _ = select.select([master], [], [], 0.1)
        if r:
            try:
                chunk = os.read(master, 65536)
            except OSError:  # EIO: the child closed its end
                break
            if not chunk:
                break
            got += chunk
        elif p.poll() is not None:
            break
    out = p.communicate(timeout=30)[0].decode()
    os.close(master)
    return p.returncode, out, got.decode(errors="replace")


@pytest.mark.long  # two runs of the command in processes of their own
def test_session_run_shows_progress_on_a_terminal_and_nothing_on_a_pipe(tmp_path: Path) -> None:
    rc, out, tty = _run_on_pty(["session", "run", "--db", str(tmp_path / "a.db"), "--id", "a", *TINY])
    assert rc == 0, tty
    assert "session a" in tty and "samples" in tty and "\x1b[" in tty  # the bar, drawn with terminal codes
    assert "\x1b[" not in out and "samples" not in out  # stdout (a pipe) has the summary only
    piped = subprocess.run([sys.executable, "-m", "palpate", "session", "run", "--db", str(tmp_path / "b.db"), "--id", "a", *TINY],
                           capture_output=True, text=True, env=_env(), timeout=120)
    assert piped.returncode == 0, piped.stderr
    assert piped.stdout == out  # the same summary, nothing extra
    assert piped.stderr == ""  # no bar, and the simulated arm prints no motion plan


def test_tracked_draws_nothing_with_json_or_on_a_pipe(capfd: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("PALPATE_PROGRESS", raising=False)
    assert not progress_shown(quiet=False)  # pytest's captured stderr is no terminal
    with tracked("work", 3) as bar:
        for _ in range(3):
            bar.advance()
    monkeypatch.setenv("PALPATE_PROGRESS", "1")
    assert progress_shown() and not progress_shown(quiet=True)
    with tracked("work", 3, quiet=True) as bar:  # --json
        bar.done(0, None)
    assert bar.completed == 1
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    with tracked("forced", 2) as bar:
        bar.advance(2)
    out, err = capfd.readouterr()
    assert out == "" and "forced" in err and "2/2" in err


def test_tracker_counts_without_a_bar() -> None:
    t = Tracker()
    t.advance(2)
    t.done(5, object())
    t.update(completed=10, total=20, description="x")
    assert t.completed == 10
