"""``palpate session run | resume | list | export | show | import``.

Lengths on the command line are in millimetres and speeds in mm/s (what an operator
reads off a ruler); :func:`palpate.cli.options.mm` is the one place they become SI metres.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from palpate.cli.lab import (
    confirm_motion,
    lab_fields,
    lab_options,
    pop_lab_options,
    require_confirmable,
)
from palpate.cli.main import PalpateGroup
from palpate.cli.options import (
    Quantity,
    check_session_size,
    json_option,
    method_session_config,
    mm,
    protocol_config,
    run_spec,
    session_options,
    workspace_options,
)

__all__ = ["session_group"]

DEFAULT_DB = "palpate-sessions.db"


def _db_option(f: Any) -> Any:
    return click.option(
        "--db",
        "db",
        type=click.Path(dir_okay=False, path_type=Path),
        default=lambda: os.environ.get("PALPATE_DB", DEFAULT_DB),
        show_default=f"$PALPATE_DB or {DEFAULT_DB}",
        help="Session log (an SQLite file).",
    )(f)


def _open(db: Path, *, create: bool = True, readonly: bool = False) -> Any:
    from palpate.runs.store import SessionStore

    store = SessionStore(db, create=create, readonly=readonly)
    for note in store.notes:  # read-only storage, a migration, a log without checksums
        click.echo(f"note: {note}", err=True)
    return store


def _output(path: Path | None, session_id: str, suffix: str, db: Path) -> Path:
    """The output file of a command on ``session_id``: ``path`` or ``<id><suffix>`` with
    the id sanitized, checked before any work (its directory exists; not the log)."""
    from palpate.runs.outputs import check_output_path, log_files, output_name

    return check_output_path(path or output_name(session_id, suffix), protect=log_files(db))


@click.group("session", cls=PalpateGroup)
def session_group() -> None:
    """Palpation sessions stored in a crash-safe log: run, resume, list, export, show, import."""


def _ack_printer(enabled: bool) -> Any:
    if not enabled:
        return None

    def ack(seq: int) -> None:
        sys.stdout.write(f"ack {seq}\n")
        sys.stdout.flush()

    return ack


@contextlib.contextmanager
def _progress(sid: str, ack: bool) -> Iterator[Callable[[int], None]]:
    """The run's commit callback: the progress bar (samples committed, on a terminal)
    and, with ``--ack``, ``ack SEQ`` on stdout."""
    from palpate.cli.progress import tracked

    printer = _ack_printer(ack)
    with tracked(f"session {sid}", None, unit="samples") as bar:

        def on_commit(seq: int) -> None:
            bar.update(completed=seq + 1)
            if printer is not None:
                printer(seq)

        yield on_commit


def _lag_seconds(text: str, window: int) -> float:
    """``--lag``: ms, or ``filter`` (the moving average's own lag)."""
    from palpate.probe.lag import filter_lag

    if text.strip().lower() == "filter":
        return filter_lag(50 if window == 1 else window)  # a real probe: the PALP's 50 samples
    try:
        ms = float(text)
    except ValueError:
        raise click.BadParameter(f"expected milliseconds or 'filter'; got {text!r}", param_hint="--lag") from None
    if not (math.isfinite(ms) and ms >= 0):
        raise click.BadParameter(f"must be a non-negative number of ms; got {text!r}", param_hint="--lag")
    return ms * 1e-3


@session_group.command("run")
@_db_option
@click.option("--protocol", type=click.Choice(["adaptive", "raster"]), default="adaptive", show_default=True,
              help="An adaptive session sliding between the batch points, or a raster scan.")
@click.option("--tumor", type=click.Choice(["disk", "horseshoe", "unknown"]), default=None,
              help="The phantom's tumor: simulated, or on a real arm the known one the error is measured against "
                   "(default: disk simulated, unknown on a real arm).")
@click.option("--area-cm2", type=Quantity("cm²", min=0, min_open=True, metavar="CM2"), default=None,
              help="Tumor area, cm² (default: 1.84 disk, 3.84 horseshoe).")
@click.option("--recording", "recording", default=None, help="Use an imported recording's map as the tissue (its session id).")
@workspace_options(width=54.0, height=49.0, aliases=True)
@click.option("--grid", "grid", type=click.IntRange(min=2), default=100, show_default=True, help="Candidate grid points per axis.")
@session_options(noise=0.05, iterations=20, batch_size=10, n_initial=16, alpha=0.7)
@click.option("--speed-mm-s", type=Quantity("mm/s", min=0, min_open=True, metavar="MM/S"), default=5.0, show_default=True,
              help="Sliding speed, mm/s.")
@click.option("--spacing-mm", type=Quantity("mm", min=0, min_open=True), default=1.0, show_default=True,
              help="Distance between samples along the path, mm.")
@click.option("--depth-mm", type=Quantity("mm", min=0, min_open=True), default=4.0, show_default=True,
              help="Indentation depth, mm.")
@click.option("--position-error-mm", type=Quantity("mm", min=0), default=1.0, show_default=True,
              help="The simulated robot's RMS positioning error, mm.")
@click.option("--robot", default="sim://PSM1", show_default=True, help="Robot URL: sim://PSM1, or a dVRK arm: dvrk://PSM1.")
@lab_options
@click.option("--id", "session_id", default=None, help="Session id (default: random).")
@click.option("--ack", is_flag=True, hidden=True, help="Print 'ack SEQ' after each commit.")
@click.option("--live", is_flag=True, help="Serve a live view with a stop button on 127.0.0.1 (the [live] extra).")
@click.option("--live-port", type=click.IntRange(0, 65535), default=0, show_default=True, help="Port of the live view (0: any free one).")
@click.option("--probe-filter", type=click.IntRange(min=1), default=1, show_default=True,
              help="The simulated probe's moving average, samples at 300 Hz (50 on the PALP; 1: none).")
@click.option("--lag", "lag", default="0", show_default=True, metavar="MS|filter",
              help="Move each sample back along the path by the probe's lag before it is told: ms, or 'filter' "
                   "for the moving average's own ((window - 1) / 600 Hz; 81.7 ms for 50 samples).")
def run_cmd(
    db: Path,
    protocol: str,
    tumor: str | None,
    area_cm2: float | None,
    recording: str | None,
    width_mm: float,
    height_mm: float,
    grid: int,
    speed_mm_s: float,
    spacing_mm: float,
    depth_mm: float,
    position_error_mm: float,
    robot: str,
    session_id: str | None,
    ack: bool,
    noise: float,
    bias: float,
    seed: int,
    iterations: int,
    batch_size: int,
    n_initial: int,
    gamma: float,
    alpha: float,
    overrides: tuple[str, ...],
    live: bool,
    live_port: int,
    probe_filter: int,
    lag: str,
    **method: Any,
) -> None:
    """Start a palpation session (the thesis's physical protocol by default) and run it.

    The session options are those of `palpate simulate`, with the physical protocol's
    defaults (16 initial points on a grid, 20 batches of 10, alpha 0.7, 5 % noise).
    """
    from palpate.runs.protocol import physical_session_config
    from palpate.runs.runner import check_run, execute, start_run

    lab = pop_lab_options(method)
    hardware = lab_fields(robot, lab, seed=seed, position_error=mm(position_error_mm))
    tumor = tumor or ("disk" if robot.startswith("sim:") else "unknown")
    if tumor == "unknown":
        tissue: dict[str, Any] = {"kind": "unknown", "noise": noise}
    elif recording:
        if robot.startswith("sim:"):  # the recording must exist before anything is written
            with _open(db, create=False, readonly=True) as store:
                store.info(recording)
        tissue = {"kind": "recording", "session": recording, "noise": noise}
    else:
        tissue = {"kind": "sigmoid", "shape": tumor, "noise": noise}
        if area_cm2 is not None:
            tissue["area"] = area_cm2 * 1e-4
    if bias:
        tissue["bias"] = bias
    method.pop("delta", None)  # the confident sets' level is chosen when they are reported
    base = protocol_config(gamma=gamma, alpha=alpha, iterations=iterations, batch_size=batch_size, n_initial=n_initial,
                           base=physical_session_config(noise=noise, seed=seed))
    config = method_session_config(**method, base=base, overrides=overrides)
    check_session_size(n_grid=grid * grid, grid_text=f"--grid {grid}", n_initial=config.n_initial,
                       batch_size=config.batch_size, iterations=config.iterations, budget=config.stop.budget,
                       sliding=protocol == "adaptive", width_m=mm(width_mm), height_m=mm(height_mm),
                       spacing_m=mm(spacing_mm))
    if session_id is not None:
        from palpate.runs.outputs import check_session_id

        check_session_id(session_id)
    from palpate.robot.safety import SafetyLimits

    spec = run_spec(config, seed=seed, protocol=protocol, width=mm(width_mm), height=mm(height_mm), nx=grid, ny=grid,
                    tissue=tissue, robot=hardware["robot"], phantom=hardware["phantom"],
                    probe={**hardware["probe"], "filter_window": probe_filter, "lag": _lag_seconds(lag, probe_filter)},
                    limits=SafetyLimits.thesis(max_force=hardware["max_force"]),
                    depth=mm(depth_mm), speed=mm(speed_mm_s), spacing=mm(spacing_mm))
    require_confirmable(spec, yes=lab.get("yes", False))
    with _open(db) as store:
        check_run(store, spec)  # every refusal comes before the plan is printed
        confirm_motion(spec, yes=lab.get("yes", False))
        sid = start_run(store, spec, session_id=session_id)
        click.echo(f"session {sid}")
        from palpate.live.control import AnyStop, FileStopRequest, StopRequest, clear_stop_file

        clear_stop_file(db, sid)
        operator = StopRequest()
        view = None
        if live:
            from palpate.live.server import LiveServer

            view = LiveServer(db, sid, stop=operator.request, port=live_port).start()
            click.echo(f"live view: {view.url}", err=True)
        try:
            with _progress(sid, ack) as on_commit:
                execute(store, sid, on_commit=on_commit, stop_request=AnyStop(operator, FileStopRequest(db, sid)))
        finally:
            if view is not None:
                view.close()
        _summary(store, sid)


@session_group.command("resume")
@_db_option
@click.argument("session_id")
@click.option("--allow-code-change", is_flag=True, help="Resume although the code changed (recorded).")
@click.option("--ack", is_flag=True, hidden=True, help="Print 'ack SEQ' after each commit.")
@click.option("--yes", is_flag=True, help="Do not ask before moving a real arm.")
def resume_cmd(db: Path, session_id: str, allow_code_change: bool, ack: bool, yes: bool) -> None:
    """Resume an interrupted session from its last committed measurement (re-homing and
    re-registering first; on a real arm, after the same confirmation as run)."""
    from palpate.runs.runner import RunSpec, execute

    with _open(db, create=False) as store:  # a log that cannot be resumed is refused here, in one line
        info = store.info(session_id)
        if info.status != "complete" and info.kind in ("adaptive", "raster"):
            confirm_motion(RunSpec.from_dict(info.spec), yes=yes)
        with _progress(session_id, ack) as on_commit:
            execute(store, session_id, on_commit=on_commit, allow_code_change=allow_code_change)
    with _open(db, create=False, readonly=True) as store:
        _summary(store, session_id)


def _summary(store: Any, sid: str) -> None:
    info = store.info(sid)
    line = f"session {sid}: {info.kind}, {info.status}, {info.n_measurements} measurements"
    m = _metrics(store, sid)
    if m is not None:
        line += f", error {m['error_percent']:.3f} % of the search area"
    click.echo(line)


def _metrics(store: Any, sid: str) -> dict[str, float] | None:
    import numpy as np

    from palpate.errors import NoContrastError
    from palpate.runs.runner import RunSpec, build_tissue, replay

    info = store.info(sid)
    if info.kind not in ("adaptive", "raster"):
        return None
    spec = RunSpec.from_dict(info.spec)
    ws = spec.workspace()
    _, shape = build_tissue(spec.tissue, ws, store)
    if shape is None:
        return None
    try:
        if info.kind == "adaptive":
            return replay(store, sid).metrics(shape).to_dict()
        from palpate.gpas.boundary import evaluate
        from palpate.runs.maps import delaunay_map, map_region

        a = store.arrays(sid)
        ok = a["valid"] > 0
        mu = delaunay_map(np.column_stack([a["u"], a["v"]])[ok], a["value"][ok], ws)
        return evaluate(map_region(mu, ws, spec.session.level.alpha), shape, ws).to_dict()
    except NoContrastError:
        return None


@session_group.command("list")
@_db_option
@json_option("Print the sessions as a JSON list.")
def list_cmd(db: Path, as_json: bool) -> None:
    """List the sessions in the log."""
    with _open(db, create=False, readonly=True) as store:
        infos = store.sessions()
    if as_json:
        click.echo(json.dumps([{"id": i.id, "kind": i.kind, "status": i.status, "reason": i.reason, "n": i.n_measurements, "created": i.created, "code_hash": i.code_hash, "integrity": i.integrity or "ok"} for i in infos], indent=2))
        return
    if not infos:
        click.echo("no sessions")
    for i in infos:
        reason = f" ({i.reason})" if i.reason else ""
        flag = f"  TAMPERED: {i.integrity}" if i.integrity else ""
        click.echo(f"{i.id}  {i.kind:<9} {i.status:<11} {i.n_measurements:>7} measurements{reason}{flag}")


@session_group.command("export")
@_db_option
@click.argument("session_id")
@click.option("--format", "fmt", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True,
              help="File format (parquet needs pyarrow).")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="File to write (default: SESSION_ID.csv or SESSION_ID.parquet).")
def export_cmd(db: Path, session_id: str, fmt: str, output: Path | None) -> None:
    """Export a session's measurements (read-only on the log)."""
    output = _output(output, session_id, f".{fmt}", db)
    with _open(db, create=False, readonly=True) as store:
        n = store.export_csv(session_id, output) if fmt == "csv" else store.export_parquet(session_id, output)
    click.echo(f"wrote {n} measurements to {output}")


@session_group.command("import")
@_db_option
@click.argument("source")
@click.option("--no-detrend", is_flag=True, help="Keep the baseline drift (no drift-aware model).")
@click.option("--figure", "figure", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Also draw the map and its boundary to this PNG.")
@click.option("--pose-topic", default=None, help="Bags: the tool-tip pose topic (default /PSM1/measured_cp).")
@click.option("--probe-topic", default=None, help="Bags: the probe reading topic (default /palp/reading).")
def import_cmd(db: Path, source: str, no_detrend: bool, figure: Path | None, pose_topic: str | None, probe_topic: str | None) -> None:
    """Import a recorded dVRK sweep (CSV: value,x_m,y_m,z_m,r11..r33; a pickled pose list, .p; or a ROS 1/2 bag) as a session.

    SOURCE is a file, a shipped example (example:disk, example:horseshoe) or a registry
    dataset (dataset:NAME, fetched once and cached; the [data] extra)."""
    from palpate.runs.import_source import import_any
    from palpate.runs.recordings import store_recording

    rec, path = import_any(source, detrend=not no_detrend, pose_topic=pose_topic, probe_topic=probe_topic)
    with _open(db) as store:
        sid = store_recording(store, rec, source=str(path))
    w, h = rec.workspace_extent
    drift = rec.info.get("drift", {})
    model = drift.get("model", "off")
    if drift.get("steps"):
        model += f", {len(drift['steps'])} steps inside rows"
    if drift.get("slope_gain") is not None:
        model += (f" (a line per row {'kept' if drift['slope'] else 'not kept'}: "
                  f"{drift['slope_gain']:+.1f} nats)")
    click.echo(
        f"session {sid}: recording {rec.name}, {len(rec.values)} samples in {rec.info['rows']} rows over "
        f"{w * 1e3:.1f} x {h * 1e3:.1f} mm, {rec.info['outliers']} outliers marked invalid, drift model {model}"
    )
    from palpate.runs.maps import region_extent, region_parts

    ws = rec.workspace()
    mu = rec.stiffness_map(ws)
    boundary = rec.region(ws, mean=mu)
    parts = []
    for g in region_parts(boundary):
        hull, long, short = region_extent(g)
        parts.append(f"{g.area * 1e4:.3f} cm^2 ({hull:.2f} of its hull, {long * 1e3:.1f} x {short * 1e3:.1f} mm)")
    click.echo(f"{len(parts)} region(s) at alpha 0.7: " + (", ".join(parts) or "none"))
    if figure is not None:
        from palpate.runs.maps import plot_samples_map

        plot_samples_map(figure, ws, mu, rec.uv[rec.valid], boundary=boundary, title=f"recording {rec.name} (alpha 0.7)")
        click.echo(f"drew {figure}")


@session_group.command("show")
@_db_option
@click.argument("session_id")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="File to write (default: SESSION_ID.png, .geojson, .wkt.csv, .npz or .nc).")
@click.option("--format", "fmt", type=click.Choice(["png", "geojson", "wkt", "npz", "netcdf"]), default="png", show_default=True,
              help="png: the figure; geojson, wkt (a CSV of name and WKT): the boundary and the confident sets; "
                   "npz, netcdf: the mean and sigma maps.")
@click.option("--frame", type=click.Choice(["tissue", "robot"]), default="tissue", show_default=True,
              help="Coordinates of the shapes, mm: on the tissue plane (u, v) or in the robot frame (x, y, z).")
def show_cmd(db: Path, session_id: str, output: Path | None, fmt: str, frame: str) -> None:
    """Summarise a session and draw its stiffness map and boundary (PNG), or export its
    boundary, confident sets and maps (--format)."""
    import numpy as np

    from palpate.runs.maps import delaunay_map, map_region, plot_samples_map
    from palpate.runs.outputs import atomic_output
    from palpate.runs.runner import RunSpec, build_tissue, replay

    if fmt != "png":
        from palpate.runs.interchange import session_outputs, write_output

        suffix = {"geojson": ".geojson", "wkt": ".wkt.csv", "npz": ".npz", "netcdf": ".nc"}[fmt]
        target = _output(output, session_id, suffix, db)
        if fmt in ("npz", "netcdf") and frame != "tissue":
            raise click.BadParameter("the maps are on the tissue grid; --frame robot is for geojson and wkt", param_hint="'--frame'")
        with _open(db, create=False, readonly=True) as store:
            outputs = session_outputs(store, session_id)
        write_output(outputs, fmt, target, frame=frame)  # type: ignore[arg-type]
        click.echo(f"wrote {target} ({fmt}{'' if fmt in ('npz', 'netcdf') else ', ' + frame + ' frame, mm'})")
        return
    out = _output(output, session_id, ".png", db)
    with _open(db, create=False, readonly=True) as store:
        info = store.info(session_id)
        click.echo(f"session {info.id}: {info.kind}, {info.status}, {info.n_measurements} measurements, code {info.code_hash}")
        if info.reason:
            click.echo(f"reason: {info.reason}")
        if info.n_measurements == 0:
            click.echo("no measurements yet: nothing to draw")
            return
        if info.kind == "recording":
            from palpate.runs.recordings import recording_from_store

            rec = recording_from_store(store, session_id)
            ws = rec.workspace()
            mu = rec.stiffness_map(ws)
            boundary = rec.region(ws, mean=mu)
            plot_samples_map(out, ws, mu, rec.uv[rec.valid], boundary=boundary, title=f"recording {rec.name} (alpha 0.7)",
                             protect=store.files())
            click.echo(f"boundary area {boundary.area * 1e4:.3f} cm^2 (alpha = 0.7)")
        elif info.kind == "adaptive":
            from palpate.plots import plot_session

            spec = RunSpec.from_dict(info.spec)
            _, shape = build_tissue(spec.tissue, spec.workspace(), store)
            sess = replay(store, session_id)
            from palpate.errors import NoContrastError
            from palpate.gpas.coverage import region_summary

            try:
                regions = region_summary(sess.region()).text()
                hidden = f"; probability of an unseen tumor of radius >= {sess.config.coverage.min_radius * 1e3:g} mm " \
                         f"<= {sess.hidden_tumor_probability():.3f}"
            except NoContrastError as exc:
                regions, hidden = f"no region ({exc})", ""
            click.echo(f"found {regions}{hidden}")
            with atomic_output(out, protect=store.files()) as tmp:
                plot_session(sess, tmp, truth=shape, title=f"session {session_id}: {regions}")
            m = _metrics(store, session_id)
            if m is not None:
                click.echo(f"error {m['error_percent']:.3f} % of the search area")
        else:
            spec = RunSpec.from_dict(info.spec)
            ws = spec.workspace()
            _, shape = build_tissue(spec.tissue, ws, store)
            a = store.arrays(session_id)
            ok = a["valid"] > 0
            P = np.column_stack([a["u"], a["v"]])[ok]
            mu = delaunay_map(P, a["value"][ok], ws)
            boundary = map_region(mu, ws, spec.session.level.alpha)
            plot_samples_map(out, ws, mu, P, boundary=boundary, truth=shape, title=f"raster {session_id}", protect=store.files())
    click.echo(f"drew {out}")


@session_group.command("watch")
@_db_option
@click.argument("session_id")
@click.option("--port", type=click.IntRange(0, 65535), default=0, show_default=True, help="Port (0: any free one); always on 127.0.0.1.")
@click.option("--seconds", type=Quantity("s", min=0, min_open=True, metavar="S"), default=None, help="Serve this long, s, then exit (default: until Ctrl-C).")
def watch_cmd(db: Path, session_id: str, port: int, seconds: float | None) -> None:
    """Serve the live view of a session run by another process, or one that has ended."""
    import time

    from palpate.live.control import request_stop_of_run
    from palpate.live.server import LiveServer

    with _open(db, create=False, readonly=True) as store:
        store.info(session_id)
    view = LiveServer(db, session_id, stop=lambda reason: request_stop_of_run(db, session_id, reason), port=port).start()
    click.echo(f"live view: {view.url}")
    try:
        t_end = None if seconds is None else time.monotonic() + seconds
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        view.close()


@session_group.command("report")
@_db_option
@click.argument("session_id")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True, help="HTML file to write.")
def report_cmd(db: Path, session_id: str, output: Path) -> None:
    """Write one self-contained HTML report of a session (figures inline)."""
    from palpate.live.report import write_report
    from palpate.runs.outputs import atomic_output

    output = _output(output, session_id, ".html", db)
    with _open(db, create=False, readonly=True) as store, atomic_output(output, protect=store.files()) as tmp:
        write_report(store, session_id, tmp)
    click.echo(f"wrote {output}")


if __name__ == "__main__":  # pragma: no cover - used by the crash tests
    session_group()
