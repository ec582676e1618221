"""Exports other tools read: GeoJSON and WKT shapes (tissue mm and robot frame), the maps
as .npz and NetCDF; read back with shapely, numpy and xarray (round trips)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import shapely
from click.testing import CliRunner
from shapely.geometry import shape as geojson_shape

from palpate.cli.session import session_group
from palpate.runs.interchange import SessionOutputs, session_outputs, shapes_in_frame, write_output
from palpate.runs.store import SessionStore

TINY = ["--grid", "20", "--width-mm", "20", "--height-mm", "20", "--area-cm2", "0.8", "--n-initial", "4",
        "--iterations", "1", "--batch-size", "3"]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, SessionOutputs]:
    db = tmp_path_factory.mktemp("out") / "s.db"
    r = CliRunner().invoke(session_group, ["run", "--db", str(db), "--id", "x", *TINY])
    assert r.exit_code == 0, r.output
    with SessionStore(db, create=False, readonly=True) as store:
        return db, session_outputs(store, "x")


def _rings(g: object) -> list[np.ndarray]:
    polys = list(getattr(g, "geoms", [g]))
    return [np.asarray(p.exterior.coords) for p in polys if not p.is_empty]


def test_the_shapes_are_the_boundary_and_the_confident_sets(run: tuple[Path, SessionOutputs]) -> None:
    _, out = run
    assert set(out.shapes) == {"boundary", "inside", "outside", "margin"}
    b, inside, outside = out.shapes["boundary"], out.shapes["inside"], out.shapes["outside"]
    assert b.area > 0 and inside.area < b.area
    assert inside.difference(b).area < 1e-9 and outside.intersection(b).area < 1e-3 * b.area
    ws = out.workspace
    assert out.mean.shape == out.sigma.shape == (ws.nx * ws.ny,)  # type: ignore[union-attr]


def test_geojson_round_trip_keeps_every_area(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    _, out = run
    path = tmp_path / "x.geojson"
    write_output(out, "geojson", path)
    fc = json.loads(path.read_text())
    assert fc["type"] == "FeatureCollection"
    names = [f["properties"]["name"] for f in fc["features"]]
    assert names == list(out.shapes)
    for f in fc["features"]:
        g = geojson_shape(f["geometry"])
        assert f["properties"]["units"] == "mm" and f["properties"]["frame"] == "tissue"
        assert g.area == pytest.approx(out.shapes[f["properties"]["name"]].area * 1e6, rel=1e-9, abs=1e-9)


def test_wkt_round_trip_keeps_every_area(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    _, out = run
    path = tmp_path / "x.wkt.csv"
    write_output(out, "wkt", path)
    rows = list(csv.DictReader(path.open()))
    assert [r["name"] for r in rows] == list(out.shapes)
    for r in rows:
        g = shapely.from_wkt(r["wkt"])
        assert g.area == pytest.approx(out.shapes[r["name"]].area * 1e6, rel=1e-9, abs=1e-9)


def test_robot_frame_is_the_plane_transform_of_the_tissue_frame(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    _, out = run
    tissue = shapes_in_frame(out, "tissue")
    path = tmp_path / "r.geojson"
    write_output(out, "geojson", path, frame="robot")
    feats = {f["properties"]["name"]: geojson_shape(f["geometry"]) for f in json.loads(path.read_text())["features"]}
    for name, g in tissue.items():
        for ring_t, ring_r in zip(_rings(g), _rings(feats[name]), strict=True):
            assert ring_r.shape == (len(ring_t), 3)
            expect = out.plane.to_robot(ring_t / 1e3, 0.0) * 1e3
            np.testing.assert_allclose(ring_r, expect, atol=1e-9)
            back, depth = out.plane.to_tissue(ring_r / 1e3)
            np.testing.assert_allclose(back * 1e3, ring_t, atol=1e-9)
            np.testing.assert_allclose(depth, 0.0, atol=1e-12)  # on the registered plane


def test_npz_reload_equals_the_maps(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    _, out = run
    path = tmp_path / "m.npz"
    write_output(out, "npz", path)
    ws = out.workspace
    with np.load(path) as z:
        np.testing.assert_array_equal(z["mean"], out.mean.reshape(ws.ny, ws.nx))
        np.testing.assert_array_equal(z["sigma"], out.sigma.reshape(ws.ny, ws.nx))  # type: ignore[union-attr]
        np.testing.assert_allclose(z["u_mm"], ws.axes[0] * 1e3)
        assert float(z["level"]) == out.level
        # the grid's row-major order: row iy, column ix is grid point iy * nx + ix
        iy, ix = 3, 7
        assert z["mean"][iy, ix] == out.mean[iy * ws.nx + ix]
        np.testing.assert_allclose([z["u_mm"][ix], z["v_mm"][iy]], ws.grid[iy * ws.nx + ix] * 1e3)


@pytest.mark.long  # importing xarray takes seconds
def test_netcdf_reload_equals_the_maps(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    xr = pytest.importorskip("xarray")
    pytest.importorskip("scipy.io")
    _, out = run
    path = tmp_path / "m.nc"
    write_output(out, "netcdf", path)
    ws = out.workspace
    with xr.open_dataset(path, engine="scipy") as ds:
        np.testing.assert_array_equal(ds["mean"].values, out.mean.reshape(ws.ny, ws.nx))
        np.testing.assert_array_equal(ds["sigma"].values, out.sigma.reshape(ws.ny, ws.nx))  # type: ignore[union-attr]
        assert ds["mean"].dims == ("v_mm", "u_mm")
        assert ds.attrs["level"] == pytest.approx(out.level)


def test_session_show_format_writes_and_refuses_in_one_line(run: tuple[Path, SessionOutputs], tmp_path: Path) -> None:
    db, out = run
    target = tmp_path / "cli.geojson"
    r = CliRunner().invoke(session_group, ["show", "x", "--db", str(db), "--format", "geojson", "--frame", "robot", "-o", str(target)])
    assert r.exit_code == 0, r.output
    assert {f["properties"]["name"] for f in json.loads(target.read_text())["features"]} == set(out.shapes)
    assert not list(tmp_path.glob(".*.tmp"))  # written through a temporary file, moved into place
    r = CliRunner().invoke(session_group, ["show", "x", "--db", str(db), "--format", "npz", "--frame", "robot", "-o", str(tmp_path / "m.npz")])
    assert r.exit_code == 2 and "--frame" in r.output
    assert not (tmp_path / "m.npz").exists()
