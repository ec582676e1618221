"""The live server: loopback only, the token on every request, the stop endpoint."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from palpate.errors import ConfigError
from palpate.runs.store import SessionStore
from tests.live.harness import new_run, small_spec

pytest.importorskip("fastapi", reason="the live view needs the [live] extra (fastapi)")
pytest.importorskip("uvicorn", reason="the live view needs the [live] extra (uvicorn)")
pytest.importorskip("plotly", reason="the live view needs the [live] extra (plotly)")

from palpate.live.server import LiveServer  # noqa: E402


def _status(url: str, *, data: bytes | None = None, headers: dict[str, str] | None = None) -> int:
    req = urllib.request.Request(url, data=data, method="POST" if data is not None else "GET", headers=headers or {})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


@pytest.fixture()
def logged(tmp_path: Path) -> tuple[Path, str]:
    db = tmp_path / "log.db"
    sid = new_run(db, small_spec(iterations=1))
    return db, sid


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::", "example.org", "localhost.evil"])
def test_refuses_a_host_other_than_loopback(logged: tuple[Path, str], host: str) -> None:
    db, sid = logged
    with pytest.raises(ConfigError, match="loopback only"):
        LiveServer(db, sid, host=host)


def test_every_request_needs_the_token(logged: tuple[Path, str]) -> None:
    db, sid = logged
    stops: list[str] = []
    with LiveServer(db, sid, stop=stops.append) as srv:
        assert srv.url.startswith("http://127.0.0.1:") and "?token=" in srv.url
        base = srv.url.split("?")[0]
        for path in ("", "snapshot", "events", "plotly.min.js", "stop", "nothing-here"):
            assert _status(base + path) == 403, path
            assert _status(base + path + "?token=wrong") == 403, path
            assert _status(base + path + "?token=" + srv.token[:-1]) == 403, path
            assert _status(base + path, headers={"X-Palpate-Token": "wrong"}) == 403, path
        assert _status(base + "stop", data=b"{}") == 403
        assert _status(base + "stop?token=nope", data=b"{}") == 403
        assert stops == []
        tok = "?token=" + srv.token
        assert _status(base + tok) == 200
        assert _status(base + "plotly.min.js" + tok) == 200
        assert _status(base + "snapshot", headers={"X-Palpate-Token": srv.token}) == 200
        # The stop: accepted, idempotent, the reason passed on.
        assert _status(base + "stop" + tok, data=json.dumps({"reason": "seen bleeding"}).encode(), headers={"Content-Type": "application/json"}) == 200
        assert _status(base + "stop" + tok, data=b"not json") == 200
        assert stops == ["seen bleeding", "operator stop from the live view"]


def test_stop_without_a_controller_is_refused(logged: tuple[Path, str]) -> None:
    db, sid = logged
    with LiveServer(db, sid) as srv:
        base, tok = srv.url.split("?")[0], "?token=" + srv.token
        assert _status(base + "stop" + tok, data=b"{}") == 409
        with urllib.request.urlopen(base + tok, timeout=10) as r:
            assert "const STOPPABLE = false;" in r.read().decode()


def test_events_stream_a_snapshot_of_the_log(logged: tuple[Path, str]) -> None:
    db, sid = logged
    with LiveServer(db, sid) as srv:
        base, tok = srv.url.split("?")[0], "?token=" + srv.token
        got: dict[str, dict[str, object]] = {}
        with urllib.request.urlopen(base + "events" + tok, timeout=60) as r:
            assert r.headers["Content-Type"].startswith("text/event-stream")
            event = ""
            # The stream opens with the posterior as published so far ("{}" until the
            # model thread has computed it); read on until it arrives.
            while "snapshot" not in got or not got.get("model"):
                line = r.readline().decode()
                if line.startswith("event: "):
                    event = line[7:].strip()
                elif line.startswith("data: "):
                    got[event] = json.loads(line[6:])
    snap, model = got["snapshot"], got["model"]
    assert snap["session"] == sid and snap["n"] == 0 and snap["status"] == "created"
    assert set(model) == {"model", "history", "plan"} and model["plan"]["iteration"] == 0  # type: ignore[index]


def test_plotly_comes_from_the_installed_package(logged: tuple[Path, str]) -> None:
    import plotly

    db, sid = logged
    shipped = (Path(plotly.__file__).parent / "package_data" / "plotly.min.js").read_bytes()
    with LiveServer(db, sid) as srv, urllib.request.urlopen(srv.url.replace("/?", "/plotly.min.js?"), timeout=10) as r:
        assert r.read() == shipped


def test_the_server_never_writes_the_log(logged: tuple[Path, str]) -> None:
    db, sid = logged
    with SessionStore.open_readonly(db) as store:
        before = store.events(sid)
    with LiveServer(db, sid) as srv, urllib.request.urlopen(srv.url.replace("/?", "/snapshot?"), timeout=10) as r:
        assert json.loads(r.read())["session"] == sid
    with SessionStore.open_readonly(db) as store:
        assert store.events(sid) == before
