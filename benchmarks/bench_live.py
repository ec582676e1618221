"""Commit-to-page latency of the live view during a simulated session.

Run: ``PYTHONPATH=src python benchmarks/bench_live.py [--pace S] [--iterations N] [--browser [--main-thread]]``.
A simulated adaptive run (the runner, the simulated robot and probe) commits samples to a
session log, pausing ``--pace`` seconds after each commit (a robot sampling at 1/pace Hz);
:class:`palpate.live.server.LiveServer` serves its live view. For each sample the
benchmark takes the wall-clock time from its commit (the runner's acknowledgement) to the
first server-sent snapshot that includes it, read from the ``/events`` stream, and with
``--browser`` also to the headless Chromium page: "layer received" when the worker
drawing the samples layer read it from its event stream, "page thread" when the page's
thread handled it (the count badge and the other text), "drawn" when its marker is on
screen (the start of the animation frame after the one in which the samples layer drew it). Prints the percentiles
and the share within 500 ms, what each draw in the page cost, the page's tasks over 50 ms
and the load average. ``--main-thread`` hides OffscreenCanvas from the page, which then
draws the samples layer on its own thread (the fallback for browsers without it).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
import urllib.request
from dataclasses import replace
from pathlib import Path

import numpy as np

from palpate.live.server import LiveServer
from palpate.runs.runner import execute, physical_protocol, start_run
from palpate.runs.store import SessionStore

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def _report(name: str, commits: dict[int, float], seen: dict[int, float]) -> None:
    lat = np.array([seen[s] - commits[s] for s in commits if s in seen]) * 1e3
    missing = len(commits) - len(lat)
    if len(lat) == 0:
        print(f"{name}: no sample seen")
        return
    p = np.percentile(lat, [50, 90, 99])
    print(f"{name:<28} n={len(lat):5d}  p50 {p[0]:7.1f} ms  p90 {p[1]:7.1f} ms  p99 {p[2]:7.1f} ms  max {lat.max():7.1f} ms  "
          f"within 500 ms {100 * np.mean(lat <= 500):5.1f} %  not seen {missing}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--pace", type=float, default=0.05, help="seconds after each commit (default 0.05: 20 samples/s)")
    ap.add_argument("--iterations", type=int, default=6)
    ap.add_argument("--grid", type=int, default=50)
    ap.add_argument("--browser", action="store_true", help="also measure in headless Chromium (Playwright)")
    ap.add_argument("--main-thread", action="store_true",
                    help="with --browser: hide OffscreenCanvas from the page, so it draws the samples on its own thread")
    args = ap.parse_args()
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    tmp = Path(tempfile.mkdtemp(prefix="bench-live-"))
    db = tmp / "log.db"
    spec = physical_protocol(nx=args.grid, ny=args.grid)
    spec = replace(spec, session=replace(spec.session, n_initial=9, iterations=args.iterations, batch_size=5))
    with SessionStore(db) as store:
        sid = start_run(store, spec)
    commits: dict[int, float] = {}
    sse_seen: dict[int, float] = {}

    def ack(seq: int) -> None:
        commits[seq] = time.time()
        time.sleep(args.pace)

    def run() -> None:
        with SessionStore(db) as store:
            execute(store, sid, on_commit=ack)

    with LiveServer(db, sid) as srv:
        done = threading.Event()

        def listen() -> None:
            with urllib.request.urlopen(srv.url.replace("/?", "/events?"), timeout=60) as r:
                event = ""
                for raw in r:
                    line = raw.decode()
                    if line.startswith("event: "):
                        event = line[7:].strip()
                    elif line.startswith("data: ") and event == "snapshot":
                        n = int(json.loads(line[6:])["n"])
                        now = time.time()
                        for s in range(n):
                            sse_seen.setdefault(s, now)
                    if done.is_set():
                        return

        listener = threading.Thread(target=listen, daemon=True)
        listener.start()
        page = browser = pw = None
        if args.browser:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            if args.main_thread:
                page.add_init_script("delete HTMLCanvasElement.prototype.transferControlToOffscreen")
            page.goto(srv.url)
            page.wait_for_function("document.body.dataset.status !== ''")
        t0 = time.time()
        runner = threading.Thread(target=run)
        runner.start()
        while runner.is_alive():
            if page is not None:
                page.wait_for_timeout(200)
            else:
                time.sleep(0.2)
        runner.join()
        time.sleep(1.0)
        done.set()
        wall = time.time() - t0
        load = os.getloadavg()
        print(f"load average (1, 5, 15 min) {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} cores")
        print(f"{len(commits)} samples in {wall:.1f} s ({len(commits) / wall:.1f} samples/s; pace {args.pace} s), "
              f"grid {args.grid} x {args.grid}, {args.iterations} adaptive batches, log polled every {srv._hub.poll} s")
        _report("commit -> /events stream", commits, sse_seen)
        if page is not None:
            page.wait_for_timeout(1000)
            times = page.evaluate("window.palpateTimes")
            where = "the page's thread" if args.main_thread else "a worker"
            print(f"samples layer drawn by {where}")
            labels = {"layer": "commit -> layer received", "received": "commit -> page thread", "drawn": "commit -> page drawn"}
            for key, label in labels.items():
                seen: dict[int, float] = {}
                for n, t_ms in times[key]:
                    for s in range(int(n)):
                        seen.setdefault(s, t_ms / 1e3)
                if seen or key != "layer":
                    _report(label, commits, seen)
            fast = np.array([d for d, _ in times["fastMs"]])
            if len(fast):
                print(f"samples layer draw (canvas): {len(fast)} draws, p50 {np.percentile(fast, 50):.1f} ms, "
                      f"p99 {np.percentile(fast, 99):.1f} ms, max {fast.max():.1f} ms")
            heavy: dict[str, list[float]] = {}
            for (name, d), _ in times["heavyMs"]:
                heavy.setdefault(name, []).append(d)
            for name, ds in heavy.items():
                a = np.array(ds)
                print(f"{name + ' figure redraw (plotly)':<28} {len(a):3d} draws, p50 {np.percentile(a, 50):6.1f} ms, max {a.max():6.1f} ms")
            lt = np.array([d for d, _ in times["longTasks"]])
            if len(lt):
                print(f"main-thread tasks over 50 ms: {len(lt)}, p50 {np.percentile(lt, 50):.1f} ms, max {lt.max():.1f} ms")
            browser.close()
            pw.stop()


if __name__ == "__main__":
    main()
