import numpy as np
import pytest
import shapely

from palpate.errors import ConfigError, DataError, NoContrastError
from palpate.geometry import Shape, Workspace
from palpate.gpas.boundary import (
    evaluate,
    hausdorff_distance,
    implicit_level,
    region,
    supported_components,
    symmetric_difference_percent,
)


def test_region_of_a_cone_is_its_disk():
    ws = Workspace(0.04, 0.02, nx=200, ny=100)
    c = np.array([0.02, 0.01])
    mu = 0.006 - np.linalg.norm(ws.grid - c, axis=1)  # > 0 inside r = 6 mm
    r = region(mu, ws, 0.0)
    assert r.area == pytest.approx(np.pi * 0.006**2, rel=2e-3)


def test_region_closes_along_the_border_and_keeps_holes():
    ws = Workspace(0.02, 0.02, nx=100, ny=100)
    d = np.linalg.norm(ws.grid - [0.01, 0.01], axis=1)
    mu = (d > 0.004).astype(float)  # everything but a hole in the middle
    r = region(mu, ws, 0.5)
    assert r.area == pytest.approx(ws.area - np.pi * 0.004**2, rel=0.01)
    assert shapely.get_num_interior_rings(r.geoms[0] if hasattr(r, "geoms") else r) == 1


def test_symmetric_difference_matches_a_fine_pixel_count(workspace, disk):
    # An estimate: the disk shifted by 1 mm. Count pixels on a 1000 x 500 grid.
    est = shapely.affinity.translate(disk.geometry, 0.001, 0.0005)
    m = evaluate(est, disk, workspace)
    fine = workspace.with_grid(1000, 500).grid
    a = shapely.contains_xy(est, fine[:, 0], fine[:, 1])
    b = disk.contains(fine)
    pixel = 100.0 * np.mean(a ^ b)
    assert m.error_percent == pytest.approx(pixel, abs=0.02)
    assert 0 < m.sensitivity < 1 and 0 < m.specificity < 1
    assert m.hausdorff_mm == pytest.approx(np.hypot(1.0, 0.5), rel=0.02)


def test_perfect_estimate_has_zero_error(workspace, disk):
    m = evaluate(disk.geometry, disk, workspace)
    assert m.error_percent == pytest.approx(0.0, abs=1e-9)
    assert m.sensitivity == pytest.approx(1.0) and m.specificity == pytest.approx(1.0)


def test_empty_estimate_costs_the_whole_tumor(workspace, disk):
    m = evaluate(shapely.geometry.MultiPolygon(), disk, workspace)
    assert m.error_percent == pytest.approx(100 * disk.area / workspace.area)
    assert m.hausdorff_mm == float("inf")


@pytest.mark.hazard("G2")
def test_implicit_level_and_its_failures():
    assert implicit_level(np.array([1.0, 3.0, 2.0]), 0.5) == 2.0
    assert implicit_level(np.array([1.0, 3.0]), 0.7) == pytest.approx(2.4)
    with pytest.raises(NoContrastError, match="no contrast"):
        implicit_level(np.full(10, 4.2))
    with pytest.raises(ConfigError):
        implicit_level(np.array([0.0, 1.0]), 1.0)


def test_sigmoid_map_at_mid_level_recovers_the_disk(workspace, disk):
    from palpate.tissue import SigmoidTissue

    mu = SigmoidTissue(disk, workspace).truth(workspace.grid)
    assert symmetric_difference_percent(mu, workspace, 0.5, disk) < 0.01


def test_shape_helpers(workspace):
    s = Shape.rectangle((0.02, 0.01), (0.01, 0.004), angle_deg=30)
    assert s.area == pytest.approx(4e-5)


def test_only_components_with_a_measurement_above_the_level_are_kept():
    ws = Workspace(0.05, 0.025, nx=100, ny=50)
    g = ws.grid
    blob = lambda c, r: np.exp(-np.sum((g - c) ** 2, axis=1) / (2 * r**2))  # noqa: E731
    mu = blob((0.015, 0.012), 4e-3) + 0.8 * blob((0.042, 0.004), 1.5e-3)  # a tumor and an island
    est = region(mu, ws, 0.5)
    assert len(est.geoms) == 2
    pts = np.array([[0.015, 0.012], [0.016, 0.011], [0.03, 0.02]])
    kept = supported_components(est, pts, [0.9, 0.8, 0.1], 0.5)
    assert kept.geom_type == "Polygon" and kept.contains(shapely.Point(0.015, 0.012))
    assert kept.area == pytest.approx(est.geoms[0].area if est.geoms[0].contains(shapely.Point(0.015, 0.012)) else est.geoms[1].area)
    # a sample above the level in the island keeps both; none above keeps the estimate as it is
    both = supported_components(est, np.vstack([pts, [[0.042, 0.004]]]), [0.9, 0.8, 0.1, 0.7], 0.5)
    assert both.area == pytest.approx(est.area)
    assert supported_components(est, pts, [0.1, 0.2, 0.3], 0.5).area == pytest.approx(est.area)
    with pytest.raises(DataError, match="same length"):
        supported_components(est, pts, [0.9], 0.5)


@pytest.mark.parametrize("seed", range(2))
def test_hausdorff_distance_is_shapelys(seed: int) -> None:
    # estimates of several shapes, near and far from the truth, against GEOS's discrete
    # Hausdorff distance (the same vertex-to-line distances, found with bounds)
    from palpate.geometry import thesis_workspace
    from palpate.tissue.phantoms import thesis_horseshoe

    ws = thesis_workspace()
    rng = np.random.default_rng(seed)
    truth = thesis_horseshoe(ws).geometry.boundary
    g = np.asarray(ws.grid)
    centre = np.array([0.025, 0.0125]) + rng.normal(0, 2e-3, 2)
    for wobble in (0.2, 5.0):
        r = np.linalg.norm(g - centre, axis=1) + wobble * 1e-3 * np.sin(g[:, 0] * rng.uniform(200, 900))
        est = region(-r, ws, -rng.uniform(4e-3, 9e-3)).boundary
        for a, b in ((est, truth), (truth, est), (est, est.simplify(2e-4))):
            assert hausdorff_distance(a, b) == pytest.approx(shapely.hausdorff_distance(a, b), rel=1e-12, abs=1e-15)
    assert hausdorff_distance(truth, shapely.MultiLineString()) == float("inf")
