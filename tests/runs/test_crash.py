"""kill -9 of a running session at random moments (requirement L1, L2).

A child process runs ``palpate session run|resume --ack`` and prints ``ack SEQ`` after
each commit; the parent SIGKILLs it after a random number of acknowledgements or at a
random instant (during imports, registration, replay, GP updates or commits), checks the
log, and resumes. The long run (marker ``long``) makes ``--kill9-trials N`` (or
$PALPATE_KILL9_TRIALS) kills, 200 by default; the default suite makes 20. The resumed
sessions must end exactly as an uninterrupted run with the same seed. Every check is
also recorded for the reliability summary (durability figures).
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from palpate.runs.runner import replay
from palpate.runs.store import SessionStore

REPO = Path(__file__).resolve().parents[2]
SPEC = [
    "--grid", "30", "--width-mm", "20", "--height-mm", "20", "--area-cm2", "0.5",
    "--n-initial", "9", "--iterations", "6", "--batch-size", "4", "--seed", "3",
]  # fmt: skip
SEED = 20260  # the kill schedule's seed
COMMIT_BATCH = 1  # samples per commit in palpate.runs.runner.execute (one commit per sample)


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO / "src"), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "palpate.cli.session", *args]


def _comparable(store: SessionStore, sid: str) -> list[tuple]:  # type: ignore[type-arg]
    return [tuple(v for k, v in zip(r.__dataclass_fields__, r.as_tuple(), strict=False) if k != "t") for r in store.rows(sid)]


def _run_until_killed(cmd: list[str], rng: np.random.Generator) -> tuple[int | None, list[int]]:
    """Start ``cmd``; kill it after a random number of acks or a random delay.
    Returns (exit code if it finished by itself else None, acked seqs)."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=_env())
    assert p.stdout is not None
    by_time = rng.random() < 0.35
    deadline = time.monotonic() + (rng.uniform(0.05, 2.0) if by_time else 60.0)
    want = int(rng.integers(1, 45))
    acked: list[int] = []
    buf = b""
    fd = p.stdout.fileno()
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or (not by_time and len(acked) >= want):
            p.send_signal(signal.SIGKILL)
            p.wait()
            # Drain what the child wrote before dying: those acks count too.
            rest = p.stdout.read() or b""
            buf += rest
            acked += [int(x.split()[1]) for x in buf.split(b"\n") if x.startswith(b"ack ")]
            p.stderr.close()  # type: ignore[union-attr]
            p.stdout.close()
            return None, acked
        r, _, _ = select.select([fd], [], [], min(left, 0.5))
        if r:
            chunk = os.read(fd, 65536)
            if not chunk:  # the child exited by itself
                code = p.wait()
                acked += [int(x.split()[1]) for x in buf.split(b"\n") if x.startswith(b"ack ")]
                err = p.stderr.read().decode()  # type: ignore[union-attr]
                p.stderr.close()  # type: ignore[union-attr]
                p.stdout.close()
                assert code == 0, err
                return code, acked
            buf += chunk
            *lines, buf = buf.split(b"\n")
            acked += [int(x.split()[1]) for x in lines if x.startswith(b"ack ")]


#: Kills of the fast variant in the default suite (the long run makes ``--kill9-trials``).
FAST_KILLS = 10


@pytest.mark.long
@pytest.mark.hazard("L1", "L2")
@pytest.mark.timeout(900)
def test_kill9_at_random_moments_loses_nothing_and_resume_matches_an_uninterrupted_run(tmp_path: Path, reliability, pytestconfig) -> None:  # type: ignore[no-untyped-def]
    """The full campaign: ``--kill9-trials`` kills (200 by default)."""
    _kill9_campaign(tmp_path, reliability, pytestconfig.getoption("kill9_trials"), seed=SEED)


@pytest.mark.slow
@pytest.mark.hazard("L1", "L2")
@pytest.mark.timeout(300)
@pytest.mark.long
def test_kill9_fast_variant_loses_nothing_and_resume_matches_an_uninterrupted_run(tmp_path: Path, reliability) -> None:  # type: ignore[no-untyped-def]
    """The same checks over :data:`FAST_KILLS` kills, in the default suite. It records the
    number of kills it made, so the summary shows the 200-trial aim as not reached unless
    the long run ran too."""
    _kill9_campaign(tmp_path, reliability, FAST_KILLS, seed=SEED + 1)


def _kill9_campaign(tmp_path: Path, reliability, KILLS: int, *, seed: int) -> None:  # type: ignore[no-untyped-def]
    """Kill ``KILLS`` times (schedule drawn from ``seed``), resuming each victim, and check
    every committed row and every resumed session against an uninterrupted run."""
    ref_db = tmp_path / "ref.db"
    out = subprocess.run(_cli("run", "--db", str(ref_db), "--id", "ref", *SPEC), env=_env(), capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    with SessionStore(ref_db) as ref_store:
        reference = _comparable(ref_store, "ref")
        ref_mean = replay(ref_store, "ref").gp.grid_mean.copy()
    assert len(reference) > 100

    db = tmp_path / "crash.db"
    rng = np.random.default_rng(seed)
    kills = 0
    mid = 0  # kills that landed after the child had committed something
    finished: list[str] = []
    interrupted: set[str] = set()  # sessions killed after they were created
    victim = 0
    # Go on until KILLS kills, and then until the session killed last is resumed to its end.
    while kills < KILLS or not finished or f"victim{victim}" in interrupted:
        sid = f"victim{victim}"
        with SessionStore(db) as s:
            status = {i.id: i.status for i in s.sessions()}
            stored_before = s.info(sid).n_measurements if sid in status else 0
        exists = sid in status
        if status.get(sid) == "complete":  # killed after its final commit
            finished.append(sid)
            victim += 1
            continue
        cmd = _cli("resume", sid, "--db", str(db), "--ack") if exists else _cli("run", "--db", str(db), "--id", sid, "--ack", *SPEC)
        if kills >= KILLS:  # enough kills: let this one finish
            code, acked = _run_until_killed(cmd, _NoKill())  # type: ignore[arg-type]
        else:
            code, acked = _run_until_killed(cmd, rng)
        with SessionStore(db) as s:
            integrity = s.integrity_check()
            rows = s.rows(sid) if sid in {i.id for i in s.sessions()} else []
            _record_trial(reliability, integrity, rows, acked, stored_before, killed=code is None, seed=seed)
            if code is None and rows:
                interrupted.add(sid)
            assert integrity == "ok"
            if sid in {i.id for i in s.sessions()}:
                seqs = [r.seq for r in s.rows(sid)]
                assert seqs == list(range(len(seqs))), "stored seqs must be contiguous, each exactly once"
                assert set(acked) <= set(seqs), f"acknowledged but lost: {sorted(set(acked) - set(seqs))[:5]}"
                # Every committed row is identical to the uninterrupted run's row.
                assert _comparable(s, sid) == reference[: len(seqs)]
            else:
                assert not acked
        if code is None:
            kills += 1
            mid += bool(acked)
        else:
            finished.append(sid)
            victim += 1
    assert kills >= KILLS
    assert mid >= KILLS // 2, f"only {mid} of {kills} kills landed mid-session"
    print(f"kill -9: {kills} kills ({mid} mid-session), {len(finished)} sessions resumed to completion")
    reliability.record("durability", "kill9_trials", kills, seed=seed)
    with SessionStore(db) as s:
        done = {sid: s.info(sid).status == "complete" for sid in finished}
        equal = {sid: _comparable(s, sid) == reference and np.array_equal(replay(s, sid).gp.grid_mean, ref_mean) for sid in finished}
        resumed = sorted(interrupted & set(finished))
        reliability.record("durability", "resumes", sum(done[sid] for sid in resumed), of=len(interrupted), seed=seed)
        reliability.record("durability", "resumes_equal", sum(equal[sid] for sid in resumed), of=len(resumed), seed=seed)
        assert interrupted <= set(finished)  # every interrupted session was resumed to its end
        for sid in finished:
            assert done[sid]
            assert equal[sid]


def _record_trial(reliability, integrity: str, rows: list, acked: list[int], stored_before: int, *, killed: bool, seed: int = SEED) -> None:  # type: ignore[no-untyped-def,type-arg]
    """The durability figures of one attempt, from the reopened log: integrity, acknowledged
    rows lost, duplicates and, after a kill, the committed but unacknowledged tail (the
    runner commits every sample, so its bound is COMMIT_BATCH = 1 sample)."""
    seqs = [r.seq for r in rows]
    reliability.record("durability", "integrity_failures", int(integrity != "ok"), of=1, seed=seed)
    reliability.record("durability", "acked_lost", len(set(acked) - set(seqs)), of=len(acked), seed=seed)
    reliability.record("durability", "duplicates_after_resume", len(seqs) - len(set(seqs)), of=len(seqs), seed=seed)
    if killed:
        last = max(acked) + 1 if acked else stored_before  # rows the parent knows are committed
        tail = max(0, len(seqs) - last)
        reliability.record("durability", "unacked_tail", tail, limit=COMMIT_BATCH, seed=seed)
        span = rows[-1].t - (rows[last - 1].t if last > 0 else rows[0].t) if tail else 0.0
        reliability.record("durability", "unacked_tail_time", span, seed=seed)


class _NoKill:
    """An rng stand-in that never kills: time mode with a far deadline."""

    def random(self) -> float:
        return 0.0

    def uniform(self, a: float, b: float) -> float:
        return 300.0

    def integers(self, a: int, b: int) -> int:
        return 10**9
