"""The shipped example recordings: reproducible from their seed, importable by name, and
what they claim to be (a disk under the raster, a hysteresis pair)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from palpate.cli.probe import probe_group
from palpate.cli.session import session_group
from palpate.errors import ConfigError, DataError
from palpate.runs.examples import EXAMPLES, example_path, regenerate, resolve_input
from palpate.runs.protocol import PHANTOM_POSE
from palpate.runs.recordings import recording_from_store
from palpate.runs.store import SessionStore
from palpate.tissue.phantoms import physical_phantom

MAX_BYTES = 300 * 1024


@pytest.mark.long
def test_regenerating_the_examples_gives_the_packaged_files_byte_for_byte(tmp_path: Path) -> None:
    written = regenerate(tmp_path, seed=0)
    assert [p.name for p in written] == [f"{n}.csv" for n in EXAMPLES]
    for p in written:
        packaged = example_path(p.stem)
        assert p.read_bytes() == packaged.read_bytes(), f"{p.name} differs from the packaged file: regenerate it with python -m palpate.runs.examples"
        assert packaged.stat().st_size <= MAX_BYTES


def test_example_names_resolve_and_other_paths_pass_through(tmp_path: Path) -> None:
    assert resolve_input("example:disk") == example_path("disk")
    f = tmp_path / "mine.csv"
    f.write_text("x")
    assert resolve_input(str(f)) == f
    with pytest.raises(ConfigError, match="unknown example 'nope'; expected one of disk, horseshoe"):
        resolve_input("example:nope")
    with pytest.raises(DataError, match="no such file"):
        resolve_input(str(tmp_path / "missing.csv"))


@pytest.mark.parametrize("name", ["disk", "horseshoe"])
@pytest.mark.long
def test_session_import_of_an_example_maps_one_compact_region_over_the_phantom(tmp_path: Path, name: str) -> None:
    db = tmp_path / "log.db"
    r = CliRunner().invoke(session_group, ["import", "--db", str(db), f"example:{name}"])
    assert r.exit_code == 0, r.output
    assert "1 region(s) at alpha 0.7" in r.output and "drift model none" in r.output
    sid = r.output.split()[1].rstrip(":")
    with SessionStore(db) as store:
        rec = recording_from_store(store, sid)
    ws = rec.workspace()
    region = rec.region(ws)
    parts = sorted(getattr(region, "geoms", [region]), key=lambda g: -g.area)
    truth = physical_phantom(name)
    assert len(parts) == 1, f"{len(parts)} components"
    assert region.area == pytest.approx(truth.area, rel=0.3)
    # Its centre, taken back to the robot frame and into the phantom's frame, is the
    # phantom's (the tumor is centred in the 54 x 49 mm region).
    assert rec.plane is not None
    c = np.array(region.centroid.coords[0])
    robot = rec.plane.to_robot(c[None, :], 0.0)
    uv, _ = PHANTOM_POSE.plane().to_tissue(robot)
    assert np.linalg.norm(uv[0] - (0.027, 0.0245)) < 2.5e-3
    if name == "disk":
        assert region.area / region.convex_hull.area > 0.95  # compact


def test_probe_characterize_on_the_example_sweep_pair() -> None:
    r = CliRunner().invoke(probe_group, ["characterize", "--json", "example:sweep-forward", "example:sweep-backward"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)["dvrk"]
    assert d["sigma_units"] > 0 and d["rows"] and len(d["hysteresis"]) == 1
    h = d["hysteresis"][0]
    # The firmware's moving average lags along the direction of travel, so the passes
    # differ before alignment and much less after it.
    assert h["lag_m"] != 0 and h["rms_difference_aligned"] < 0.5 * h["rms_difference"]
