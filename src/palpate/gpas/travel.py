"""Travel-aware batches: the batch and the path the probe will slide, chosen together.

On a robot the probe slides in contact between the selected points and every
along-path sample is told to the GP, so a point's worth is that of the whole segment
that reaches it, and its cost is the robot time of that segment.
:func:`select_travel_batch` grows an open path from the probe's position one point at a
time; each step it takes, among the acquisition's best ``candidates`` points, the one
with the most value per second of robot time:

``score(c) = [eta * sum_{s in segment e -> c} g(s) + g(c)] / (|c - e| / speed + overhead_s)``

where ``e`` is the path's end so far, the ``s`` are the samples the probe takes every
``spacing`` along the segment (those within ``spacing`` of the region's border count for
nothing: positioning error may put them outside it), and ``g(x) = max(0, a(x) - a_k)`` is the acquisition's
excess over the ``k``-th best candidate's score (``k = candidates``): a sample is worth
what the acquisition would pay to put a point there, in its own units. ``eta = along *
spacing / lengthscale`` counts one effective sample per lengthscale of path.

After each pick, the chosen segment's samples are fantasized with variance-only updates
(the mean is unchanged, as in :func:`palpate.gpas.planning.select_batch`), so the next
step's acquisition sees them. The updates use the local approximation ``cov(a, b) ~
s(a) s(b) rho(a - b)`` (the posterior std times the kernel's correlation) over a window
of three lengthscales around each sample, with the samples snapped to grid nodes: an
exact sequential conditioning under that covariance, at a cost independent of how many
samples the GP already holds (exact before any data, tested against the GP's own
fantasy).

The chosen order is the path, shortened by 2-opt reversals (:func:`two_opt`) where
they help.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError
from palpate.geometry import Workspace, as_points
from palpate.gp.protocol import GridModel
from palpate.gpas.acquisition import Acquisition
from palpate.gpas.planning import Batch, Tour, safe_argmax
from palpate.paths import path_length

__all__ = ["TravelCost", "select_travel_batch", "segment_samples", "two_opt"]

F64 = NDArray[np.float64]

#: Window radius of the local updates, in (largest) lengthscales.
WINDOW_LENGTHSCALES = 3.0


@dataclass(frozen=True)
class TravelCost:
    """The robot's time model: sliding ``speed`` m/s, one sample every ``spacing`` m,
    and ``overhead_s`` seconds per selected point (the turn, the settle, and the price
    that keeps the rule from taking a crowd of neighbours for free)."""

    speed: float = 5e-3
    spacing: float = 1e-3
    overhead_s: float = 1.0

    def __post_init__(self) -> None:
        for name in ("speed", "spacing"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"TravelCost.{name} must be a positive number (SI units); got {v!r}")
        if not (isinstance(self.overhead_s, int | float) and math.isfinite(self.overhead_s) and self.overhead_s >= 0):
            raise ConfigError(f"TravelCost.overhead_s must be a non-negative number of seconds; got {self.overhead_s!r}")

    def seconds(self, length: float, points: int) -> float:
        """Robot time of ``length`` m of sliding through ``points`` selected points."""
        return length / self.speed + points * self.overhead_s


def segment_samples(a: F64, b: F64, spacing: float) -> F64:
    """The fantasized samples (m, 2) of the slide from ``a`` (excluded) to ``b``
    (included): the segment divided evenly into the fewest steps of at most ``spacing``
    (the probe's own samples, :func:`palpate.robot.safety.slide_points`, are as many
    or one more, ``spacing`` apart)."""
    d = float(np.linalg.norm(b - a))
    n = max(1, math.ceil(d / spacing - 1e-9))
    t = np.arange(1, n + 1) / n
    return a[None, :] + t[:, None] * (b - a)[None, :]


_scratch = threading.local()


def _rows_buffer(n_grid: int, *, grow: bool = False) -> F64:
    """A zeroed (rows, ``n_grid``) buffer for the fantasy's factor rows, reused between
    batches of the same thread (a fresh 20 MB array costs more in page faults than the
    whole batch's arithmetic); ``grow`` doubles it, keeping its rows."""
    buf = getattr(_scratch, "buf", None)
    used = getattr(_scratch, "used", 0)
    if buf is None or buf.shape[1] != n_grid:
        buf, used = np.zeros((256, n_grid)), 0
    elif grow:
        buf, used = np.vstack([buf, np.zeros_like(buf)]), 0
    else:
        buf[:used] = 0.0
        used = 0
    _scratch.buf = buf
    _scratch.used = len(buf) if grow else used
    return buf


class _LocalFantasy:
    """Variance-only conditioning of the grid under ``cov(a, b) = s(a) s(b) rho(a - b)``,
    each sample acting on a window of grid points around it."""

    def __init__(self, gp: GridModel, workspace: Workspace) -> None:
        self.ws = workspace
        self.nx, self.ny = workspace.nx, workspace.ny
        x0, y0, _, _ = workspace.bounds
        self.x0, self.y0 = x0, y0
        self.dx, self.dy = workspace.width / self.nx, workspace.height / self.ny
        self.kernel = gp.hyper.make_kernel()
        ls = gp.hyper.lengthscale
        self.ls = float(max(ls) if isinstance(ls, tuple | list) else ls)
        r = WINDOW_LENGTHSCALES * self.ls
        self.rx, self.ry = int(math.ceil(r / self.dx)), int(math.ceil(r / self.dy))
        self.s0 = np.sqrt(np.maximum(np.asarray(gp.grid_variance, dtype=np.float64), 0.0))
        self.var = self.s0 ** 2
        self.noise2 = max((gp.hyper.noise_std * gp.scale) ** 2, 1e-12 * float(self.var.max() + 1e-300))
        self.grid = np.asarray(workspace.grid)
        self.rows = _rows_buffer(len(self.var))
        self.m = 0

    def node(self, x: F64) -> int:
        """The grid index of the cell holding ``x`` (2,) m (:meth:`nodes` for one point,
        in scalar arithmetic: the same truncation, without the array overhead)."""
        ix = min(max(int((float(x[0]) - self.x0) / self.dx), 0), self.nx - 1)
        iy = min(max(int((float(x[1]) - self.y0) / self.dy), 0), self.ny - 1)
        return iy * self.nx + ix

    def nodes(self, P: F64) -> NDArray[np.intp]:
        """The grid indices (m,) of the cells holding ``P`` (m, 2) m."""
        ix = np.clip(((P[:, 0] - self.x0) / self.dx).astype(np.intp), 0, self.nx - 1)
        iy = np.clip(((P[:, 1] - self.y0) / self.dy).astype(np.intp), 0, self.ny - 1)
        return iy * self.nx + ix

    def window(self, j: int) -> NDArray[np.intp]:
        iy, ix = divmod(j, self.nx)
        xs = np.arange(max(0, ix - self.rx), min(self.nx, ix + self.rx + 1))
        ys = np.arange(max(0, iy - self.ry), min(self.ny, iy + self.ry + 1))
        return (ys[:, None] * self.nx + xs[None, :]).ravel()

    def add(self, x: F64) -> None:
        """Condition on one noisy sample at the grid node of ``x`` (2,) m (samples are
        snapped to nodes, so the updates stay one consistent conditioning)."""
        j = self.node(x)
        win = self.window(j)
        if self.m >= len(self.rows):
            self.rows = _rows_buffer(len(self.var), grow=True)
        sx = self.s0[j]
        c = self.s0[win] * sx * self.kernel(self.grid[win], self.grid[j][None, :])[:, 0]
        wx = self.rows[: self.m, j]
        nz = np.flatnonzero(wx)
        if len(nz):
            c = c - self.rows[np.ix_(nz, win)].T @ wx[nz]
        d = math.sqrt(float(self.var[j]) + self.noise2)
        row = c / d
        self.rows[self.m, win] = row
        self.var[win] = np.maximum(self.var[win] - row * row, 0.0)
        self.m += 1
        _scratch.used = max(getattr(_scratch, "used", 0), self.m)



def select_travel_batch(
    gp: GridModel,
    acquisition: Acquisition,
    level: float,
    size: int,
    *,
    workspace: Workspace,
    start: F64 | None,
    cost: TravelCost | None = None,
    allowed: NDArray[np.bool_] | None = None,
    candidates: int = 64,
    along: float = 1.0,
) -> tuple[Batch, Tour]:
    """A batch of ``size`` grid candidates and the open path from ``start`` (2,) m (the
    lower-left corner when None) through them, chosen together (module docstring).

    ``acquisition`` and ``level`` rank the ``candidates`` points a step may end at;
    ``along`` weighs the along-path samples against the point itself (1: one effective
    sample per lengthscale of path);
    ``allowed`` (N,) masks candidates that may be chosen. Returns the
    :class:`~palpate.gpas.planning.Batch` (no reusable fantasy: the along-path samples
    are told with the points) and its :class:`~palpate.gpas.planning.Tour`.
    """
    if gp.grid is None:
        raise ConfigError("select_travel_batch needs a GP with a candidate grid")
    N = gp.n_grid
    if N != workspace.nx * workspace.ny:
        raise ConfigError(f"the GP's grid has {N} points but the workspace {workspace.nx} x {workspace.ny}")
    if not (isinstance(size, int | np.integer) and size >= 1):
        raise ConfigError(f"batch size must be an integer >= 1; got {size!r}")
    if not (isinstance(candidates, int | np.integer) and candidates >= 1):
        raise ConfigError(f"candidates must be an integer >= 1; got {candidates!r}")
    cost = cost or TravelCost()
    mask = np.ones(N, dtype=bool) if allowed is None else np.asarray(allowed, dtype=bool).copy()
    if size > int(mask.sum()):
        raise ConfigError(f"batch size {size} exceeds the {int(mask.sum())} candidates that may still be chosen")
    s = np.array(workspace.origin, dtype=np.float64) if start is None else as_points(start, name="start")[0]
    mu = np.asarray(gp.grid_mean, dtype=np.float64)
    scale = gp.scale
    fan = _LocalFantasy(gp, workspace)
    eta = along * min(1.0, cost.spacing / fan.ls)
    grid = np.asarray(gp.grid)
    end = s
    chosen: list[int] = []
    for _ in range(size):
        everywhere = acquisition(mu, np.sqrt(fan.var), level=level, scale=scale)
        finite = np.isfinite(everywhere)
        scores = np.where(mask & finite, everywhere, -np.inf)
        k = min(int(candidates), int(np.isfinite(scores).sum()))
        if k < 1:
            safe_argmax(scores, mask)  # raises NumericalFailure: nothing finite to choose
        top = np.argpartition(-scores, k - 1)[:k]
        threshold = float(scores[top].min())
        gain = np.maximum(np.where(finite, everywhere, -np.inf) - threshold, 0.0)
        value, dist = _segment_values(end, grid[top], gain, fan, cost.spacing, eta)
        t = dist / cost.speed + cost.overhead_s
        ratio = np.where(t > 0, value / np.where(t > 0, t, 1.0), value * 1e12)
        best_i = int(top[int(np.argmax(ratio))])
        for p in segment_samples(end, grid[best_i], cost.spacing):
            fan.add(p)
        chosen.append(best_i)
        mask[best_i] = False
        end = grid[best_i]
    idx = np.asarray(chosen, dtype=np.intp)
    order = two_opt(np.asarray(grid[idx]), s)
    idx = idx[order]
    pts = np.asarray(grid[idx])
    batch = Batch(points=pts, indices=idx, fantasy=None)
    return batch, Tour(np.arange(len(idx), dtype=np.intp), pts, s, path_length(pts, start=s))


def _segment_values(end: F64, targets: F64, gain: F64, fan: _LocalFantasy, spacing: float,
                    eta: float) -> tuple[F64, F64]:
    """For each target (k, 2): the gain of sliding there from ``end`` (``eta`` times the
    gains at the along-path samples, the segment divided evenly into steps of at most
    ``spacing``, plus the target's own) and the distance (k,) m. Along-path samples
    within ``spacing`` of the region's border count for nothing: a robot's positioning
    error can put them outside it, where they are not told (a path hugging the border
    could otherwise leave a batch without a valid sample)."""
    delta = targets - end[None, :]
    dist = np.hypot(delta[:, 0], delta[:, 1])
    n = np.maximum(1, np.ceil(dist / spacing - 1e-9).astype(np.intp))
    owner = np.repeat(np.arange(len(targets)), n)
    first = np.concatenate([[0], np.cumsum(n)[:-1]])
    step = np.arange(len(owner)) - first[owner] + 1
    frac = step / n[owner]
    pts = end[None, :] + frac[:, None] * delta[owner]
    g = gain[fan.nodes(pts)]
    x0, y0, x1, y1 = fan.ws.bounds
    near_edge = (pts[:, 0] < x0 + spacing) | (pts[:, 0] > x1 - spacing) | (pts[:, 1] < y0 + spacing) | (pts[:, 1] > y1 - spacing)
    last = first + n - 1
    g = np.where(near_edge & (np.arange(len(g)) != last[owner]), 0.0, g)
    along = np.add.reduceat(g, first) - g[last]
    return eta * along + g[last] + 1e-12, dist


def two_opt(points: F64, start: F64, *, rounds: int = 20) -> NDArray[np.intp]:
    """An order (k,) of ``points`` (k, 2) for the open path from ``start`` (2,): the
    given order improved by 2-opt reversals until none shortens it (or ``rounds``)."""
    P = np.vstack([start[None, :], points])
    D = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1]).tolist()
    seq = list(range(1, len(P)))
    k = len(seq)

    def d(a: int, b: int) -> float:
        return D[a][b]

    for _ in range(rounds):
        better = False
        for i in range(k - 1):
            a = 0 if i == 0 else seq[i - 1]
            for j in range(i + 1, k):
                b, c = seq[i], seq[j]
                after = seq[j + 1] if j + 1 < k else None
                old = d(a, b) + (d(c, after) if after is not None else 0.0)
                new = d(a, c) + (d(b, after) if after is not None else 0.0)
                if new < old - 1e-12:
                    seq[i : j + 1] = seq[i : j + 1][::-1]
                    better = True
        if not better:
            break
    return np.asarray(seq, dtype=np.intp) - 1
