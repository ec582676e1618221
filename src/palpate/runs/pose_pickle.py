"""Sliding recordings kept as pickled pose lists (the public dVRK PALP sweeps).

The dVRK palpation sweeps published with the CASE 2016 paper "Tumor Localization using
Automated Palpation with Gaussian Process Adaptive Sampling" (repository
``yjen/palpation_strategy``, ``scripts/experiments/expN.p``) are Python 2 pickles of one
list, a ``[reading, pose]`` pair per probe sample in the order taken: ``reading`` the
probe's linearized encoder value, ``pose`` the tool tip's 4 x 4 homogeneous transform in
the robot's base frame (a ``numpy.matrix``, metres).

A pickle can run any code it names, so these are read with an unpickler that resolves
only the numpy names such a list needs (the array and matrix constructors and dtypes)
and refuses every other global with a :class:`~palpate.errors.DataError`; the structure
is then checked entry by entry.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palpate.errors import DataError
from palpate.limits import read_bytes

__all__ = ["SUFFIXES", "is_pose_pickle", "read_pose_pickle"]

F64 = NDArray[np.float64]

#: File name endings taken for pose pickles.
SUFFIXES = (".p", ".pkl", ".pickle")


def _allowed() -> dict[tuple[str, str], Any]:
    try:
        from numpy._core.multiarray import _reconstruct, scalar
    except ImportError:  # numpy < 2
        from numpy.core.multiarray import _reconstruct, scalar  # type: ignore[no-redef]
    names: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype,
                                         ("numpy.matrixlib.defmatrix", "matrix"): np.matrix,
                                         ("numpy", "matrix"): np.matrix}
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
        names[(mod, "_reconstruct")] = _reconstruct
        names[(mod, "scalar")] = scalar
    return names


class _NumpyOnly(pickle.Unpickler):
    def __init__(self, file: io.BufferedIOBase, source: str) -> None:
        super().__init__(file, encoding="latin1")  # Python 2 strings hold the arrays' bytes
        self._names = _allowed()
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self._names[(module, name)]
        except KeyError:
            raise DataError(f"{self._source}: the pickle names {module}.{name}; a pose pickle may name only numpy's "
                            "array, matrix and dtype constructors, so it was not read") from None


def is_pose_pickle(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is named like a pose pickle (``.p``, ``.pkl``, ``.pickle``)."""
    return Path(path).suffix.lower() in SUFFIXES


def read_pose_pickle(path: str | os.PathLike[str]) -> tuple[F64, F64, F64, str]:
    """``(values (m,), positions (m, 3) m, rotations (m, 3, 3), sha256)`` of a pose pickle."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{str(p)!r}: no such file (expected a pose pickle)")
    raw = read_bytes(p, "recording", what="pose pickle")  # within the memory budget's share for recordings
    try:
        data = _NumpyOnly(io.BytesIO(raw), repr(str(p))).load()
    except DataError:
        raise
    except Exception as e:  # a truncated or foreign pickle: pickle raises many kinds
        raise DataError(f"{str(p)!r} is not a readable pickle: {type(e).__name__}: {e}") from e
    if not isinstance(data, list) or len(data) < 10:
        got = f"a list of {len(data)}" if isinstance(data, list) else type(data).__name__
        raise DataError(f"{str(p)!r}: expected a list of at least 10 [reading, 4x4 pose] pairs; got {got}")
    values = np.empty(len(data))
    poses = np.empty((len(data), 4, 4))
    for i, item in enumerate(data):
        try:
            value, pose = item
            values[i] = float(value)
            poses[i] = np.asarray(pose, dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError) as e:
            raise DataError(f"{str(p)!r}: entry {i} is not a [reading, 4x4 pose] pair: {e}") from None
    return values, poses[:, :3, 3].copy(), poses[:, :3, :3].copy(), hashlib.sha256(raw).hexdigest()

