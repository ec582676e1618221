"""Snapshots of the log: the same posterior as the replay, cheap when nothing changed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from palpate.live.control import (
    AnyStop,
    FileStopRequest,
    StopRequest,
    clear_stop_file,
    stop_file,
    write_stop_file,
)
from palpate.live.state import SnapshotSource
from palpate.runs.runner import execute, replay
from palpate.runs.store import SessionStore
from tests.live.harness import new_run, small_spec


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    db = tmp_path_factory.mktemp("live") / "log.db"
    sid = new_run(db, small_spec(iterations=3))
    with SessionStore(db) as store:
        execute(store, sid)
    return db, sid


def test_snapshot_matches_the_replay(finished: tuple[Path, str]) -> None:
    db, sid = finished
    src = SnapshotSource(db, sid)
    try:
        snap = src.snapshot()
    finally:
        src.close()
    json.dumps(snap, allow_nan=False)
    with SessionStore.open_readonly(db) as store:
        sess = replay(store, sid)
        n = store.info(sid).n_measurements
    m = snap["model"]
    assert snap["n"] == n and len(snap["samples"]["u"]) == n
    assert snap["status"] == "complete" and snap["robot"]["state"] == "DONE"
    assert m["iteration"] == sess.iteration and m["n"] == sess.n_measurements
    mu = np.asarray(sess.mean_for_level()).reshape(sess.workspace.ny, sess.workspace.nx)
    np.testing.assert_allclose(m["mean"], mu, atol=1e-5)
    assert m["area_mm2"] == pytest.approx(sess.region().area * 1e6)
    assert m["boundary"] and snap["truth"]
    assert len(snap["history"]) == sess.iteration
    assert snap["plan"] is None  # the session is done


def test_snapshot_is_cached_while_the_log_is_unchanged(finished: tuple[Path, str]) -> None:
    db, sid = finished
    src = SnapshotSource(db, sid)
    try:
        a = src.snapshot()
        assert src.snapshot() is a
    finally:
        src.close()


def test_stop_requests(tmp_path: Path) -> None:
    req = StopRequest()
    assert req() is None and not req.is_set
    req.request("first")
    req.request("second")
    assert req() == "first" and req.is_set
    db = tmp_path / "log.db"
    f = FileStopRequest(db, "abc", period=0.0)
    assert f() is None
    write_stop_file(db, "abc", "from elsewhere")
    assert stop_file(db, "abc").exists()
    assert f() == "from elsewhere"
    clear_stop_file(db, "abc")
    assert not stop_file(db, "abc").exists()
    assert f() == "from elsewhere"  # once seen, a stop stands
    assert AnyStop(StopRequest(), f)() == "from elsewhere"
    assert AnyStop(StopRequest())() is None



def test_a_growing_log_reads_only_its_new_rows_and_gives_the_full_snapshot(finished: tuple[Path, str], tmp_path: Path) -> None:
    """A source kept while a log grows (reading only the rows it has not read) and a fresh
    source give the same samples and position at every look; ``data_version`` tells
    every commit."""
    db, sid = finished
    with SessionStore.open_readonly(db) as store:
        info, rows = store.info(sid), store.rows(sid)[:25]
    grown = tmp_path / "grown.db"
    with SessionStore(grown) as store:
        gid = store.create_session(info.kind, info.spec)
    live = SnapshotSource(grown, gid)
    versions, looks = [live.data_version()], []
    try:
        with SessionStore(grown) as store, store.lock(gid):
            for r in rows:
                store.append(gid, r)
                versions.append(live.data_version())
                if r.seq % 6 and r is not rows[-1]:
                    continue
                fresh = SnapshotSource(grown, gid)
                try:
                    a, b = live.snapshot(model=False), fresh.snapshot(model=False)
                finally:
                    fresh.close()
                assert a["n"] == b["n"] == r.seq + 1
                assert a["samples"] == b["samples"] and a["position"] == b["position"]
                looks.append(a["n"])
        assert len(looks) >= 3 and looks[-1] == len(rows), looks
        assert len(set(versions)) == len(versions), "a commit that data_version did not show"
        with SessionStore.open_readonly(grown) as store:
            assert [r.seq for r in store.rows(gid, start=3)] == list(range(3, len(rows)))
    finally:
        live.close()
