"""The drift-aware model in a sliding session: each tell is one slide.

A sliding probe's baseline moves between slides (contacts) and creeps along them, as
on a recorded raster. :class:`SlideDrift` keeps what a :class:`~palpate.gpas.Session`
was told, slide by slide, fits :func:`palpate.gp.drift.fit_drift` on all slides so far
(the model, ``none``, ``offset`` or ``drift``, chosen by evidence) and gives the GP the
drift-corrected readings by replacing its targets (``GridModel.set_targets``: the points
and the factor stay). Where the evidence chooses no baseline, a GP that holds the
readings as told is left untouched, so the session equals one without the model.
"""

from __future__ import annotations

import time

import numpy as np
from numpy.typing import ArrayLike, NDArray

from palpate.gp.drift import DriftFit, DriftOptions, fit_drift
from palpate.gp.protocol import GridModel

__all__ = ["SlideDrift"]

F64 = NDArray[np.float64]


class SlideDrift:
    """The slides told to a session and the drift model fitted on them.

    ``options``: :class:`palpate.gp.drift.DriftOptions`. ``min_slides``: slides before
    the first fit (a baseline per slide needs others to be told apart from the map).
    """

    def __init__(self, options: DriftOptions | None = None, *, min_slides: int = 2) -> None:
        self.options = options or DriftOptions()
        self.min_slides = int(min_slides)
        self._points: list[F64] = []
        self._values: list[F64] = []
        self._order: list[NDArray[np.intp]] = []
        #: The last fit, or None before the first.
        self.fit: DriftFit | None = None
        #: Whether the GP holds drift-corrected targets now.
        self.corrected = False
        #: Seconds each refit took (the model's cost per batch).
        self.seconds: list[float] = []

    @property
    def n_slides(self) -> int:
        return len(self._points)

    def told(self, points: ArrayLike, values: ArrayLike, *, gp_points: ArrayLike | None = None,
             gp_values: ArrayLike | None = None) -> None:
        """One slide's samples, ``points`` (m, 2) m in the order slid, readings ``values``
        (m,); ``gp_points`` and ``gp_values``: the same samples in the order the GP stored
        them (a GP that reuses a fantasy may reorder a batch; default: as slid)."""
        P = np.asarray(points, dtype=np.float64).reshape(-1, 2).copy()
        v = np.asarray(values, dtype=np.float64).reshape(-1).copy()
        order = np.arange(len(v), dtype=np.intp)
        if gp_points is not None:
            G = np.asarray(gp_points, dtype=np.float64).reshape(-1, 2)
            gv = v if gp_values is None else np.asarray(gp_values, dtype=np.float64).reshape(-1)
            if not (np.array_equal(G, P) and np.array_equal(gv, v)):
                a = np.lexsort((v, P[:, 1], P[:, 0]))
                b = np.lexsort((gv, G[:, 1], G[:, 0]))
                order = np.empty(len(v), dtype=np.intp)
                order[b] = a  # GP row b[i] holds the sample slid as a[i]
        self._points.append(P)
        self._values.append(v)
        self._order.append(order)

    @property
    def values(self) -> F64:
        """Every reading (n,) as told, in the order told."""
        return np.concatenate(self._values) if self._values else np.empty(0)

    def refit(self, gp: GridModel) -> DriftFit | None:
        """Fit the model on every slide so far and give ``gp`` (told the same samples in
        the same order) the corrected readings; None (nothing changed) before
        ``min_slides`` slides or 10 samples."""
        y = self.values
        if self.n_slides < self.min_slides or len(y) < 10:
            return None
        t0 = time.perf_counter()
        P = np.vstack(self._points)
        slide = np.concatenate([np.full(len(p), k, dtype=np.intp) for k, p in enumerate(self._points)])
        fit = fit_drift(P, y, slide, options=self.options)
        starts = np.cumsum([0] + [len(v) for v in self._values[:-1]])
        to_gp = np.concatenate([s0 + o for s0, o in zip(starts, self._order, strict=True)])
        if fit.model == "none":
            if self.corrected:
                gp.set_targets(y[to_gp])
                self.corrected = False
        else:
            gp.set_targets(fit.corrected(y)[to_gp])
            self.corrected = True
        self.fit = fit
        self.seconds.append(time.perf_counter() - t0)
        return fit
