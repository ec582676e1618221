"""benchmarks/adaptive_variants.py: every recorded variant still applies to the package's
internals, changes what it names, and leaves them as they were."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

import palpate.gpas.acquisition as acquisition
import palpate.gpas.levels as levels
import palpate.gpas.picks as picks
import palpate.gpas.session as session

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "adaptive_variants.py"


@pytest.fixture(scope="module")
def variants():
    spec = importlib.util.spec_from_file_location("adaptive_variants", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _internals():
    return (session.select_kernel, session.interior_count, session.Session.level_estimate, picks.INTERIOR_ABOVE,
            picks.BatchScore.pick_score, acquisition.MisclassificationProbability.__call__,
            levels.PlateauLevel.compute)


def _names(mod):
    for name in mod.VARIANTS:
        yield name.replace("-X", "-2") if name.endswith("-X") else name


def test_every_variant_applies_and_restores(variants):
    before = _internals()
    for name in _names(variants):
        with variants._patched(name) as overrides:
            during = _internals()
            changed = overrides or any(a is not b and a != b for a, b in zip(during, before, strict=True))
            assert changed or name in ("base", "final-evidence-average"), name
        assert all(a is b or a == b for a, b in zip(_internals(), before, strict=True)), name


def test_unknown_variant_is_refused(variants):
    with pytest.raises(SystemExit, match="unknown variant"), variants._patched("no-such-variant"):
        pass
