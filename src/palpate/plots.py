"""Figures: stiffness maps with samples and boundaries, sigma maps, convergence curves.

Needs matplotlib (the ``[plot]`` extra); imported only when a figure is drawn.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from shapely.geometry.base import BaseGeometry

from palpate.errors import ConfigError
from palpate.geometry import Shape, Workspace

if TYPE_CHECKING:
    from palpate.gpas.session import Session

__all__ = ["plot_session", "plot_map", "plot_convergence", "plot_error_time", "subplots"]


def subplots(nrows: int = 1, ncols: int = 1, **kw: Any) -> tuple[Any, Any]:
    """A figure and its axes, like ``pyplot.subplots`` but drawn on its own Agg canvas:
    matplotlib's global backend and pyplot's figure registry are never touched (a
    notebook's backend stays what it was), and the figure is freed with its last
    reference. Raises ``ConfigError`` without matplotlib (the ``[plot]`` extra)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError("figures need matplotlib: pip install 'palpate[plot]'") from exc
    sub = {k: kw.pop(k) for k in ("sharex", "sharey", "squeeze", "subplot_kw", "gridspec_kw") if k in kw}
    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **sub)


def _draw_geometry(ax: Any, geom: BaseGeometry, **kw: Any) -> None:
    if geom is None or geom.is_empty:
        return
    polys = getattr(geom, "geoms", [geom])
    first = True
    for g in polys:
        if g.geom_type != "Polygon":
            continue
        rings = [g.exterior, *g.interiors]
        for r in rings:
            x, y = np.asarray(r.coords).T
            ax.plot(x * 1e3, y * 1e3, label=kw.get("label") if first else None, **{k: v for k, v in kw.items() if k != "label"})
            first = False


def plot_map(
    ax: Any,
    workspace: Workspace,
    values: NDArray[np.float64],
    *,
    title: str = "",
    cmap: str = "viridis",
    colorbar_label: str = "",
) -> Any:
    """Draw a grid map (N,) on ``ax`` in millimetres; returns the image."""
    x0, y0, x1, y1 = workspace.bounds
    im = ax.imshow(
        np.asarray(values).reshape(workspace.ny, workspace.nx),
        origin="lower",
        extent=(x0 * 1e3, x1 * 1e3, y0 * 1e3, y1 * 1e3),
        cmap=cmap,
        aspect="equal",
    )
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    if title:
        ax.set_title(title, fontsize=10)
    cb = ax.figure.colorbar(im, ax=ax, shrink=0.8)
    if colorbar_label:
        cb.set_label(colorbar_label)
    return im


def plot_session(
    session: Session,
    path: str | Path,
    *,
    truth: Shape | None = None,
    title: str = "",
    extra_regions: Mapping[str, BaseGeometry] | None = None,
) -> Path:
    """Write a two-panel figure (stiffness mean with samples and boundaries; sigma).

    The left panel is the thesis's Figure 3.1/3.2: the GP mean, the measured points in
    visiting order, the estimated boundary ``{mu = h}`` and, when known, the true tumor.
    Returns the path written (PNG, PDF or SVG by its suffix).
    """
    ws = session.workspace
    fig, axes = subplots(1, 2, figsize=(12, 3.9), constrained_layout=True)
    mu = session.posterior().mean
    plot_map(axes[0], ws, mu, title="stiffness mean and samples", colorbar_label="mean")
    X = session.visited
    axes[0].plot(X[:, 0] * 1e3, X[:, 1] * 1e3, "-", color="w", lw=0.4, alpha=0.5, label="probe path")
    axes[0].plot(X[:, 0] * 1e3, X[:, 1] * 1e3, ".", color="k", ms=3, label=f"{len(X)} samples")
    try:
        est = session.region()
    except Exception:  # no contrast yet: draw without a boundary
        est = None
    if est is not None:
        _draw_geometry(axes[0], est, color="r", lw=1.4, label="estimated boundary")
        _draw_geometry(axes[1], est, color="r", lw=1.2)
    if truth is not None:
        _draw_geometry(axes[0], truth.geometry, color="w", lw=1.2, ls="--", label="true boundary")
        _draw_geometry(axes[1], truth.geometry, color="w", lw=1.0, ls="--")
    for i, (name, geom) in enumerate((extra_regions or {}).items()):
        _draw_geometry(axes[0], geom, color=("orange", "cyan", "magenta")[i % 3], lw=0.9, ls=":", label=name)
    axes[0].legend(loc="upper right", fontsize=7, framealpha=0.7)
    plot_map(axes[1], ws, session.gp.grid_std, title="posterior sigma", cmap="magma", colorbar_label="sigma")
    if title:
        fig.suptitle(title, fontsize=11)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    return out


def plot_convergence(
    curves: Mapping[str, Sequence[Sequence[float]]],
    path: str | Path,
    *,
    title: str = "",
    ylabel: str = "symmetric difference (% of search area)",
    panels: Mapping[str, Mapping[str, Sequence[Sequence[float]]]] | None = None,
) -> Path:
    """Error against iteration, mean +- standard error over trials, one line per method.

    ``curves`` maps a method to trials x iterations; ``panels`` draws several such
    groups side by side (Figure 3.3: one panel per noise level).
    """
    groups = panels if panels is not None else {title: curves}
    fig, axes = subplots(1, len(groups), figsize=(5.2 * len(groups), 3.8), constrained_layout=True, squeeze=False)
    for ax, (gname, group) in zip(axes[0], groups.items(), strict=True):
        for name, trials in group.items():
            a = np.asarray(trials, dtype=np.float64)
            m = np.nanmean(a, axis=0)
            se = np.nanstd(a, axis=0, ddof=1) / np.sqrt(max(1, a.shape[0])) if a.shape[0] > 1 else np.zeros_like(m)
            it = np.arange(len(m))
            ax.plot(it, m, marker="o", ms=3, label=name)
            ax.fill_between(it, m - se, m + se, alpha=0.2)
        ax.set_xlabel("iteration (0 = initial design)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        if gname:
            ax.set_title(gname, fontsize=10)
        ax.legend(fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    return out


def plot_error_time(
    panels: Mapping[str, Mapping[str, Sequence[Sequence[tuple[float, float]]]]],
    path: str | Path,
    *,
    ylabel: str = "symmetric difference (% of search area)",
) -> Path:
    """Error against robot time, one panel per phantom and one colour per method.

    ``panels`` maps a panel title (a phantom) to ``{method: trials}``, each trial a
    sequence of ``(robot time s, error %)`` points in time order; every trial is drawn,
    the methods' final points marked: how long the robot must palpate for an error.
    """
    fig, axes = subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), constrained_layout=True, squeeze=False)
    colours = ["C0", "C1", "C2", "C3", "C4", "C5", "C6"]
    for ax, (title, group) in zip(axes[0], panels.items(), strict=True):
        for k, (name, trials) in enumerate(group.items()):
            c = colours[k % len(colours)]
            for j, trial in enumerate(trials):
                pts = np.asarray(trial, dtype=np.float64).reshape(-1, 2)
                if not len(pts):
                    continue
                ax.plot(pts[:, 0], pts[:, 1], color=c, lw=1.0, alpha=0.7, label=name if j == 0 else None)
                ax.plot(pts[-1, 0], pts[-1, 1], "o", color=c, ms=4)
        ax.set_xlabel("robot time (s)")
        ax.set_ylabel(ylabel)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.set_title(title, fontsize=10)
        ax.legend(fontsize=8)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=130)
    return out
