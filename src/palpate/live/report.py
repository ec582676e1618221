"""One self-contained HTML report of a stored palpation session.

:func:`write_report` writes a single file with every figure inline (base64 PNG) and no
external resource (no script, style sheet, font or image from elsewhere), so it can be
mailed or archived: the stiffness maps with the estimated boundary and the confident
band in tissue millimetres, the run's parameters and seeds, palpate's version and the
code hash, the robot and probe, the measurements, the path length and the time taken,
the estimated area and margin, every fault and safe stop with its time, and, where the
tumor is known (a simulated phantom), the error metrics. Needs matplotlib.
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shapely.geometry import box

from palpate.errors import NoContrastError, PalpateError, StoreError
from palpate.geometry import Shape, Workspace
from palpate.gpas.confidence import expected_misclassified_area
from palpate.runs.runner import RunSpec, build_tissue, replay
from palpate.runs.store import SessionStore

__all__ = ["write_report", "report_html", "palpate_version"]

F64 = NDArray[np.float64]

#: Event kinds listed as faults and safe stops.
FAULT_EVENTS = ("interrupted", "safe_stop", "code_changed", "acks_missing", "store_error")


def palpate_version() -> str:
    """The installed distribution's version (the package's ``__version__`` when not installed)."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("palpate")
    except (ImportError, PackageNotFoundError):
        from palpate import __version__

        return __version__


def _utc(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, tz=_dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _table(rows: list[tuple[str, Any]]) -> str:
    cells = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{cells}</table>"


def _draw(ax: Any, geom: Any, **kw: Any) -> None:
    from palpate.plots import _draw_geometry

    _draw_geometry(ax, geom, **kw)


def _figures(ws: Workspace, mu: F64, sd: F64 | None, uv: F64, *, boundary: Any, inside: Any, outside: Any,
             truth: Shape | None, history: list[tuple[int, float]]) -> list[tuple[str, str]]:
    """The report's figures as (caption, data URI)."""
    from palpate.plots import plot_map, subplots

    out: list[tuple[str, str]] = []
    fig, axes = subplots(1, 2 if sd is not None else 1, figsize=(12 if sd is not None else 6.5, 4.8), constrained_layout=True, squeeze=False)
    ax = axes[0][0]
    plot_map(ax, ws, mu, title="stiffness (posterior mean)", colorbar_label="reading")
    ax.plot(uv[:, 0] * 1e3, uv[:, 1] * 1e3, "-", color="k", lw=0.5, alpha=0.45, label="probe path")
    ax.plot(uv[:, 0] * 1e3, uv[:, 1] * 1e3, ".", color="k", ms=1.8, alpha=0.7, label=f"{len(uv)} samples")
    if inside is not None:
        _draw(ax, inside, color="#ff8c00", lw=1.2, ls=":", label="confident band, inner edge")
    if outside is not None:
        _draw(ax, outside, color="#ff66cc", lw=1.2, ls=":", label="confident band, outer edge")
    if boundary is not None:
        _draw(ax, boundary, color="r", lw=1.8, label="estimated boundary")
    if truth is not None:
        _draw(ax, truth.geometry, color="w", lw=1.3, ls="--", label="true boundary")
    ax.legend(loc="upper right", fontsize=7, framealpha=0.75)
    if sd is not None:
        ax2 = axes[0][1]
        plot_map(ax2, ws, sd, title="posterior sigma", cmap="cividis", colorbar_label="sigma")
        ax2.plot(uv[:, 0] * 1e3, uv[:, 1] * 1e3, ".", color="w", ms=1.5, alpha=0.7)
        if boundary is not None:
            _draw(ax2, boundary, color="r", lw=1.4)
    for a in axes[0]:
        a.set_xlabel("u (mm)")
        a.set_ylabel("v (mm)")
    out.append(("Maps in tissue millimetres (u, v in the registered tissue plane).", _png(fig)))
    if history:
        fig, ax = subplots(figsize=(6.5, 3.0), constrained_layout=True)
        n, a = zip(*history, strict=True)
        ax.plot(n, a, "o-", ms=3)
        ax.set_xlabel("measurements")
        ax.set_ylabel("mm²")
        ax.set_ylim(bottom=0)
        ax.set_title("expected misclassified area after each batch", fontsize=10)
        out.append(("Expected misclassified area over the run.", _png(fig)))
    return out


def _history(store: SessionStore, session_id: str, spec: RunSpec) -> list[tuple[int, float]]:
    """The expected misclassified area (mm^2) after each complete batch, replayed."""
    from palpate.live.state import SnapshotSource

    src = SnapshotSource(store.path, session_id)
    try:
        snap = src.snapshot()
    finally:
        src.close()
    return [(int(h["n"]), float(h["area_mm2"])) for h in snap.get("history") or []]


def report_html(store: SessionStore, session_id: str) -> str:
    """The report of ``session_id`` as one HTML document (see the module docstring)."""
    info = store.info(session_id)
    rows = store.rows(session_id)
    events = store.events(session_id)
    if info.kind not in ("adaptive", "raster"):
        raise StoreError(f"session {session_id} is a {info.kind!r} session; a report covers adaptive and raster runs")
    spec = RunSpec.from_dict(info.spec)
    ws = spec.workspace()
    _, truth = build_tissue(spec.tissue, ws, store)
    uv = np.array([[r.u, r.v] for r in rows], dtype=np.float64).reshape(-1, 2)
    valid = np.array([r.valid for r in rows], dtype=bool)
    summary: list[tuple[str, Any]] = []
    boundary = inside = outside = None
    sd: F64 | None = None
    metrics: dict[str, float] | None = None
    history: list[tuple[int, float]] = []
    if info.kind == "adaptive":
        sess = replay(store, session_id)
        mu = np.asarray(sess.mean_for_level(), dtype=np.float64)
        sd = np.asarray(sess.gp.grid_std, dtype=np.float64)
        history = _history(store, session_id, spec)
        try:
            h = sess.level()
            boundary = sess.region()
            summary.append(("boundary level", f"{h:.4g}"))
            summary.append(("estimated area", f"{boundary.area * 1e4:.3f} cm² ({boundary.area * 1e6:.1f} mm²)"))
            ema = expected_misclassified_area(mu, sd, h, ws.cell_area)
            summary.append(("expected misclassified area", f"{ema * 1e6:.1f} mm²"))
            try:
                cs = sess.confident_sets(rng=0)
                inside, outside = cs.inside, box(*ws.bounds).difference(cs.outside)
                summary.append(("margin (band area)", f"{cs.margin.area * 1e6:.1f} mm² at {100 * (1 - cs.delta):.0f} % (z = {cs.z:.2f})"))
                summary.append(("confidently inside", f"{cs.inside.area * 1e6:.1f} mm²"))
            except (PalpateError, ValueError, np.linalg.LinAlgError) as exc:
                summary.append(("margin", f"not computed ({exc})"))
            if truth is not None:
                metrics = sess.metrics(truth).to_dict()
        except NoContrastError as exc:
            summary.append(("boundary", f"not estimated ({exc})"))
    else:
        from palpate.gpas.boundary import evaluate
        from palpate.runs.maps import delaunay_map, map_region

        ok = valid & np.isfinite([np.nan if r.value is None else r.value for r in rows])
        vals = np.array([r.value for r in rows], dtype=object)[ok].astype(np.float64)
        mu = delaunay_map(uv[ok], vals, ws)
        boundary = map_region(mu, ws, spec.session.level.alpha)
        summary.append(("estimated area", f"{boundary.area * 1e4:.3f} cm² ({boundary.area * 1e6:.1f} mm²)"))
        if truth is not None:
            metrics = evaluate(boundary, truth, ws).to_dict()
    # measurements, path, time
    path = float(np.sum(np.linalg.norm(np.diff(uv, axis=0), axis=1))) if len(uv) > 1 else 0.0
    t_robot = (rows[-1].t - rows[0].t) if len(rows) > 1 else 0.0
    t_start = info.created
    t_end = max((t for t, k, _ in events if k in ("complete", "interrupted")), default=events[-1][0] if events else info.created)
    measures = [
        ("measurements", f"{len(rows)} ({int(valid.sum())} told to the model, {int((~valid).sum())} kept but not told)"),
        ("path length (tissue plane)", f"{path * 1e3:.1f} mm"),
        ("time (robot clock, first to last sample)", f"{t_robot:.1f} s"),
        ("wall-clock", f"{_utc(t_start)} to {_utc(t_end)} ({t_end - t_start:.1f} s)"),
    ]
    params = [
        ("protocol", spec.protocol),
        ("region", f"{spec.width * 1e3:.1f} x {spec.height * 1e3:.1f} mm, grid {spec.nx} x {spec.ny}"),
        ("algorithm", f"{spec.session.algorithm} (alpha {spec.session.level.alpha}, batch {spec.session.batch_size}, "
                      f"{spec.session.n_initial} initial, {spec.session.iterations} iterations)"),
        ("indentation / speed / spacing", f"{spec.depth * 1e3:.2f} mm / {spec.speed * 1e3:.2f} mm/s / {spec.spacing * 1e3:.2f} mm"),
        ("tissue", json.dumps(spec.tissue.to_dict(), sort_keys=True)),
        ("safety limits", json.dumps(spec.limits.to_dict(), sort_keys=True)),
    ]
    seeds = [
        ("session seed", spec.session.seed),
        ("probe seed", spec.probe.seed),
        ("robot seed", spec.robot.seed),
    ]
    provenance = [
        ("session", info.id),
        ("status", info.status + (f" ({info.reason})" if info.reason else "")),
        ("palpate version", palpate_version()),
        ("code hash", info.code_hash),
        ("robot", f"{spec.robot.url} {json.dumps(spec.robot.to_dict(), sort_keys=True)}"),
        ("probe", "simulated tissue probe (a sensor reading the simulated phantom)" if spec.probe.simulated
         else f"{spec.probe.url} (calibration: {spec.probe.calibration or 'nominal'}; F_max "
              f"{'not checked' if spec.limits.max_force is None else format(spec.limits.max_force, '.3f') + ' N'})"),
        ("registered plane", "yes" if info.plane else "no"),
    ]
    if info.plane and "residual" in info.plane:
        provenance.append(("registration residual", f"{float(info.plane['residual']) * 1e3:.3f} mm"))
    faults = [(t, k, m) for t, k, m in events if k in FAULT_EVENTS]
    fault_rows = "".join(
        f"<tr><td>{html.escape(_utc(t))}</td><td>{html.escape(k)}</td><td>{html.escape(m)}</td></tr>" for t, k, m in faults
    ) or "<tr><td colspan='3'>none</td></tr>"
    figs = _figures(ws, mu, sd, uv, boundary=boundary, inside=inside, outside=outside, truth=truth, history=history)
    fig_html = "".join(f"<figure><img alt='{html.escape(c)}' src='{u}'><figcaption>{html.escape(c)}</figcaption></figure>" for c, u in figs)
    metric_html = ""
    if metrics is not None:
        nice = [(k.replace("_", " "), f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else v) for k, v in metrics.items()]
        metric_html = "<h2>Error against the known tumor</h2>" + _table(nice)
    title = f"palpate session {info.id}"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>
body {{ font-family: system-ui, sans-serif; max-width: 1200px; margin: 20px auto; padding: 0 16px; color: #1d2330; }}
h1 {{ font-size: 22px; }} h2 {{ font-size: 17px; margin-top: 26px; border-bottom: 1px solid #ddd; }}
table {{ border-collapse: collapse; font-size: 14px; }} th, td {{ text-align: left; padding: 3px 12px 3px 0; vertical-align: top; }}
th {{ font-weight: 600; color: #444; }} figure {{ margin: 10px 0; }} img {{ max-width: 100%; }}
figcaption {{ font-size: 13px; color: #555; }} .grid {{ display: grid; grid-template-columns: 1fr 1fr; gap: 18px; }}
</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{html.escape(info.kind)} run, {html.escape(info.status)}; written {_utc(_dt.datetime.now(tz=_dt.UTC).timestamp())}.</p>
{fig_html}
<div class="grid"><div><h2>Result</h2>{_table(summary)}</div><div><h2>Measurements</h2>{_table(measures)}</div></div>
{metric_html}
<h2>Faults and safe stops</h2><table><tr><th>time</th><th>event</th><th>detail</th></tr>{fault_rows}</table>
<div class="grid"><div><h2>Parameters</h2>{_table(params)}</div><div><h2>Seeds and provenance</h2>{_table(seeds + provenance)}</div></div>
</body></html>
"""


def write_report(store: SessionStore, session_id: str, path: str | os.PathLike[str]) -> Path:
    """Write the report of ``session_id`` to ``path`` (one HTML file); returns the path."""
    out = Path(path)
    text = report_html(store, session_id)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out
