"""Process start: which modules ``palpate --help`` and each command's ``--help`` import.

The assertion is on the imported modules, never on a time: the root help imports the
root group alone (no command module, no json or tomllib), and a command's help imports
its own module and light CLI helpers, nothing of the numeric layers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest

from palpate.cli.main import COMMANDS, SUMMARIES, main

REPO = Path(__file__).resolve().parents[2]

_PROBE = """
import json, sys
before = set(sys.modules)
from palpate.cli.main import main
try:
    main.main(sys.argv[1:], prog_name="palpate", standalone_mode=False)
except SystemExit:
    pass
print(json.dumps(sorted(set(sys.modules) - before)))
"""

#: Everything outside the CLI layer a command's help may import from palpate.
_CORE = {"palpate", "palpate.errors", "palpate.limits"}


def _imported(*args: str) -> list[str]:
    env = {**os.environ, "PYTHONPATH": str(REPO / "src")}
    out = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return list(json.loads(out.stdout.strip().splitlines()[-1]))


def test_root_help_imports_the_root_group_only() -> None:
    mods = _imported("--help")
    ours = sorted(m for m in mods if m == "palpate" or m.startswith("palpate."))
    assert ours == ["palpate", "palpate.cli", "palpate.cli.main", "palpate.errors", "palpate.limits"]
    assert not [m for m in mods if m.split(".")[0] in ("json", "tomllib", "numpy", "rich", "importlib_metadata")]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_command_help_imports_its_module_only(command: str) -> None:
    own = COMMANDS[command].partition(":")[0]
    mods = _imported(command, "--help")
    ours = {m for m in mods if m == "palpate" or m.startswith("palpate.")}
    assert own in ours
    # its own module and light CLI helpers (the options, the progress display); nothing
    # of the numeric layers (gp, gpas, experiments, runs, ...), which the commands import
    # in their bodies
    beyond = {m for m in ours if not m.startswith("palpate.cli")} - _CORE
    assert not beyond, sorted(beyond)
    assert not [m for m in mods if m.split(".")[0] in ("numpy", "scipy", "matplotlib", "dask", "rich", "shapely")]


def test_summaries_are_the_commands_short_help() -> None:
    ctx = click.Context(main)
    assert set(SUMMARIES) == set(COMMANDS)
    for name in COMMANDS:
        cmd = main.get_command(ctx, name)
        assert cmd is not None
        for limit in (30, 45, 200):
            assert click.utils.make_default_short_help(SUMMARIES[name], limit) == cmd.get_short_help_str(limit), name


def test_root_help_lists_every_command() -> None:
    from click.testing import CliRunner

    out = CliRunner().invoke(main, ["--help"])
    assert out.exit_code == 0
    listed = [ln.split()[0] for ln in out.output.split("Commands:")[1].splitlines() if ln.startswith("  ") and ln.split()]
    assert set(COMMANDS) <= set(listed)
