"""Example recordings that ship with palpate, in the dVRK sweep CSV format.

Every file is generated from a seed by palpate's own simulation (:func:`regenerate`;
``palpate examples regenerate``, or ``python -m palpate.runs.examples [DIR]`` to rewrite the
packaged files), so the same
seed gives byte-identical files:

* ``disk``, ``horseshoe``: a sliding raster of the physical protocol (rows 2 mm apart,
  5 mm/s, one sample per mm, 4 mm indentation) over the physical phantom of that name
  (:data:`palpate.tissue.phantoms.PHYSICAL_PHANTOMS`), driven through the same runner
  and safety controller as a stored run (:func:`palpate.runs.runner.drive`) on the
  simulated robot with the simulated tissue probe. ``value`` is the probe's stiffness
  reading (a fraction of the tissue's stiffness range); ``x_m, y_m, z_m`` the measured
  tool tip in the robot frame.
* ``sweep-forward``, ``sweep-backward``: a pass each way along one 60 mm line over a
  buried vessel (:class:`palpate.probe.simulated.VesselPhantom`) at 5 mm/s, recorded at
  100 Hz; ``value`` is the simulated PALP probe's tip deflection (with its noise) in
  linearized encoder units (4096 per 2 mm), averaged over the firmware's 50 samples
  (300 Hz) as the probe reports it.

In every file ``r11..r33`` is the tool's orientation, held normal to the phantom.
:func:`resolve_input` maps ``example:NAME`` to the packaged file, so ``palpate session
import example:disk`` and ``palpate probe characterize example:sweep-forward
example:sweep-backward`` work anywhere palpate is installed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from types import MappingProxyType

import numpy as np
from numpy.typing import NDArray

from palpate.errors import ConfigError, DataError
from palpate.probe.recording import DVRK_COLUMNS
from palpate.probe.simulated import PalpModel, VesselPhantom
from palpate.probe.spec import COUNTS_PER_POLE_PAIR, POLE_PAIR_M, SAMPLE_RATE_HZ
from palpate.runs import protocol
from palpate.runs.protocol import PHANTOM_POSE
from palpate.runs.runner import drive, open_world
from palpate.runs.spec import ProbeSpec, RobotSpec, RunSpec, TissueSpec

__all__ = ["Example", "EXAMPLES", "example_path", "example_names", "packaged_dir", "regenerate", "resolve_input"]

F64 = NDArray[np.float64]

#: The prefix naming a shipped example on the command line (``example:disk``).
PREFIX = "example:"

#: Sweep parameters: line length (m), speed (m/s), the probe's rate and the recorded rate (Hz),
#: the firmware's moving average (samples), the indentation (m) and the line's place (m).
_SWEEP_LENGTH = 60e-3
_SWEEP_SPEED = 5e-3
_PROBE_RATE = SAMPLE_RATE_HZ
_RECORD_EVERY = 3
_FIRMWARE_AVERAGE = 50
_SWEEP_INDENTATION = 8e-3
_SWEEP_LINE_V = 0.0245


@dataclass(frozen=True)
class Example:
    """A shipped example: its ``name``, a one-line ``description`` and the function that
    builds its rows from a seed, ``(value (n,), position (n, 3) m)``."""

    name: str
    description: str
    build: Callable[[int], tuple[F64, F64]]

    @property
    def filename(self) -> str:
        return f"{self.name}.csv"


def _tool_rotation() -> F64:
    """The tool's orientation, (3, 3): x along the phantom's x axis, z into the tissue."""
    plane = PHANTOM_POSE.plane()
    return np.column_stack([plane.x_axis, -plane.y_axis, -plane.normal])


def _raster(tumor: str) -> Callable[[int], tuple[F64, F64]]:
    def build(seed: int) -> tuple[F64, F64]:
        spec = RunSpec(
            protocol="raster",
            tissue=TissueSpec(shape=tumor),
            robot=RobotSpec(seed=seed),
            probe=ProbeSpec(seed=seed),
        )
        robot, probe, _ = open_world(spec)
        with robot:
            out = drive(spec, robot, probe)
        ok = [s for s in out.samples if np.isfinite(s.value) and np.all(np.isfinite(s.position))]
        return np.array([s.value for s in ok]), np.array([s.position for s in ok])

    return build


def _sweep(direction: int) -> Callable[[int], tuple[F64, F64]]:
    def build(seed: int) -> tuple[F64, F64]:
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x5357, direction & 0xFF]))
        model = PalpModel()
        vessel = VesselPhantom(center_m=_SWEEP_LENGTH / 2)
        n = int(round(_SWEEP_LENGTH / _SWEEP_SPEED * _PROBE_RATE))
        travelled = np.arange(n) / _PROBE_RATE * _SWEEP_SPEED
        along = travelled if direction > 0 else _SWEEP_LENGTH - travelled
        deflection = vessel.deflection(along, indentation_m=_SWEEP_INDENTATION)
        deflection = deflection + rng.normal(0.0, model.noise_m, size=n)
        counts = deflection * (COUNTS_PER_POLE_PAIR / POLE_PAIR_M)
        kernel = np.ones(_FIRMWARE_AVERAGE) / _FIRMWARE_AVERAGE
        averaged = np.convolve(counts, kernel)[:n]  # causal: the average of the last 50 samples
        keep = np.arange(_FIRMWARE_AVERAGE, n, _RECORD_EVERY)
        uv = np.column_stack([protocol.WIDTH / 2 - _SWEEP_LENGTH / 2 + along[keep], np.full(keep.size, _SWEEP_LINE_V)])
        positions = PHANTOM_POSE.plane().to_robot(uv, protocol.DEPTH)
        return averaged[keep], positions

    return build


EXAMPLES: Mapping[str, Example] = MappingProxyType({
    e.name: e
    for e in (
        Example("disk", "sliding raster over the physical disk phantom (1.84 cm^2)", _raster("disk")),
        Example("horseshoe", "sliding raster over the physical horseshoe phantom (3.84 cm^2)", _raster("horseshoe")),
        Example("sweep-forward", "one 60 mm line over a buried vessel, forward", _sweep(+1)),
        Example("sweep-backward", "the same line, backward", _sweep(-1)),
    )
})


def example_names() -> tuple[str, ...]:
    return tuple(EXAMPLES)


def _example(name: str) -> Example:
    if name not in EXAMPLES:
        raise ConfigError(f"unknown example {name!r}; expected one of {', '.join(EXAMPLES)}")
    return EXAMPLES[name]


def example_path(name: str) -> Path:
    """The packaged file of example ``name`` (under ``palpate/data/examples/``)."""
    ex = _example(name)
    res = resources.files("palpate").joinpath("data", "examples", ex.filename)
    path = Path(str(res))
    if not path.is_file():
        raise DataError(f"example {name!r} is not installed at {str(path)!r}; run: palpate examples regenerate")
    return path


def resolve_input(text: str | Path, *, must_exist: bool = True) -> Path:
    """``example:NAME`` -> the packaged example's path; any other text -> that path
    (which must exist when ``must_exist``)."""
    s = str(text)
    if s.startswith(PREFIX):
        return example_path(s[len(PREFIX):])
    p = Path(s)
    if must_exist and not p.is_file():
        raise DataError(f"no such file: {s!r} (or name a shipped example: {', '.join(PREFIX + n for n in EXAMPLES)})")
    return p


def _format(values: F64, positions: F64) -> str:
    """The dVRK sweep CSV text, with fixed float formatting (byte-reproducible)."""
    rot = ",".join(f"{r + 0.0:.9f}" for r in np.round(_tool_rotation().ravel(), 9))
    lines = [",".join(DVRK_COLUMNS)]
    for v, (x, y, z) in zip(values, positions, strict=True):
        lines.append(f"{v:.6f},{x:.10f},{y:.10f},{z:.10f},{rot}")
    return "\n".join(lines) + "\n"


def regenerate(out_dir: Path, *, seed: int = 0) -> list[Path]:
    """Write every example into ``out_dir`` from ``seed``; the same seed gives
    byte-identical files. Returns the paths written."""
    from palpate.runs.outputs import atomic_output

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for ex in EXAMPLES.values():
        values, positions = ex.build(seed)
        path = out_dir / ex.filename
        with atomic_output(path) as tmp:
            tmp.write_bytes(_format(values, positions).encode("ascii"))
        written.append(path)
    return written


def packaged_dir() -> Path:
    """The folder of the packaged examples (``palpate/data/examples``)."""
    return Path(str(resources.files("palpate").joinpath("data", "examples")))


if __name__ == "__main__":  # python -m palpate.runs.examples [DIR]: regenerate the packaged files
    import sys

    for path in regenerate(Path(sys.argv[1]) if len(sys.argv) > 1 else packaged_dir()):
        print(f"wrote {path}")
