import json
import math

import numpy as np
import pytest
from shapely.geometry import Polygon

from palpate.errors import GeometryError
from palpate.geometry import Shape, Workspace, thesis_workspace
from palpate.tissue.phantoms import thesis_disk, thesis_horseshoe


def test_thesis_shapes_have_the_thesis_areas(workspace):
    assert thesis_disk(workspace).area == pytest.approx(1.23e-4, rel=1e-9)
    assert thesis_horseshoe(workspace).area == pytest.approx(1.26e-4, rel=1e-6)
    assert thesis_disk(workspace).within(workspace) and thesis_horseshoe(workspace).within(workspace)


@pytest.mark.long
def test_horseshoe_arm_width_is_the_maximum_inscribed_diameter(workspace):
    h = thesis_horseshoe(workspace)
    pts = workspace.with_grid(400, 400).grid
    # The deepest point of the arm is arm_width / 2 = 2.45 mm inside.
    assert h.signed_distance(pts).max() == pytest.approx(2.45e-3, abs=0.05e-3)


def test_grid_is_cell_centres_row_major(workspace):
    g = workspace.grid
    assert g.shape == (40000, 2)
    assert g[0] == pytest.approx([0.05 / 400, 0.025 / 400])
    assert g[1, 1] == g[0, 1] and g[200, 0] == g[0, 0]
    assert workspace.contains(g).all()


def test_signed_distance_of_a_disk_is_analytic():
    c = (0.01, 0.01)
    s = Shape.disk(c, radius=0.004)
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 0.02, size=(500, 2))
    exact = 0.004 - np.linalg.norm(p - c, axis=1)
    assert np.allclose(s.signed_distance(p), exact, atol=2e-7)


def test_signed_distance_of_a_square():
    s = Shape(Polygon([(0, 0), (0.01, 0), (0.01, 0.01), (0, 0.01)]))
    p = np.array([[0.005, 0.005], [0.002, 0.005], [0.015, 0.005], [0.013, 0.014]])
    assert s.signed_distance(p) == pytest.approx([0.005, 0.002, -0.005, -0.005], abs=1e-12)


def test_wkt_and_geojson_in_millimetres():
    wkt = "POLYGON ((10 5, 20 5, 20 15, 10 15, 10 5))"
    a = Shape.from_wkt(wkt, scale=1e-3)
    assert a.area == pytest.approx(1e-4)
    gj = {"type": "Feature", "geometry": {"type": "Polygon", "coordinates": [[[10, 5], [20, 5], [20, 15], [10, 15], [10, 5]]]}}
    b = Shape.from_geojson(json.dumps(gj), scale=1e-3)
    assert b.geometry.equals(a.geometry)


@pytest.mark.parametrize(
    "bad",
    ["POLYGON EMPTY", "not wkt at all", "POLYGON ((0 0, 1 1, 2 2, 0 0))"],
)
def test_empty_or_unparsable_polygons_are_refused(bad):
    with pytest.raises(GeometryError):
        Shape.from_wkt(bad)


def test_tumor_outside_the_workspace_is_refused(workspace):
    s = Shape.disk((0.049, 0.01), radius=0.003)
    with pytest.raises(GeometryError, match="not inside the workspace"):
        s.require_within(workspace)


def test_workspace_catches_millimetres_and_nonsense():
    with pytest.raises(GeometryError, match="millimetres"):
        Workspace(50, 25)
    with pytest.raises(GeometryError):
        Workspace(-0.01, 0.02)
    with pytest.raises(GeometryError):
        Workspace(0.01, 0.02, nx=0)


def test_mask_image_of_the_real_phantom(recordings):
    ws = Workspace(0.025, 0.05, nx=100, ny=200)
    s = Shape.from_mask_image(recordings / "horseshoe_ground_truth.png", ws)
    # The blue inclusion covers about a quarter of the 400 x 800 image.
    assert 0.2 < s.area / ws.area < 0.32
    assert s.within(ws)
    # The C opens to the left: the centre-left of the image is healthy, the right arm is tumor.
    assert not s.contains([[0.006, 0.025]])[0]
    assert s.contains([[0.019, 0.025]])[0]


def test_mask_image_errors(tmp_path, workspace):
    bad = tmp_path / "x.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(GeometryError, match="could not read"):
        Shape.from_mask_image(bad, workspace)
    from PIL import Image

    white = tmp_path / "white.png"
    Image.new("RGB", (20, 10), (255, 255, 255)).save(white)
    with pytest.raises(GeometryError, match="no tumor pixels"):
        Shape.from_mask_image(white, workspace)


def test_mask_image_round_trip_of_a_drawn_disk(tmp_path):
    from PIL import Image, ImageDraw

    ws = Workspace(0.04, 0.02)
    im = Image.new("RGB", (400, 200), (240, 240, 240))
    ImageDraw.Draw(im).ellipse((150, 50, 250, 150), fill=(20, 60, 220))  # 100 px = 10 mm diameter
    im.save(tmp_path / "m.png")
    s = Shape.from_mask_image(tmp_path / "m.png", ws)
    assert s.area == pytest.approx(math.pi * 0.005**2, rel=0.03)
    # Row 0 is the top (max y): the disk is centred, so its centroid is the workspace centre.
    c = s.geometry.centroid
    assert (c.x, c.y) == pytest.approx((0.02, 0.01), abs=2e-4)


def test_thesis_workspace_dimensions():
    ws = thesis_workspace()
    assert ws.area == pytest.approx(12.5e-4)
    assert ws.cell_area * 40000 == pytest.approx(ws.area)
