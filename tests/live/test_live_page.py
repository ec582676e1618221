"""The live page in a real headless Chromium during a simulated run, and its stop button."""

from __future__ import annotations

import io
import os
import re
import shutil
import time
from pathlib import Path

import pytest

from palpate.errors import RobotError
from palpate.runs.store import SessionStore
from tests.live.harness import CHROMIUM, CHROMIUM_ARGS, RunThread, new_run

pytest.importorskip("fastapi", reason="the live view needs the [live] extra (fastapi)")
pytest.importorskip("uvicorn", reason="the live view needs the [live] extra (uvicorn)")
pytest.importorskip("plotly", reason="the live view needs the [live] extra (plotly)")
sync_api = pytest.importorskip("playwright.sync_api", reason="the browser test needs Playwright's Python client")
if not os.path.exists(CHROMIUM):
    pytest.skip(f"no browser installed at {CHROMIUM} (Debian's chromium package)", allow_module_level=True)

from palpate.live.server import LiveServer  # noqa: E402

#: Where screenshots go when set (a folder).
SHOTS_ENV = "PALPATE_LIVE_SHOTS"


def _shot(page: object, tmp_path: Path, name: str) -> None:
    out = tmp_path / name
    page.screenshot(path=str(out), full_page=True)  # type: ignore[attr-defined]
    folder = os.environ.get(SHOTS_ENV)
    if folder:
        Path(folder).mkdir(parents=True, exist_ok=True)
        shutil.copy(out, Path(folder) / name)


#: The samples' pixels on the map, relative to the figure (plotly's own axes), and their validity.
SAMPLE_PIXELS = """() => {
  const gd = document.getElementById("map"), xa = gd._fullLayout.xaxis, ya = gd._fullLayout.yaxis;
  return fetch("snapshot" + location.search).then((r) => r.json()).then((s) =>
    s.samples.u.map((u, i) => [xa._offset + xa.l2p(u), ya._offset + ya.l2p(s.samples.v[i]), s.samples.valid[i]]));
}"""


def _dark_share(page: object, pixels: list[list[float]]) -> float:
    """The share of the valid samples whose pixel on the map is the samples' near-black."""
    from PIL import Image

    img = Image.open(io.BytesIO(page.locator("#map").screenshot())).convert("RGB")  # type: ignore[attr-defined]
    valid = [(x, y) for x, y, ok in pixels if ok]
    dark = sum(max(img.getpixel((int(x), int(y)))) <= 40 for x, y in valid)
    return dark / len(valid)


def _assert_samples_drawn(page: object) -> None:
    """Every sample of the log is drawn where plotly's axes put it, by the samples layer:
    switching its legend entry off takes the markers away."""
    page.wait_for_function("document.body.dataset.drawn === document.body.dataset.n", timeout=10000)  # type: ignore[attr-defined]
    pixels = page.evaluate(SAMPLE_PIXELS)  # type: ignore[attr-defined]
    assert len(pixels) == int(page.get_attribute("body", "data-n"))  # type: ignore[attr-defined]
    shown = _dark_share(page, pixels)
    assert shown >= 0.8, f"only {shown:.0%} of the samples are drawn on the map"  # the tour and the robot cover a few
    page.locator("#map g.traces", has_text="samples").locator("rect.legendtoggle").click()  # type: ignore[attr-defined]
    page.wait_for_timeout(1000)  # type: ignore[attr-defined]
    hidden = _dark_share(page, pixels)
    assert hidden <= 0.2, f"{hidden:.0%} of the samples' pixels stay dark with the samples switched off"


def test_live_page_updates_and_stop_button_safe_stops(tmp_path: Path) -> None:
    db = tmp_path / "log.db"
    sid = new_run(db)
    run = RunThread(db, sid, pace=0.02)
    server = LiveServer(db, sid, stop=run.stop_request.request).start()
    try:
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 1000})
                page.goto(server.url)
                run.start()
                counts: list[int] = []
                boundaries: list[str] = []
                t_end = time.monotonic() + 45
                while time.monotonic() < t_end and run.is_alive():
                    n = int(page.get_attribute("body", "data-n") or 0)
                    b = page.get_attribute("body", "data-boundary") or ""
                    if not counts or counts[-1] != n:
                        counts.append(n)
                    if b and (not boundaries or boundaries[-1] != b):
                        boundaries.append(b)
                    if len(boundaries) >= 4 and len(counts) >= 4:
                        break
                    page.wait_for_timeout(50)
                run.pace = 0.5  # the run goes on, slowly, while the token checks and the stop are made
                assert run.is_alive(), f"the run ended before the page saw enough updates ({run.error!r})"
                assert len(counts) >= 4, f"the sample count updated fewer than 3 times: {counts}"
                assert len(boundaries) >= 4, f"the boundary updated fewer than 3 times: {boundaries}"
                page.wait_for_timeout(300)
                _shot(page, tmp_path, "live-mid-run.png")

                # Requests without the token (or with a wrong one) are refused, the stop too.
                base = server.url.split("?")[0]
                for path in ("", "snapshot", "events", "plotly.min.js"):
                    assert page.request.get(base + path).status == 403
                    assert page.request.get(base + path + "?token=wrong").status == 403
                assert page.request.post(base + "stop").status == 403
                assert page.request.post(base + "stop?token=" + "x" * len(server.token)).status == 403
                assert not run.stop_request.is_set

                page.click("#stop")
                try:
                    page.wait_for_function("document.body.dataset.safestop === 'yes'", timeout=60000)
                except sync_api.TimeoutError:
                    pytest.fail(f"no safe stop shown in 60 s: status {page.get_attribute('body', 'data-status')!r}, "
                                f"banner {page.inner_text('#banner')!r}, run alive {run.is_alive()}, error {run.error!r}")
                banner = page.inner_text("#banner")
                assert "operator_stop" in banner and "safe stop" in banner, banner
                assert page.get_attribute("body", "data-status") == "interrupted"
                assert page.inner_text("#robot") == "robot: FAULT"
                _shot(page, tmp_path, "live-after-stop.png")
                _assert_samples_drawn(page)
            finally:
                browser.close()
        run.join(timeout=30)
        assert not run.is_alive()
    finally:
        server.close()
    assert isinstance(run.error, RobotError) and "operator_stop" in str(run.error), repr(run.error)

    with SessionStore.open_readonly(db) as store:
        info = store.info(sid)
        rows = store.rows(sid)
        events = store.events(sid)
    assert info.status == "interrupted" and info.reason.startswith("operator_stop"), info.reason
    stops = [m for _, k, m in events if k == "safe_stop"]
    assert len(stops) == 1, events
    # A probe-side safe stop: hold, then one retract (done).
    m = re.match(r"probe: hold at t=([0-9.]+) s; retract done .*; t_end=([0-9.]+) s$", stops[0])
    assert m, stops[0]
    t_hold, t_end = float(m.group(1)), float(m.group(2))  # printed to the millisecond
    robot = run.robots[-1]
    assert robot.motion_commands_after(t_end + 1e-3) == [], "a motion command after the safe stop"
    # From the safe stop's hold on (the first hold of the run): the one retract, nothing else.
    first_hold = next(i for i, c in enumerate(robot.commands) if c.name == "hold")
    assert abs(robot.commands[first_hold].t - t_hold) <= 1e-3
    after = robot.commands[first_hold:]
    assert [c.name for c in after if c.is_motion and c.accepted] == ["move_cp"], after
    assert {c.name for c in after} <= {"hold", "move_cp"}, after  # holds only (the robot's close holds too)
    assert all(r.t <= t_hold + 1e-3 for r in rows), "a sample taken after the hold"
    # Every acknowledged sample is in the log, in order, nothing else.
    assert [r.seq for r in rows] == run.acked == list(range(len(rows)))
    assert len(rows) > 0
