"""palpate.limits: the memory budget and the size checks every reader asks first."""

from __future__ import annotations

import codecs
import os
from pathlib import Path

import pytest

from palpate.errors import ConfigError, DataError
from palpate.limits import (
    BYTES_PER_PIXEL,
    MEMORY_BUDGET_ENV,
    check_file,
    check_image_pixels,
    check_trials,
    file_limit,
    max_trials,
    memory_budget,
    read_text,
    session_bytes,
)

pytestmark = pytest.mark.hazard("C1")


def test_the_budget_is_512_mib_by_default_and_set_by_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MEMORY_BUDGET_ENV, raising=False)
    assert memory_budget() == 512 * 2**20
    monkeypatch.setenv(MEMORY_BUDGET_ENV, "2048")
    assert memory_budget() == 2048 * 2**20
    assert max_trials() == 4 * 131072  # every limit scales with the budget
    for bad in ("nan", "-1", "0", "1e400", "lots", "15"):
        monkeypatch.setenv(MEMORY_BUDGET_ENV, bad)
        with pytest.raises(ConfigError, match=MEMORY_BUDGET_ENV):
            memory_budget()


def test_only_regular_files_within_their_share_are_read(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MEMORY_BUDGET_ENV, raising=False)
    with pytest.raises(DataError, match="directory"):
        check_file(tmp_path, "shape")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "fifo")
        with pytest.raises(DataError, match="FIFO"):
            read_text(tmp_path / "fifo", "shape")  # refused before it is opened: never blocks
    if Path("/dev/zero").exists():
        with pytest.raises(DataError, match="device"):
            read_text("/dev/zero", "recording")
    big = tmp_path / "big.wkt"
    big.write_bytes(b" " * (file_limit("shape") + 1))
    with pytest.raises(DataError, match=r"at most 8 MiB .*memory budget"):
        read_text(big, "shape")
    monkeypatch.setenv(MEMORY_BUDGET_ENV, "1024")  # a larger budget admits it
    assert len(read_text(big, "shape")) == big.stat().st_size
    with pytest.raises(FileNotFoundError):
        check_file(tmp_path / "missing", "shape")


@pytest.mark.parametrize(("data", "says"), [
    ("value\n".encode("utf-16"), "UTF-16"),
    (codecs.BOM_UTF32_LE + "v".encode("utf-32-le"), "UTF-32"),
    (b"val\x00ue\n", "binary"),
    (b"caf\xe9\n", "byte 0xe9 at offset 3"),
])
def test_text_that_is_not_utf8_is_named(tmp_path: Path, data: bytes, says: str) -> None:
    p = tmp_path / "f.csv"
    p.write_bytes(data)
    with pytest.raises(DataError, match=says):
        read_text(p, "recording")


def test_a_utf8_byte_order_mark_is_dropped(tmp_path: Path) -> None:
    p = tmp_path / "f.csv"
    p.write_bytes(codecs.BOM_UTF8 + b"value,x_m\n")
    assert read_text(p, "recording") == "value,x_m\n"


def test_pixels_and_trials_are_refused_at_their_limit_plus_one(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(MEMORY_BUDGET_ENV, raising=False)
    most = memory_budget() // BYTES_PER_PIXEL
    check_image_pixels(most, 1)
    with pytest.raises(DataError, match="Mpx"):
        check_image_pixels(most + 1, 1)
    with pytest.raises(DataError, match="no pixels"):
        check_image_pixels(0, 10)
    check_trials(max_trials(), "t")
    with pytest.raises(ConfigError, match="PALPATE_MEMORY_BUDGET_MB"):
        check_trials(max_trials() + 1, "t")


def test_the_session_estimate_grows_with_every_size() -> None:
    base = {"n_grid": 10_000, "n_samples": 100, "largest_tour": 16, "exact_gp": True, "slide_samples": 1000, "batch": 10}
    b0 = session_bytes(**base)
    for key in ("n_grid", "n_samples", "largest_tour", "slide_samples", "batch"):
        assert session_bytes(**{**base, key: base[key] * 10}) > b0, key
    assert session_bytes(**{**base, "exact_gp": False}) < b0
