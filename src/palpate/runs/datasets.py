"""A registry of public palpation recordings, fetched and cached with pooch (``[data]`` extra).

Each :class:`Dataset` names a file by its source URL and sha256; :func:`fetch_dataset`
downloads it once into the cache (``$PALPATE_DATA_DIR``, else pooch's per-user cache)
and checks the checksum, and :func:`load_dataset` converts it to a
:class:`~palpate.runs.recordings.SweepRecording` (the dVRK sweep CSV format). The
shipped examples (``example:NAME``) need no network; ``dataset:NAME`` on the command
line names a registry entry. ``base_url`` (or ``$PALPATE_DATA_URL``) replaces the
registry's host (a mirror, or a local server).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from palpate.errors import ConfigError, DataError

__all__ = ["Dataset", "DATASETS", "PREFIX", "dataset_names", "fetch_dataset", "load_dataset", "registry_from"]

#: The prefix naming a registry dataset on the command line (``dataset:palp-disk``).
PREFIX = "dataset:"
#: Where palpate's published recordings live.
BASE_URL = "https://raw.githubusercontent.com/palpate/palpate/main/src/palpate/data/examples/"


@dataclass(frozen=True)
class Dataset:
    """A public recording: ``name``, ``filename`` under ``base_url``, its ``sha256``,
    a one-line ``description`` and the ``base_url`` it is published under."""

    name: str
    filename: str
    sha256: str
    description: str
    base_url: str = BASE_URL

    def __post_init__(self) -> None:
        if len(self.sha256) != 64 or any(c not in "0123456789abcdef" for c in self.sha256):
            raise ConfigError(f"Dataset {self.name!r}: sha256 must be 64 lowercase hex digits; got {self.sha256!r}")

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


def load_dataset(name: str, **kw: object) -> object:
    """The :class:`~palpate.runs.recordings.SweepRecording` of dataset ``name``
    (keywords as :func:`fetch_dataset`)."""
    from palpate.runs.recordings import import_recording

    return import_recording(fetch_dataset(name, **kw))  # type: ignore[arg-type]
