"""A registry of public palpation recordings, fetched and cached with pooch (``[data]`` extra).

Each :class:`Dataset` names a file by its source URL and sha256; :func:`fetch_dataset`
downloads it once into the cache (``$PALPATE_DATA_DIR``, else pooch's per-user cache)
and checks the checksum, and :func:`load_dataset` converts it to a
:class:`~palpate.runs.recordings.SweepRecording`. Two formats: ``"csv"`` (the dVRK sweep
CSV, :mod:`palpate.runs.recordings`) and ``"pose-pickle"`` (the pickled
``[reading, pose]`` lists of the public dVRK sweeps, :mod:`palpate.runs.pose_pickle`).

The registry holds palpate's own example recordings (simulated PALP probe) and the ten
real dVRK PALP sliding sweeps published with the CASE 2016 paper "Tumor Localization
using Automated Palpation with Gaussian Process Adaptive Sampling" (``dvrk-exp1`` to
``dvrk-exp10``, pinned to a commit of the authors' repository ``yjen/palpation_strategy``;
palpate does not redistribute them). The shipped examples (``example:NAME``) need no
network; ``dataset:NAME`` on the command line names a registry entry. ``base_url`` (or
``$PALPATE_DATA_URL``) replaces the registry's host (a mirror, or a local server).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

from palpate.errors import ConfigError, DataError

if TYPE_CHECKING:
    from palpate.runs.recordings import SweepRecording

__all__ = ["Dataset", "DATASETS", "FORMATS", "PREFIX", "dataset_names", "fetch_dataset", "load_dataset", "load_file",
           "registry_from"]

#: The prefix naming a registry dataset on the command line (``dataset:palp-disk``).
PREFIX = "dataset:"
#: Where palpate's published recordings live.
BASE_URL = "https://raw.githubusercontent.com/palpate/palpate/main/src/palpate/data/examples/"
#: The public dVRK sweeps, at the commit the checksums were taken from.
DVRK_URL = ("https://raw.githubusercontent.com/yjen/palpation_strategy/"
            "94cf035b102bfea4e97393c9b4b55bfa4dda9c4c/scripts/experiments/")
#: The formats :func:`load_dataset` converts.
FORMATS = ("csv", "pose-pickle")


@dataclass(frozen=True)
class Dataset:
    """A public recording: ``name``, ``filename`` under ``base_url``, its ``sha256``,
    a one-line ``description``, the ``base_url`` it is published under and its
    ``format`` (one of :data:`FORMATS`)."""

    name: str
    filename: str
    sha256: str
    description: str
    base_url: str = BASE_URL
    format: str = "csv"

    def __post_init__(self) -> None:
        if len(self.sha256) != 64 or any(c not in "0123456789abcdef" for c in self.sha256):
            raise ConfigError(f"Dataset {self.name!r}: sha256 must be 64 lowercase hex digits; got {self.sha256!r}")
        if self.format not in FORMATS:
            raise ConfigError(f"Dataset {self.name!r}: format must be one of {', '.join(FORMATS)}; got {self.format!r}")

    def url(self, base_url: str | None = None) -> str:
        base = base_url or self.base_url
        return base.rstrip("/") + "/" + self.filename


DATASETS: Mapping[str, Dataset] = MappingProxyType({
    d.name: d
    for d in (
        Dataset("palp-sweep-forward", "sweep-forward.csv", "8ae121383376d73b9556fbfb7912e681b281a3084e2d0e11eebacde4941da3e6",
                "one 60 mm line over a buried vessel, forward (simulated PALP probe)"),
        Dataset("palp-sweep-backward", "sweep-backward.csv", "636731eb2521127cded2749f99ad11d4d4bae95b8acf92bd9f91cbfe544593a6",
                "the same line, backward"),
        Dataset("palp-disk", "disk.csv", "0d2133e5aea4509d2828dfe267056b91f35559cacd58aff953dbacdfd5b368d2",
                "sliding raster over the physical disk phantom, simulated PALP probe"),
        Dataset("palp-horseshoe", "horseshoe.csv", "8c432be723ceab8fdc01af6894374068dfd30b25fb49c00d08b883dd72048ad6",
                "sliding raster over the physical horseshoe phantom, simulated PALP probe"),
        *(Dataset(f"dvrk-exp{k}", f"exp{k}.p", sha, f"real dVRK PALP sliding raster exp{k}, {rows} rows, {n:,} samples "
                  "(CASE 2016, yjen/palpation_strategy)", DVRK_URL, "pose-pickle")
          for k, rows, n, sha in (
              (1, 10, 6318, "5eb264757b33623f2df68988a20a66eb4198c8935cd82af601388f81bbc27c78"),
              (2, 10, 3428, "dfd9d6a92b9dfe85e6af1d70da4a11603a991adbf5d949a35ccbb4754b6ec12d"),
              (3, 10, 6468, "e4810af17462850f39252b47906cbe53ad41a2308907c97efc4e00571b0d2e05"),
              (4, 10, 5896, "b828fd06be25784eead5a6dfd1930e60fdb6c10c3e52b987c7db43347aba4267"),
              (5, 10, 3017, "632dc8d43c41a85b427964a90379209f09f2fc530f6cc044587afc14b44e299e"),
              (6, 10, 5855, "501b3f6cd7f0c3eaf67286e012435a4991877831c6f2bbe6368260b35c3e969d"),
              (7, 10, 5727, "30ca415a8db92460c1fb7ad6b43d4fd227a6fbd38ca938db7a958a8fe9adbbfe"),
              (8, 5, 1474, "c61d692fa36db2b30274602079fe6cdd09f6c5fd5503af7e04f680df9fafffd4"),
              (9, 10, 5833, "229db097b09e0785d095fd0fab0447946a33bdf44dc59ef47929226fce91a8a5"),
              (10, 12, 6847, "ed51ab27410960a8bf3570d37d0c9850f71fbf90a9e50253d35bb97a8ba5c21b"),
          )),
    )
})


def dataset_names() -> tuple[str, ...]:
    return tuple(DATASETS)


def registry_from(datasets: Mapping[str, Dataset] | None = None) -> Mapping[str, Dataset]:
    return DATASETS if datasets is None else datasets


def fetch_dataset(name: str, *, base_url: str | None = None, cache: str | os.PathLike[str] | None = None,
                  datasets: Mapping[str, Dataset] | None = None) -> Path:
    """The local path of dataset ``name``: downloaded on first use (checksum checked),
    from the cache after."""
    reg = registry_from(datasets)
    if name not in reg:
        raise ConfigError(f"unknown dataset {name!r}; expected one of {', '.join(reg) or 'none'}")
    d = reg[name]
    base_url = base_url or os.environ.get("PALPATE_DATA_URL") or None
    try:
        import pooch
    except ImportError as e:  # pragma: no cover - depends on the installation
        raise ConfigError("fetching datasets needs pooch: pip install 'palpate[data]'") from e
    folder = Path(cache) if cache is not None else Path(os.environ.get("PALPATE_DATA_DIR") or pooch.os_cache("palpate"))
    try:
        path = pooch.retrieve(d.url(base_url), known_hash=f"sha256:{d.sha256}", fname=d.filename, path=folder, progressbar=False)
    except ValueError as e:  # pooch: checksum mismatch
        raise DataError(f"dataset {name!r}: {e}") from e
    except OSError as e:
        raise DataError(f"dataset {name!r}: cannot fetch {d.url(base_url)}: {e}") from e
    except Exception as e:  # requests' HTTP errors
        raise DataError(f"dataset {name!r}: cannot fetch {d.url(base_url)}: {e}") from e
    return Path(path)


def load_dataset(name: str, *, detrend: bool = True, **kw: object) -> SweepRecording:
    """The :class:`~palpate.runs.recordings.SweepRecording` of dataset ``name``, cleaned
    (``detrend``: with the drift-aware model; other keywords as :func:`fetch_dataset`)."""
    path = fetch_dataset(name, **kw)  # type: ignore[arg-type]
    return load_file(path, registry_from(kw.get("datasets"))[name].format, detrend=detrend)  # type: ignore[arg-type]


def load_file(path: str | os.PathLike[str], format: str, *, detrend: bool = True) -> SweepRecording:
    """The cleaned recording of the local file ``path`` in ``format`` (:data:`FORMATS`)."""
    from palpate.runs.recordings import import_recording, recording_from_arrays

    if format == "pose-pickle":
        from palpate.runs.pose_pickle import read_pose_pickle

        p = Path(path)
        values, positions, _rot, sha = read_pose_pickle(p)
        return recording_from_arrays(p.stem, values, positions, sha=sha, source=str(p), detrend=detrend)
    if format != "csv":
        raise ConfigError(f"unknown recording format {format!r}; expected one of {', '.join(FORMATS)}")
    return import_recording(path, detrend=detrend)
