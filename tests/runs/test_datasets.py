"""The dataset registry: fetched over HTTP once (checksum checked), cached, converted;
served here by a local HTTP server on 127.0.0.1 from the shipped example files."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from click.testing import CliRunner

from palpate.cli.session import session_group
from palpate.errors import ConfigError, DataError
from palpate.runs.datasets import BASE_URL, DATASETS, Dataset, fetch_dataset, load_dataset
from palpate.runs.examples import example_path, packaged_dir
from tests.local_http import serving


@pytest.fixture
def served() -> Iterator[tuple[str, list[str]]]:
    """The shipped example files on 127.0.0.1: the base URL and the paths requested."""
    with serving(packaged_dir()) as s:
        yield s


@pytest.fixture
def server(served: tuple[str, list[str]]) -> str:
    return served[0]


def test_every_registry_entry_matches_its_shipped_file() -> None:
    import hashlib

    shipped = [d for d in DATASETS.values() if d.base_url == BASE_URL]
    assert len(shipped) == 4
    for d in shipped:
        f = packaged_dir() / d.filename
        assert hashlib.sha256(f.read_bytes()).hexdigest() == d.sha256, d.name


def test_fetch_downloads_once_checks_the_checksum_and_serves_from_the_cache(served: tuple[str, list[str]],
                                                                            tmp_path: Path) -> None:
    url, requested = served
    p = fetch_dataset("palp-disk", base_url=url, cache=tmp_path)
    assert p.read_bytes() == example_path("disk").read_bytes()
    assert requested == ["/disk.csv"]
    again = fetch_dataset("palp-disk", base_url="http://127.0.0.1:9/", cache=tmp_path)  # nothing listens there
    assert again == p and requested == ["/disk.csv"]


@pytest.mark.long
def test_a_dataset_converts_to_a_recording(server: str, tmp_path: Path) -> None:
    rec = load_dataset("palp-horseshoe", base_url=server, cache=tmp_path)
    assert rec.info["rows"] > 10  # type: ignore[attr-defined]


def test_a_wrong_checksum_or_an_unknown_name_is_refused(server: str, tmp_path: Path) -> None:
    bad = {"x": Dataset("x", "disk.csv", "0" * 64, "disk with a wrong checksum")}
    with pytest.raises(DataError, match="dataset 'x'"):
        fetch_dataset("x", base_url=server, cache=tmp_path, datasets=bad)
    with pytest.raises(ConfigError, match="unknown dataset 'nope'"):
        fetch_dataset("nope", base_url=server, cache=tmp_path)
    with pytest.raises(DataError, match="cannot fetch"):
        fetch_dataset("palp-disk", base_url="http://127.0.0.1:9/", cache=tmp_path / "empty")


@pytest.mark.long
def test_session_import_of_a_dataset_by_name(server: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PALPATE_DATA_URL", server)
    monkeypatch.setenv("PALPATE_DATA_DIR", str(tmp_path / "cache"))
    fig = tmp_path / "map.png"
    r = CliRunner().invoke(session_group, ["import", "--db", str(tmp_path / "log.db"), "dataset:palp-disk", "--figure", str(fig)])
    assert r.exit_code == 0, r.output
    assert "1 region(s) at alpha 0.7" in r.output and fig.stat().st_size > 10_000
