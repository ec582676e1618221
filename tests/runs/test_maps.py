"""palpate.runs.maps: the region of a map over the area its samples vouch for."""

from __future__ import annotations

import numpy as np
import pytest
from shapely.geometry import box

from palpate.errors import DataError
from palpate.geometry import Workspace
from palpate.runs.maps import map_region


def _ramp_map(ws: Workspace) -> np.ndarray:
    return np.asarray(ws.grid[:, 0] / ws.width, dtype=np.float64)  # 0 at x = 0 to 1 at x = width


def test_the_level_comes_from_the_support_and_the_region_is_clipped_to_it() -> None:
    ws = Workspace(0.02, 0.01, nx=80, ny=40)
    mu = _ramp_map(ws)
    assert map_region(mu, ws, 0.5).bounds[0] == pytest.approx(0.01, abs=2e-4)
    left = box(0.0, 0.0, 0.012, 0.01)  # the samples reach x = 12 mm only
    r = map_region(mu, ws, 0.5, support=left)
    x0, _, x1, _ = r.bounds
    assert x0 == pytest.approx(0.006, abs=2e-4)  # the level halfway up the supported range (0 to 0.6)
    assert x1 == pytest.approx(0.012)
    assert r.geom_type in ("Polygon", "MultiPolygon")


def test_a_support_that_only_touches_the_region_leaves_no_lines_or_points() -> None:
    ws = Workspace(0.02, 0.01, nx=80, ny=40)
    mu = np.where(ws.grid[:, 0] > 0.01, 1.0, 0.0)
    edge = map_region(mu, ws, 0.5).bounds[0]
    support = box(0.0, 0.0, 0.02, 0.01).difference(box(edge, 0.002, 0.02, 0.008))  # a notch from the edge on
    assert map_region(mu, ws, 0.5).intersection(support).geom_type == "GeometryCollection"  # lines along the edge
    r = map_region(mu, ws, 0.5, support=support)
    parts = list(getattr(r, "geoms", [r]))
    assert parts and all(g.geom_type == "Polygon" for g in parts)
    assert r.boundary.length > 0  # a GeometryCollection would have no boundary


def test_a_support_outside_the_workspace_is_refused() -> None:
    ws = Workspace(0.02, 0.01, nx=20, ny=10)
    with pytest.raises(DataError, match="support holds no grid point"):
        map_region(_ramp_map(ws), ws, 0.5, support=box(1.0, 1.0, 1.1, 1.1))
