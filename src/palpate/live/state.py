"""JSON snapshots of a stored palpation session, for the live page.

A :class:`SnapshotSource` reads the session log through its own read-only connection
(it never writes) and returns a JSON-friendly dict: the samples and the probe's path in
tissue millimetres, the robot's last measured position, the posterior mean and sigma
maps on the workspace grid (at most ``max_grid`` points a side), the estimated boundary
and a pointwise 95 % band as polygons, the batch being visited and its tour, the
expected misclassified area after each batch, the session's status, the fault and every
safe stop. The posterior is rebuilt incrementally from the log (the same tells in the
same order as :func:`palpate.runs.runner.replay`), one complete batch at a time, so the
cost of a poll is one query while nothing changed and one ``tell`` per new batch.

A snapshot is built by one thread only (the store's connection belongs to its thread).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from palpate.errors import NoContrastError, PalpateError
from palpate.geometry import Workspace
from palpate.gpas.boundary import region
from palpate.gpas.confidence import expected_misclassified_area
from palpate.gpas.session import Session
from palpate.robot.safety import slide_points
from palpate.runs.runner import RunSpec
from palpate.runs.store import MeasurementRow, SessionStore

__all__ = ["SnapshotSource", "geometry_rings", "BAND_Z"]

F64 = NDArray[np.float64]

#: The pointwise band's multiplier on sigma (two-sided 95 %).
BAND_Z = 1.959963984540054


def geometry_rings(geom: BaseGeometry | None, *, scale: float = 1e3) -> list[list[list[float]]]:
    """The rings (exteriors and holes) of a (Multi)Polygon as ``[[x, y], ...]`` lists,
    scaled (metres to millimetres by default)."""
    if geom is None or geom.is_empty:
        return []
    out: list[list[list[float]]] = []
    parts = getattr(geom, "geoms", [geom])
    for g in parts:
        if g.geom_type == "Polygon":
            rings = [g.exterior, *g.interiors]
        elif g.geom_type in ("LineString", "LinearRing"):
            rings = [g]
        else:
            out.extend(geometry_rings(g, scale=scale))
            continue
        for r in rings:
            xy = np.asarray(r.coords, dtype=np.float64)[:, :2] * scale
            out.append(np.round(xy, 4).tolist())
    return out


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class SnapshotSource:
    """Snapshots of session ``session_id`` in the log at ``store_path``.

    ``max_grid``: the maps are sent on the workspace grid, strided down to at most this
    many points along each axis.
    """

    def __init__(self, store_path: str | os.PathLike[str], session_id: str, *, max_grid: int = 100) -> None:
        self.store_path = store_path
        self.session_id = session_id
        self.max_grid = int(max_grid)
        self._store: SessionStore | None = None
        self._key: tuple[Any, ...] | None = None
        self._snap: dict[str, Any] | None = None
        self._sess: Session | None = None
        self._spec: RunSpec | None = None
        self._told = 0  # rows consumed by complete, told batches
        self._plan: dict[str, Any] | None = None
        self._model: dict[str, Any] | None = None
        self._history: list[dict[str, float]] = []
        self._truth: list[list[list[float]]] = []
        self._rows: list[MeasurementRow] = []  # the log's rows read so far (it only grows)
        self._cols: dict[str, list[Any]] = {"u": [], "v": [], "value": [], "valid": []}

    # --- the log ---------------------------------------------------------------------
    def _open(self) -> SessionStore:
        if self._store is None:
            self._store = SessionStore.open_readonly(self.store_path)
        return self._store

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None

    def data_version(self) -> int:
        """SQLite's ``data_version`` of this connection: it changes when another connection
        (the run) committed to the log (one cheap statement)."""
        return int(self._open().db.execute("PRAGMA data_version").fetchone()[0])

    def count(self) -> tuple[int, str, int]:
        """(measurements, status, events): what changes when the log does (cheap)."""
        db = self._open().db
        n = db.execute("SELECT COUNT(*) FROM measurements WHERE session_id = ?", (self.session_id,)).fetchone()[0]
        r = db.execute("SELECT status FROM sessions WHERE id = ?", (self.session_id,)).fetchone()
        e = db.execute("SELECT COUNT(*) FROM events WHERE session_id = ?", (self.session_id,)).fetchone()[0]
        return int(n), "" if r is None else str(r[0]), int(e)

    # --- snapshots -------------------------------------------------------------------
    def snapshot(self, *, model: bool = True) -> dict[str, Any]:
        """The current snapshot (the cached one when the log has not changed).

        ``model=False`` skips bringing the posterior up to date (the maps and boundary of
        the last computed batch are sent), for a fast first push of a new sample.
        """
        key = (*self.count(), model)
        if self._snap is not None and key == self._key:
            return self._snap
        store = self._open()
        info = store.info(self.session_id)
        rows = self._read_rows(store, key[0])
        events = store.events(self.session_id)
        snap: dict[str, Any] = {
            "session": self.session_id,
            "kind": info.kind,
            "status": info.status,
            "reason": info.reason,
            "code_hash": info.code_hash,
            "n": len(rows),
            "t_wall": time.time(),
        }
        snap.update(self._samples(rows))
        snap.update(self._state(info.status, info.reason, events, rows))
        if info.kind in ("adaptive", "raster"):
            spec = self._spec or RunSpec.from_dict(info.spec)
            self._spec = spec
            ws = spec.workspace()
            x0, y0, x1, y1 = ws.bounds
            snap["workspace_mm"] = [x0 * 1e3, y0 * 1e3, x1 * 1e3, y1 * 1e3]
            if not self._truth and spec.tissue.kind == "sigmoid":
                self._truth = geometry_rings(spec.tissue.tumor(ws).geometry)
            snap["truth"] = self._truth
            if info.kind == "adaptive":
                if model:
                    self._advance(spec, rows)
                snap["model"] = self._model
                snap["plan"] = self._plan
                snap["history"] = list(self._history)
        self._key = key
        self._snap = snap
        return snap

    def _read_rows(self, store: SessionStore, n: int) -> list[MeasurementRow]:
        """The session's rows (at least ``n``): only those not read yet come from the log."""
        start = self._rows[-1].seq + 1 if self._rows else 0
        new = store.rows(self.session_id, start=start)
        if (new and new[0].seq != start) or len(self._rows) + len(new) < n:  # not a log that only grew: read it all
            self._rows, new = [], store.rows(self.session_id)
            self._cols = {k: [] for k in self._cols}
        self._rows.extend(new)
        c = self._cols
        c["u"].extend(round(r.u * 1e3, 4) for r in new)
        c["v"].extend(round(r.v * 1e3, 4) for r in new)
        c["value"].extend(_num(r.value) for r in new)
        c["valid"].extend(bool(r.valid) for r in new)
        return list(self._rows)

    def _samples(self, rows: list[MeasurementRow]) -> dict[str, Any]:
        c = self._cols
        u, v, val, valid = list(c["u"]), list(c["v"]), list(c["value"]), list(c["valid"])
        last = rows[-1] if rows else None
        pos = None
        if last is not None:
            pos = {
                "u_mm": last.u * 1e3,
                "v_mm": last.v * 1e3,
                "xyz_mm": None if last.x is None else [last.x * 1e3, (last.y or 0.0) * 1e3, (last.z or 0.0) * 1e3],
                "depth_mm": None if last.depth is None else last.depth * 1e3,
                "t": last.t,
                "seq": last.seq,
            }
        return {"samples": {"u": u, "v": v, "value": val, "valid": valid}, "position": pos}

    def _state(self, status: str, reason: str, events: list[tuple[float, str, str]], rows: list[MeasurementRow]) -> dict[str, Any]:
        stops: list[dict[str, Any]] = [{"t": t, "message": m} for t, k, m in events if k == "safe_stop"]
        faulted = status == "interrupted" and bool(reason)
        robot = {
            "state": "FAULT" if faulted else {"running": "MOVING", "complete": "DONE", "created": "IDLE"}.get(status, status.upper()),
            "cause": reason if faulted else "",
        }
        last = rows[-1] if rows else None
        if faulted and reason.startswith("operator_"):
            probe_state = "RETRACTED" if any("retract done" in str(s["message"]) for s in stops) else "STOPPED"
        elif faulted and ("probe" in reason or "contact" in reason):
            probe_state = "FAULT"
        elif last is None:
            probe_state = "IDLE"
        elif last.valid:
            probe_state = "CONTACT"
        else:
            probe_state = "NO CONTACT"
        probe = {
            "state": probe_state,
            "value": None if last is None else _num(last.value),
            "deflection_um": None if last is None or last.deflection is None else last.deflection * 1e6,
        }
        return {
            "robot": robot,
            "probe": probe,
            "safe_stops": stops,
            "events": [{"t": t, "kind": k, "message": m[:300]} for t, k, m in events[-12:]],
        }

    # --- the posterior -----------------------------------------------------------------
    def _advance(self, spec: RunSpec, rows: list[MeasurementRow]) -> None:
        """Tell the session every complete batch it has not been told (as ``replay``)."""
        if self._sess is None:
            self._sess = Session(spec.workspace(), spec.session)
        sess = self._sess
        changed = self._model is None
        while not sess.done:
            plan = sess.ask()
            n_planned = len(slide_points(plan.points, spacing=spec.spacing, start=plan.start)[0])
            self._plan = {
                "iteration": plan.iteration,
                "kind": plan.kind,
                "points_mm": np.round(plan.points * 1e3, 4).tolist(),
                "start_mm": None if plan.start is None else (np.asarray(plan.start) * 1e3).tolist(),
                "tour_length_mm": plan.tour_length * 1e3,
                "n_planned": n_planned,
                "first_seq": self._told,
                "n_done": 0,
            }
            batch = [r for r in rows[self._told : self._told + n_planned] if r.iteration == plan.iteration]
            self._plan["n_done"] = len(batch)
            if len(batch) < n_planned:
                break
            good = [r for r in batch if r.valid]
            self._told += len(batch)
            if not good:
                break
            sess.tell(
                np.array([[r.u, r.v] for r in good]),
                np.array([r.value for r in good], dtype=np.float64),
                position=plan.points[-1],
                complete=True,
            )
            changed = True
            self._record_history(sess)
        if sess.done:
            self._plan = None
        if changed:
            self._model = self._maps(sess)

    def _record_history(self, sess: Session) -> None:
        try:
            h = sess.level()
        except NoContrastError:
            return
        post = sess.posterior()
        area = expected_misclassified_area(post.mean, post.sigma, h, sess.workspace.cell_area)
        self._history.append({"n": int(sess.n_measurements), "iteration": int(sess.iteration), "area_mm2": area * 1e6})

    def _maps(self, sess: Session) -> dict[str, Any] | None:
        ws: Workspace = sess.workspace
        if sess.n_measurements == 0:
            return None
        post = sess.posterior()
        mu = np.asarray(post.mean, dtype=np.float64)
        sd = np.asarray(post.sigma, dtype=np.float64)
        out: dict[str, Any] = {"iteration": int(sess.iteration), "n": int(sess.n_measurements)}
        sx = max(1, math.ceil(ws.nx / self.max_grid))
        sy = max(1, math.ceil(ws.ny / self.max_grid))
        xs, ys = ws.axes
        M = mu.reshape(ws.ny, ws.nx)[::sy, ::sx]
        S = sd.reshape(ws.ny, ws.nx)[::sy, ::sx]
        out["x_mm"] = np.round(xs[::sx] * 1e3, 4).tolist()
        out["y_mm"] = np.round(ys[::sy] * 1e3, 4).tolist()
        out["mean"] = np.round(M, 5).tolist()
        out["sigma"] = np.round(S, 5).tolist()
        try:
            h = sess.level()
            est = sess.region()
            inner = region(mu - BAND_Z * sd, ws, h)
            outer = region(mu + BAND_Z * sd, ws, h)
            out["level"] = float(h)
            out["boundary"] = geometry_rings(est)
            out["band_inner"] = geometry_rings(inner)
            out["band_outer"] = geometry_rings(outer)
            out["area_mm2"] = float(est.area * 1e6)
        except (NoContrastError, PalpateError, ValueError):
            out.update(level=None, boundary=[], band_inner=[], band_outer=[], area_mm2=None)
        return out
