"""Pickled pose lists, the layout of the public dVRK sweeps: read with numpy's names only,
converted to the recording a CSV of the same samples gives, fetched through the registry
from a local HTTP server on 127.0.0.1."""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from palpate.errors import DataError
from palpate.probe.recording import read_dvrk_sweep
from palpate.runs.datasets import DATASETS, Dataset, load_dataset
from palpate.runs.examples import example_path
from palpate.runs.import_source import import_any
from palpate.runs.pose_pickle import read_pose_pickle
from palpate.runs.recordings import import_recording
from tests.local_http import serving


def _py2_pickle(values: np.ndarray, positions: np.ndarray, rotations: np.ndarray) -> bytes:
    """The published layout byte for byte: a protocol-0 pickle written by Python 2 of a
    list of ``[reading, numpy.matrix 4x4]`` pairs (the arrays' bytes as Python 2 strings)."""
    out = [b"(l"]
    for v, p, r in zip(values, positions, rotations, strict=True):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = r, p
        data = "".join(f"\\x{b:02x}" for b in T.astype("<f8").tobytes()).encode()
        out.append(b"(lF" + repr(float(v)).encode() + b"\na"
                   b"cnumpy.core.multiarray\n_reconstruct\n(cnumpy.matrixlib.defmatrix\nmatrix\n(I0\ntS'b'\ntR"
                   b"(I1\n(I4\nI4\ntcnumpy\ndtype\n(S'f8'\nI0\nI1\ntR(I3\nS'<'\nNNNI-1\nI-1\nI0\ntbI00\nS'"
                   + data + b"'\ntbaa")
    return b"".join(out) + b"."


@pytest.fixture
def example_pickle(tmp_path: Path) -> tuple[Path, Path]:
    """The shipped disk example as a CSV and as a pose pickle of the same samples."""
    csv = example_path("disk")
    s = read_dvrk_sweep(csv)
    p = tmp_path / "served" / "disk.p"
    p.parent.mkdir()
    p.write_bytes(_py2_pickle(s.value, s.position_m, s.rotation))
    return csv, p


def test_a_python_2_pose_pickle_reads_to_the_csvs_samples(example_pickle: tuple[Path, Path]) -> None:
    csv, p = example_pickle
    s = read_dvrk_sweep(csv)
    values, positions, rotations, sha = read_pose_pickle(p)
    assert np.array_equal(values, s.value) and np.array_equal(positions, s.position_m)
    assert np.array_equal(rotations, s.rotation)
    assert sha == hashlib.sha256(p.read_bytes()).hexdigest()
    a, b = import_recording(csv, detrend=False), import_any(str(p), detrend=False)[0]  # the drift model: tests/gp
    assert np.array_equal(a.values, b.values) and np.array_equal(a.uv, b.uv) and a.info["rows"] == b.info["rows"]


@pytest.fixture
def served(example_pickle: tuple[Path, Path]) -> Iterator[tuple[str, list[str]]]:
    with serving(example_pickle[1].parent) as s:
        yield s


def test_a_registry_pose_pickle_is_fetched_checked_and_converted(served: tuple[str, list[str]],
                                                                 example_pickle: tuple[Path, Path], tmp_path: Path) -> None:
    (server, requested), (csv, p) = served, example_pickle
    reg = {"disk-p": Dataset("disk-p", "disk.p", hashlib.sha256(p.read_bytes()).hexdigest(), "the disk example, pickled",
                             format="pose-pickle")}
    rec = load_dataset("disk-p", base_url=server, cache=tmp_path / "cache", datasets=reg, detrend=False)
    assert requested == ["/disk.p"]
    assert np.array_equal(rec.values, import_recording(csv, detrend=False).values)
    bad = {"disk-p": Dataset("disk-p", "disk.p", "0" * 64, "wrong checksum", format="pose-pickle")}
    with pytest.raises(DataError, match="disk-p"):
        load_dataset("disk-p", base_url=server, cache=tmp_path / "other", datasets=bad, detrend=False)


class _Runs:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (os.system, ("echo ran > /dev/null",))


def test_a_pickle_naming_anything_but_numpy_is_refused_unrun(tmp_path: Path) -> None:
    p = tmp_path / "evil.p"
    p.write_bytes(pickle.dumps([[1.0, _Runs()]] * 20, protocol=0))
    with pytest.raises(DataError, match=r"names (posix|nt)\.system; a pose pickle may name only numpy's"):
        read_pose_pickle(p)


@pytest.mark.parametrize(("data", "match"), [
    ([[1.0, np.eye(4)]] * 5, "at least 10 .* got a list of 5"),
    ({"value": 1.0}, "got dict"),
    ([[1.0, np.eye(3)]] * 12, "entry 0 is not a \\[reading, 4x4 pose\\] pair"),
    ([[1.0]] * 12, "entry 0 is not a"),
])
def test_malformed_pose_pickles_say_what_arrived(tmp_path: Path, data: object, match: str) -> None:
    p = tmp_path / "bad.p"
    p.write_bytes(pickle.dumps(data))
    with pytest.raises(DataError, match=match):
        read_pose_pickle(p)
    (tmp_path / "cut.p").write_bytes(p.read_bytes()[:20])
    with pytest.raises(DataError, match="not a readable pickle"):
        read_pose_pickle(tmp_path / "cut.p")
    with pytest.raises(DataError, match="no such file"):
        read_pose_pickle(tmp_path / "absent.p")


def test_the_public_dvrk_sweeps_are_registered_with_their_pinned_source() -> None:
    dvrk = [d for d in DATASETS.values() if d.format == "pose-pickle"]
    assert [d.name for d in dvrk] == [f"dvrk-exp{k}" for k in range(1, 11)]
    for d in dvrk:
        assert d.url().startswith("https://raw.githubusercontent.com/yjen/palpation_strategy/94cf035b102bfea4e97393c9b4b55bfa4dda9c4c/")
        assert d.url().endswith(f"/scripts/experiments/{d.filename}")
