"""Recorded dVRK sweeps: plane fit, rows, drift and outliers, map, replay as a Tissue."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from palpate.errors import DataError
from palpate.runs.maps import map_region, region_extent, region_parts
from palpate.runs.recordings import RecordedTissue, flag_outliers, import_recording
from tests.conftest import RECORDINGS_ENV, dvrk_recordings_dir

RECORDINGS = dvrk_recordings_dir()
need_data = pytest.mark.skipif(
    RECORDINGS is None or not (RECORDINGS / "exp1.csv").exists(),
    reason=f"real dVRK recordings not given (set {RECORDINGS_ENV} to their folder)",
)
ROT = ",1,0,0,0,1,0,0,0,1"
HEADER = "value,x_m,y_m,z_m,r11,r12,r13,r21,r22,r23,r31,r32,r33\n"


def _synthetic(path: Path, *, drift: float = 300.0, outliers: int = 5, seed: int = 0) -> None:
    """A tilted raster over a stiff disk, with row offsets (``drift`` times a fixed
    pattern; a steady gradient across rows would be a tissue trend, not drift) and
    spikes, in the sweep format."""
    rng = np.random.default_rng(seed)
    pattern = [0, 3, -2, 5, 1, -4, 2, 6, -1, 3]
    rows = []
    ex, ey = np.array([0.99, 0.1, 0.05]), np.array([-0.1, 0.99, 0.07])
    o = np.array([0.02, -0.01, -0.1])
    for r in range(10):
        for u in np.arange(0, 0.05, 0.2e-3):
            v = r * 3e-3
            d = np.hypot(u - 0.025, v - 0.0135)
            val = 6800 + 2000 / (1 + np.exp((d - 0.006) / 0.0008)) + drift * pattern[r] + rng.normal(0, 20)
            p = o + u * ex + v * ey
            rows.append([val, *p, *np.eye(3).ravel()])
    a = np.array(rows)
    idx = rng.choice(len(a), outliers, replace=False)
    a[idx, 0] += 8000
    header = "value,x_m,y_m,z_m,r11,r12,r13,r21,r22,r23,r31,r32,r33"
    np.savetxt(path, a, delimiter=",", header=header, comments="")


def test_synthetic_recording_rows_drift_outliers_and_map(tmp_path: Path) -> None:
    f = tmp_path / "syn.csv"
    _synthetic(f)
    rec = import_recording(f)
    assert rec.info["rows"] == 10
    assert rec.info["outliers"] >= 5
    assert rec.info["drift"]["model"] in ("offset", "drift")  # the evidence sees the row offsets
    base = [np.quantile(rec.values[(rec.rows == r) & rec.valid], 0.2) for r in range(10)]
    assert np.ptp(base) < 500.0  # of row offsets spanning 3,000
    w, h = rec.workspace_extent
    assert w == pytest.approx(0.05, abs=1e-3) and h == pytest.approx(0.027, abs=1e-3)
    ws = rec.workspace(nx=80, ny=50)
    region = map_region(rec.stiffness_map(ws), ws, 0.5)
    assert region.area == pytest.approx(np.pi * 0.006**2, rel=0.35)
    t = RecordedTissue.from_recording(rec, ws, noise=0.01)
    y = t.measure(np.array([[0.025, 0.0135], [0.002, 0.002]]), np.random.default_rng(0))
    assert y[0] > y[1] + 1000


@pytest.mark.hazard("C1")
def test_malformed_recordings_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("value,x_m,y_m\n1,2,3\n")
    with pytest.raises(DataError, match="z_m"):
        import_recording(f)
    f.write_text(HEADER + "1,0,0,0" + ROT + "\n" + ("1,nan,0,0" + ROT + "\n") * 20)
    with pytest.raises(DataError, match=r"line 3 \(data row 2\): value not finite in x_m"):
        import_recording(f)
    f.write_text(HEADER + "".join(f"1,{i * 10.0},0,{i}{ROT}\n" for i in range(20)))
    with pytest.raises(DataError, match="metres"):
        import_recording(f)
    f.write_text(HEADER + ("1,0,0,0" + ROT + "\n") * 3)
    with pytest.raises(DataError, match="3 samples; a dVRK sweep needs at least 10"):
        import_recording(f)
    f.write_text(HEADER + ("1,0,0,x" + ROT + "\n") * 12)
    with pytest.raises(DataError, match=r"bad.csv line 2 \(data row 1\)"):
        import_recording(f)


def test_the_outlier_floor_keeps_a_smooth_row(tmp_path: Path) -> None:
    # A row whose residual spread is far below the probe's noise: MADs alone would flag
    # a large part of it; the floor in noise units flags only the real spikes.
    rng = np.random.default_rng(3)
    rows = np.repeat(np.arange(4), 200).astype(np.intp)
    values = rng.normal(0.0, 5.0, size=800)
    values[rows == 2] = 7430.0 + rng.normal(0.0, 0.05, size=200)  # smooth: far below the probe noise
    values[rows != 2] += 7000.0
    values[[50, 450, 650]] += 400.0
    valid, noise = flag_outliers(values, rows)
    assert noise == pytest.approx(5.0, rel=0.2)
    assert set(np.flatnonzero(~valid)) == {50, 450, 650}
    smooth = np.flatnonzero(rows == 2)
    values[smooth[::7]] += 3.0  # ripples of 0.6 noise units: far above the row's own spread
    valid, _ = flag_outliers(values, rows)
    assert set(np.flatnonzero(~valid)) == {50, 450, 650}
    loose, _ = flag_outliers(values, rows, min_deviation=0.0)
    assert (~loose[smooth]).sum() >= 20  # what the rule without a floor does to that row


def test_the_region_claims_no_tissue_beyond_the_scanned_area(tmp_path: Path) -> None:
    """A stiff disk under the last of 10 rows 3 mm apart: with that row left out the map
    still extrapolates the disk up to the workspace's edge, but the region stops halfway
    to where the next row would have been."""
    rng = np.random.default_rng(0)
    rows = []
    for r in range(10):
        for u in np.arange(0, 0.05, 0.2e-3):
            d = np.hypot(u - 0.025, r * 3e-3 - 0.026)
            rows.append([6800 + 2000 / (1 + np.exp((d - 0.006) / 0.0008)) + rng.normal(0, 20), u, r * 3e-3, 0.0, *np.eye(3).ravel()])
    f = tmp_path / "edge.csv"
    np.savetxt(f, np.array(rows), delimiter=",", header=HEADER.strip(), comments="")
    rec = import_recording(f)
    ws = rec.workspace()
    assert rec.row_spacing == pytest.approx(3e-3)
    full = rec.region(ws)
    assert full.equals(map_region(rec.stiffness_map(ws), ws, 0.7))  # a whole raster: nothing to clip
    less = rec.without_rows([9])
    unclipped = map_region(less.stiffness_map(ws), ws, 0.7)
    assert unclipped.bounds[3] == pytest.approx(27e-3)  # the map's extrapolation reaches the edge
    clipped = less.region(ws)
    assert clipped.bounds[3] == pytest.approx(24e-3 + 1.5e-3, abs=1e-5)  # halfway to the missing row
    assert less.support.buffer(1e-9).covers(clipped)
    assert clipped.area < unclipped.area


@need_data
@pytest.mark.parametrize("name", ["exp1", "exp2", "exp4"])
def test_real_recordings_localise_one_tumor(name: str) -> None:
    rec = import_recording(RECORDINGS / f"{name}.csv")
    assert rec.info["rows"] == 10
    s = rec.info["plane_singular_values_m"]
    assert s[2] < 0.02 * s[1]  # the sweeps lie on a plane
    ws = rec.workspace()
    region = rec.region(ws)
    # a whole raster's scanned area covers its map's region: the clip changes nothing
    assert region.boundary.hausdorff_distance(map_region(rec.stiffness_map(ws), ws, 0.7).boundary) < 1e-5
    polys = sorted((g for g in getattr(region, "geoms", [region]) if g.area > 0.1e-4), key=lambda g: -g.area)
    assert len(polys) == 1, f"{name}: expected one tumor, got {len(polys)} regions"
    assert 0.3e-4 < polys[0].area < 8e-4
    assert polys[0].area / polys[0].convex_hull.area > 0.85  # compact
    if name == "exp2":
        # exp2 carries about 4,000 units of drift between rows and ramps within rows: the
        # evidence keeps a baseline along the rows.
        assert rec.info["drift"]["model"] == "drift"


@need_data
@pytest.mark.long
@pytest.mark.xfail(reason="rows are 3.3 mm (exp1) and 2.7 mm (exp4) apart: without a row over the inclusion's edge the "
                          "edge's place between the rows either side is the map's interpolation, which moves the boundary "
                          "by up to 1.7 mm (exp1, row 2) and 1.9 mm (exp4, row 2) with no drift model chosen; on exp2 the "
                          "evidence switches between the drift and the offset model as rows are dropped and the region "
                          "changes with it (moves of up to 23 mm)", strict=False)
@pytest.mark.parametrize("name", ["exp1", "exp2", "exp4"])
def test_real_recordings_boundary_moves_less_than_1_mm_when_a_row_is_dropped(name: str) -> None:
    rec = import_recording(RECORDINGS / f"{name}.csv")
    ws = rec.workspace()
    full = rec.region(ws)
    for r in range(rec.info["rows"]):
        less = rec.without_rows([r])
        moved = full.boundary.hausdorff_distance(less.region(ws).boundary)
        assert moved < 1e-3, f"{name}: dropping row {r} moves the boundary by {moved * 1e3:.2f} mm"


def _public_sweep(name: str) -> Path:
    """The registry's public dVRK sweep ``name`` where a user fetched it into
    ``$PALPATE_DATA_DIR`` (checksum checked); skips otherwise (the tests never download)."""
    import hashlib
    import os

    from palpate.runs.datasets import DATASETS

    d = DATASETS[name]
    folder = os.environ.get("PALPATE_DATA_DIR")
    p = Path(folder) / d.filename if folder else None
    if p is None or not p.is_file() or hashlib.sha256(p.read_bytes()).hexdigest() != d.sha256:
        pytest.skip(f"{name} not fetched into $PALPATE_DATA_DIR (palpate session import dataset:{name} fetches it)")
    return p


def _streak(k: int, what: str) -> object:
    return pytest.param(k, marks=pytest.mark.xfail(reason=what, strict=False))


@pytest.mark.long
@pytest.mark.parametrize("k", [
    1, 2, 4, 7, 8, 9, 10,
    _streak(3, "a row bright over its first 35 mm (an offset over part of the row) joins the region along it: "
               "7.3 cm^2, 0.71 of its convex hull"),
    _streak(5, "the region is a streak along one row (10.5 x 2.3 mm); no inclusion stands out of the map"),
    _streak(6, "a row bright over its first 22 mm: the region traces that streak (24.6 x 3.8 mm), not the "
               "inclusion beside it"),
])
def test_the_public_dvrk_sweeps_localise_one_compact_tumor(k: int) -> None:
    from palpate.runs.datasets import load_file

    rec = load_file(_public_sweep(f"dvrk-exp{k}"), "pose-pickle")
    ws = rec.workspace()
    polys = region_parts(rec.region(ws), min_area=0.1e-4)
    assert len(polys) == 1, f"exp{k}: expected one tumor, got {len(polys)} regions"
    hull, long, short = region_extent(polys[0])
    assert hull > 0.85  # compact
    assert long < 3 * short, f"exp{k}: the region is a streak ({long * 1e3:.1f} x {short * 1e3:.1f} mm)"


@need_data
@pytest.mark.parametrize("k", [1, 2, 4])
def test_the_public_sweeps_hold_the_samples_of_the_shared_csvs(k: int) -> None:
    from palpate.probe.recording import read_dvrk_sweep
    from palpate.runs.pose_pickle import read_pose_pickle

    values, positions, rotations, _ = read_pose_pickle(_public_sweep(f"dvrk-exp{k}"))
    s = read_dvrk_sweep(RECORDINGS / f"exp{k}.csv")  # type: ignore[operator]
    # the CSVs print 9 significant digits
    assert np.allclose(values, s.value, rtol=1e-8, atol=0) and np.allclose(positions, s.position_m, rtol=0, atol=1e-10)
    assert np.allclose(rotations, s.rotation, rtol=0, atol=1e-9)


def test_region_extent_tells_a_streak_from_a_compact_region() -> None:
    from shapely.geometry import Polygon, box

    hull, long, short = region_extent(box(0.0, 0.0, 24e-3, 3e-3))  # a streak along a row
    assert hull == pytest.approx(1.0) and long == pytest.approx(24e-3) and short == pytest.approx(3e-3)
    ell = Polygon([(0, 0), (10e-3, 0), (10e-3, 2e-3), (2e-3, 2e-3), (2e-3, 10e-3), (0, 10e-3)])
    hull, long, short = region_extent(ell)
    assert hull == pytest.approx(36 / 68) and long == pytest.approx(short)
