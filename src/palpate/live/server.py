"""The live page's server: loopback only, every request behind a random token.

:class:`LiveServer` serves ``/`` (the page), ``/layer.js`` (its samples layer, run by
the page in a worker), ``/plotly.min.js`` (the plotly.js the installed ``plotly`` package ships), ``/snapshot`` (the current JSON snapshot),
``/events`` (server-sent events: a snapshot as soon as the log changed, looked at every
``poll`` seconds through SQLite's ``data_version``; a ``model`` event carries the posterior
when it changed) and ``POST /stop`` (the stop button: calls ``stop(reason)``;
409 when the server was given none). Every request without the token printed in
:attr:`LiveServer.url` (query ``token=`` or header ``X-Palpate-Token``) gets 403. It runs
uvicorn in a background thread; needs the ``[live]`` extra (fastapi, uvicorn, plotly).
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import json
import os
import secrets
import threading
import time
from collections.abc import AsyncIterator, Callable
from importlib import resources
from pathlib import Path
from typing import Any

from palpate.errors import ConfigError, PalpateError
from palpate.live.state import SnapshotSource

try:  # the [live] extra; FastAPI resolves the handlers' annotations in this module
    from starlette.requests import Request
except ImportError:  # pragma: no cover - reported by LiveServer.app()
    Request = Any  # type: ignore[misc,assignment]

__all__ = ["LiveServer", "LOOPBACK", "plotly_js_path"]

#: How long ``/snapshot`` waits for the first snapshot of the log, seconds.
SNAPSHOT_WAIT_S = 10.0
#: The largest stop request body read, bytes (a larger one stops the run without its reason).
MAX_STOP_BODY = 4096

#: The only addresses the server binds to.
LOOPBACK = ("127.0.0.1", "::1")


def plotly_js_path() -> Path:
    """``plotly.min.js`` as shipped by the installed ``plotly`` package."""
    try:
        import plotly
    except ImportError as exc:
        raise ConfigError("the live view needs the [live] extra: pip install 'palpate[live]'") from exc
    p = Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"
    if not p.is_file():
        raise ConfigError(f"the installed plotly package has no {p}")
    return p


class _Hub:
    """The latest snapshot, read by the SSE streams, built by two poller threads.

    It is published in two parts, each with its own version: the posterior (``model``,
    ``history``, ``plan``: they change once a batch; rebuilt by a thread at a lower
    scheduling priority, so the live view's heavy work yields to the control loop) and
    the rest (samples, robot and probe state: they change with every sample), so a new
    sample reaches the page while a posterior is still being computed.
    """

    MODEL_KEYS = ("model", "history", "plan")

    def __init__(self, store_path: Path, session_id: str, poll: float) -> None:
        self.light = SnapshotSource(store_path, session_id)
        self.heavy = SnapshotSource(store_path, session_id)
        self.poll = poll
        self.version = 0
        self.text = "{}"
        self.model_version = 0
        self.model_text = "{}"
        self.error = ""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._threads = [
            threading.Thread(target=self._run, args=(self.light, False), name="palpate-live-poll", daemon=True),
            threading.Thread(target=self._run, args=(self.heavy, True), name="palpate-live-model", daemon=True),
        ]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def close(self) -> None:
        self._stop.set()
        for t, src in zip(self._threads, (self.light, self.heavy), strict=True):
            if t.is_alive():
                t.join(timeout=10)
            else:
                src.close()

    def _publish(self, snap: dict[str, Any], *, model: bool) -> None:
        if model:
            text = json.dumps({k: snap.get(k) for k in self.MODEL_KEYS}, allow_nan=False, separators=(",", ":"))
        else:
            text = json.dumps({k: v for k, v in snap.items() if k not in self.MODEL_KEYS}, allow_nan=False, separators=(",", ":"))
        with self._lock:
            if model and text != self.model_text:
                self.model_text = text
                self.model_version += 1
            elif not model and text != self.text:
                self.text = text
                self.version += 1
            else:
                return
            waiters = list(self._waiters)
        for loop, event in waiters:  # wake every stream now (no stream polls the hub)
            with contextlib.suppress(RuntimeError):  # its loop has closed
                loop.call_soon_threadsafe(event.set)

    def subscribe(self, loop: asyncio.AbstractEventLoop, event: asyncio.Event) -> None:
        """Set ``event`` (in ``loop``) each time a new snapshot is published."""
        with self._lock:
            self._waiters.add((loop, event))

    def unsubscribe(self, loop: asyncio.AbstractEventLoop, event: asyncio.Event) -> None:
        with self._lock:
            self._waiters.discard((loop, event))

    def latest(self) -> tuple[int, str, int, str]:
        """(version, snapshot JSON without the posterior, model version, posterior JSON)."""
        with self._lock:
            return self.version, self.text, self.model_version, self.model_text

    def _run(self, source: SnapshotSource, model: bool) -> None:
        if model:
            with contextlib.suppress(AttributeError, OSError):  # Linux: a nicer thread
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), 10)
        key = None
        version = None
        try:
            while not self._stop.is_set():
                try:
                    v = source.data_version()
                    k = key if v == version else source.count()
                    version = v
                    if k != key:
                        self._publish(source.snapshot(model=model), model=model)
                        key = k
                    self.error = ""
                except (PalpateError, OSError, ValueError) as exc:
                    self.error = str(exc)
                self._stop.wait(self.poll)
        finally:
            source.close()


class LiveServer:
    """The live view of session ``session_id`` in the log at ``store_path``.

    ``stop(reason)`` puts the run in its safe stop (None: the button is shown disabled).
    ``host`` must be loopback (``127.0.0.1`` or ``::1``); ``port`` 0 picks a free one.
    ``poll`` seconds between looks at the log (one ``PRAGMA data_version`` while nothing
    changed).
    """

    def __init__(
        self,
        store_path: str | os.PathLike[str],
        session_id: str,
        *,
        stop: Callable[[str], object] | None = None,
        host: str = "127.0.0.1",
        port: int = 0,
        poll: float = 0.02,
    ) -> None:
        if host not in LOOPBACK:
            raise ConfigError(f"the live view is served on loopback only ({' or '.join(LOOPBACK)}); refused host {host!r}")
        if not (isinstance(port, int) and 0 <= port < 65536):
            raise ConfigError(f"port must be an integer in [0, 65535]; got {port!r}")
        if not (0 < poll <= 5):
            raise ConfigError(f"poll must be in (0, 5] s; got {poll!r}")
        self.store_path = Path(store_path)
        self.session_id = session_id
        self.stop = stop
        self.host = host
        self.port = port
        self.token = secrets.token_urlsafe(24)
        self.stop_requests: list[tuple[float, str]] = []
        self._hub = _Hub(self.store_path, session_id, poll)
        self._server: Any = None
        self._thread: threading.Thread | None = None
        self._closing = False

    # --- the app ------------------------------------------------------------------------
    def app(self) -> Any:
        """The ASGI application (FastAPI)."""
        try:
            from fastapi import FastAPI
            from fastapi.responses import (
                FileResponse,
                HTMLResponse,
                JSONResponse,
                PlainTextResponse,
                Response,
                StreamingResponse,
            )
        except ImportError as exc:
            raise ConfigError("the live view needs the [live] extra: pip install 'palpate[live]'") from exc
        page = resources.files("palpate.live").joinpath("page.html").read_text(encoding="utf-8")
        layer = resources.files("palpate.live").joinpath("layer.js").read_text(encoding="utf-8")
        js = plotly_js_path()
        app = FastAPI(docs_url=None, redoc_url=None, openapi_url=None)
        server = self

        @app.middleware("http")
        async def require_token(request: Request, call_next: Callable[[Request], Any]) -> Any:
            given = request.query_params.get("token") or request.headers.get("x-palpate-token") or ""
            if not secrets.compare_digest(given.encode(), server.token.encode()):
                return PlainTextResponse("403: this page needs the token printed with its URL", status_code=403)
            return await call_next(request)

        @app.get("/")
        async def index() -> Any:
            return HTMLResponse(page.replace("__TOKEN__", server.token).replace("__SESSION__", html.escape(server.session_id)).replace("__STOPPABLE__", "true" if server.stop else "false"),
                                headers={"Cache-Control": "no-store"})

        @app.get("/plotly.min.js")
        async def plotly_js() -> Any:
            return FileResponse(js, media_type="application/javascript")

        @app.get("/layer.js")
        async def layer_js() -> Any:
            return Response(layer, media_type="application/javascript", headers={"Cache-Control": "no-store"})

        @app.get("/snapshot")
        async def snapshot() -> Any:
            # The pollers publish their first snapshot just after the start: wait for it.
            end = time.monotonic() + SNAPSHOT_WAIT_S
            v, text, _, model = server._hub.latest()
            while v == 0 and time.monotonic() < end and not server._closing:
                await asyncio.sleep(0.02)
                v, text, _, model = server._hub.latest()
            if v == 0:
                why = server._hub.error or f"no snapshot of the log within {SNAPSHOT_WAIT_S:g} s"
                return JSONResponse({"error": why}, status_code=503)
            return JSONResponse({**json.loads(text), **json.loads(model)})

        @app.get("/events")
        async def events(request: Request) -> Any:
            async def stream() -> AsyncIterator[str]:
                seen = seen_model = -1
                beat = time.monotonic()
                loop, changed = asyncio.get_running_loop(), asyncio.Event()
                server._hub.subscribe(loop, changed)
                try:
                    while not server._closing:
                        changed.clear()  # before reading: a publish after the read wakes the wait
                        v, text, mv, model = server._hub.latest()
                        if mv != seen_model and mv > 0:  # version 0: nothing published yet
                            seen_model = mv
                            yield f"event: model\ndata: {model}\n\n"
                        if v != seen and v > 0:
                            seen = v
                            beat = time.monotonic()
                            yield f"id: {v}\nevent: snapshot\ndata: {text}\n\n"
                        elif time.monotonic() - beat > 10:
                            beat = time.monotonic()
                            yield ": keep-alive\n\n"
                        if await request.is_disconnected():
                            break
                        with contextlib.suppress(asyncio.TimeoutError):
                            await asyncio.wait_for(changed.wait(), timeout=0.5)
                finally:
                    server._hub.unsubscribe(loop, changed)

            return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

        @app.post("/stop")
        async def stop(request: Request) -> Any:
            if server.stop is None:
                return JSONResponse({"ok": False, "error": "this view cannot stop the run"}, status_code=409)
            reason = "operator stop from the live view"
            try:
                size = int(request.headers.get("content-length") or 0)
            except ValueError:
                size = 0
            try:  # the reason is optional: a huge or malformed body still stops the run
                body = await request.json() if 0 < size <= MAX_STOP_BODY else None
                if isinstance(body, dict) and body.get("reason"):
                    reason = str(body["reason"])[:200]
            except (ValueError, UnicodeDecodeError):
                pass
            server.stop_requests.append((time.time(), reason))
            try:
                await asyncio.to_thread(server.stop, reason)
            except (PalpateError, OSError) as exc:
                return JSONResponse({"ok": False, "error": str(exc)}, status_code=409)
            return JSONResponse({"ok": True, "reason": reason})

        return app

    # --- lifecycle ----------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The page's address with its token (valid once :meth:`start` returned)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/?token={self.token}"

    def start(self, *, timeout: float = 20.0) -> LiveServer:
        """Start polling the log and serving (returns once the socket listens)."""
        import uvicorn

        config = uvicorn.Config(self.app(), host=self.host, port=self.port, log_level="warning", access_log=False,
                                timeout_graceful_shutdown=1, lifespan="off")
        self._server = uvicorn.Server(config)
        self._hub.start()
        self._thread = threading.Thread(target=self._server.run, name="palpate-live-http", daemon=True)
        self._thread.start()
        t_end = time.monotonic() + timeout
        while not self._server.started:
            if not self._thread.is_alive() or time.monotonic() > t_end:
                self._hub.close()
                raise ConfigError(f"the live view could not listen on {self.host}:{self.port}")
            time.sleep(0.02)
        sock = self._server.servers[0].sockets[0]
        self.port = int(sock.getsockname()[1])
        return self

    def close(self) -> None:
        """Stop serving and polling (idempotent)."""
        self._closing = True
        if self._server is not None:
            self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        self._hub.close()

    def __enter__(self) -> LiveServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
