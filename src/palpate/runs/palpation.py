"""Adaptive palpation on a robot (thesis section 3.5).

An ask/tell :class:`~palpate.gpas.Session` whose batches are visited by sliding the probe
in contact between the points, every along-path sample (one per mm by default) told to
the GP with the planned ones. Every sample goes to ``sink`` (the session store commits
it) before it counts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from palpate.errors import RobotError
from palpate.geometry import Workspace
from palpate.gpas.session import Session
from palpate.probe.lag import place_at_filter_centre
from palpate.robot.safety import PalpationController, Sample, SampleSink

__all__ = ["adaptive_palpation", "batch_points", "AdaptiveResult"]

F64 = NDArray[np.float64]


def batch_points(controller: PalpationController, session: Session, *, spacing: float) -> tuple[F64, NDArray[np.intp], F64]:
    """The pending plan of ``session`` and its commanded sample points: (points (m, 2),
    waypoint tags (m,), plan points (k, 2)). The slide starts at the plan's start."""
    plan = session.ask()
    pts, tags = controller.slide_points(plan.points, spacing=spacing, start=plan.start)
    return pts, tags, plan.points


@dataclass
class AdaptiveResult:
    """What :func:`adaptive_palpation` did: all samples (stored and new), the number of
    batches told, and the path length slid, metres."""

    samples: list[Sample]
    batches: int
    path_length: float


def adaptive_palpation(
    session: Session,
    controller: PalpationController,
    *,
    depth: float,
    speed: float = 5e-3,
    spacing: float = 1e-3,
    sink: SampleSink | None = None,
    recorded: Sequence[Sample] = (),
    lag: float = 0.0,
    on_batch: Callable[[Session], None] | None = None,
) -> AdaptiveResult:
    """Run ``session`` to completion on the robot (thesis section 3.5).

    Each iteration: ``plan = session.ask()``; slide from the plan's start through its
    points (in tour order) at ``speed`` m/s and ``depth`` m, sampling every ``spacing``
    m; pass every sample to ``sink`` (commit) as it is taken; then tell the session all
    of the batch's valid samples (in contact, inside the workspace) at their measured
    tissue positions, marking the plan complete.

    ``lag`` (s): each batch's sample positions are moved back along its slide by this
    much before they are told (the probe's filter lag,
    :func:`palpate.probe.lag.place_at_filter_centre`); the log keeps the measured ones.
    ``on_batch(session)`` is called after each batch is told.

    ``recorded``: samples already committed by an interrupted run (ordered by seq). They
    are replayed into the session batch by batch; a batch they cover only partly is
    continued from its next point (after a transit), so nothing is measured twice.
    """
    first_seq = 0
    all_samples: list[Sample] = []
    rec = list(recorded)
    pos = 0
    batches = 0
    in_contact = False
    while not session.done:
        plan = session.ask()
        pts, tags = controller.slide_points(plan.points, spacing=spacing, start=plan.start)
        have = rec[pos : pos + len(pts)]
        pos += len(have)
        for s in have:
            s.meta.setdefault("iteration", plan.iteration)
        batch = list(have)
        if len(have) < len(pts):
            k = len(have)
            if not in_contact:
                controller.transit(pts[k] if k > 0 or plan.start is None else plan.start, depth)
                in_contact = True
            todo_pts = pts[k:]
            it = plan.iteration

            def tagged(s: Sample, _it: int = it) -> None:
                s.meta["iteration"] = _it
                s.meta["batch"] = _it
                if sink is not None:
                    sink(s)

            new = controller.slide(
                todo_pts,
                depth=depth,
                speed=speed,
                tags=tags[k:],
                first_seq=first_seq + k,
                sink=tagged,
            )
            batch.extend(new)
        first_seq += len(pts)
        all_samples.extend(batch)
        uv, vals = _valid(batch, session.workspace, lag)
        if len(uv) == 0:
            raise RobotError(f"batch {plan.iteration} produced no valid sample (no contact?)")
        session.tell(uv, vals, position=plan.points[-1], complete=True)
        batches += 1
        if on_batch is not None:
            on_batch(session)
    return AdaptiveResult(all_samples, batches, controller.path_length)


def _valid(samples: Sequence[Sample], workspace: Workspace, lag: float = 0.0) -> tuple[F64, F64]:
    """The told positions and values of a batch: finite readings measured inside the
    workspace, at their lag-corrected positions when those are inside too."""
    if not samples:
        return np.empty((0, 2)), np.empty(0)
    uv = np.asarray([s.uv for s in samples])
    v = np.asarray([s.value for s in samples])
    ok = np.isfinite(v) & workspace.contains(uv, tol=0.0)
    if lag:
        uv = place_at_filter_centre(np.asarray([s.t for s in samples]), uv, lag)
        ok &= workspace.contains(uv, tol=0.0)
    return uv[ok], v[ok]
