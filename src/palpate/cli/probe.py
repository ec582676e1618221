"""``palpate probe ...``: characterize recordings, stream a live probe, fit a calibration."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import click

from palpate.cli.main import PalpateGroup
from palpate.cli.options import Quantity, json_option

__all__ = ["probe_group"]


@click.group("probe", cls=PalpateGroup)
def probe_group() -> None:
    """The PALP probe: characterize recordings, stream live, calibrate."""


@probe_group.command("characterize")
@click.argument("files", nargs=-1, required=True)
@click.option(
    "--um-per-unit",
    type=Quantity("um per unit", min=0, min_open=True, metavar="UM"),
    default=None,
    help="Convert raw dVRK units to micrometres with this factor (default: report raw "
    "units, and show the nominal 2 mm / 4096 units = 0.488 um as an assumption).",
)
@click.option(
    "--trim-mm", type=Quantity("mm", min=0), default=2.0, show_default=True,
    help="Length at the start of each row dropped (settling), mm."
)
@click.option(
    "--noise-window",
    type=click.IntRange(min=3),
    default=15,
    show_default=True,
    help="Noise estimator window (local quadratic fit), samples.",
)
@click.option(
    "--speed-mm-s", type=Quantity("mm/s", min=0, min_open=True, metavar="MM/S"), default=None,
    help="The sweeps' sliding speed, mm/s: the measured filter lag is then also given in ms.",
)
@json_option("Print one JSON object instead of tables.")
def characterize_cmd(
    files: tuple[str, ...],
    um_per_unit: float | None,
    trim_mm: float,
    noise_window: int,
    speed_mm_s: float | None,
    as_json: bool,
) -> None:
    """Noise, sensitivity, SNR, hysteresis and the filter lag of recorded traces.

    FILES are dVRK sweeps (value,x_m,...,r33; two files in opposite directions give the
    hysteresis) or palpate probe recordings (from `probe stream --record`); a shipped
    example by name: example:sweep-forward example:sweep-backward.
    """
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from palpate.probe.characterize import characterize_sweeps, sensitivity, snr, trace_noise
    from palpate.probe.flags import is_usable
    from palpate.probe.recording import is_dvrk_sweep, read_dvrk_sweep, read_recording
    from palpate.probe.spec import METRES_PER_COUNT, SPRING_RATE_N_PER_M
    from palpate.runs.examples import resolve_input

    console = Console()
    files = tuple(str(resolve_input(f)) for f in files)
    sweeps = [f for f in files if is_dvrk_sweep(f)]
    recs = [f for f in files if f not in sweeps]
    out: dict[str, Any] = {"files": list(files)}
    if sweeps:
        rep = characterize_sweeps(
            [read_dvrk_sweep(f) for f in sweeps],
            trim_m=trim_mm * 1e-3,
            noise_window=noise_window,
        )
        assumed = um_per_unit is None
        factor = METRES_PER_COUNT * 1e6 if um_per_unit is None else float(um_per_unit)
        out["dvrk"] = {
            "units": "raw linearized encoder units",
            "um_per_unit": factor,
            "um_per_unit_assumed": assumed,
            "sigma_units": rep.sigma,
            "sigma_um": rep.sigma * factor,
            "sensitivity_4sigma_units": rep.sensitivity.threshold,
            "sensitivity_4sigma_um": rep.sensitivity.threshold * factor,
            "sensitivity_mN": rep.sensitivity.threshold
            * factor
            * 1e-6
            * SPRING_RATE_N_PER_M
            * 1e3,
            "rows": [r.__dict__ for r in rep.rows],
            "hysteresis": [
                {"rows": p, **h.__dict__}
                for p, h in zip(rep.pairs, rep.hysteresis, strict=True)
            ],
            "trim_mm": trim_mm,
            "noise_window": noise_window,
        }
        lag = _sweep_lag_entry(sweeps, trim_mm * 1e-3, speed_mm_s)
        if lag is not None:
            out["dvrk"]["lag"] = lag
        if not as_json:
            _print_sweeps(console, rep, factor, assumed)
            if lag is not None:
                _print_lag(console, lag)
    for f in recs:
        rec = read_recording(f)
        d = rec.columns["deflection_m"]
        usable = is_usable(rec.columns["flags"].astype(np.uint16))
        d = d[usable & np.isfinite(d)]
        sig_rest = trace_noise(d)
        sig_slide = trace_noise(d, window=noise_window)
        sens = sensitivity(sig_rest)
        entry = {
            "samples": int(d.size),
            "sigma_um_detrended_std": sig_rest * 1e6,
            "sigma_um_running_median": sig_slide * 1e6,
            "sensitivity_4sigma_um": sens.threshold * 1e6,
            "sensitivity_mN": sens.force_n * 1e3,
            "snr": snr(d, sig_slide) if sig_slide > 0 else math.nan,
        }
        out.setdefault("recordings", {})[f] = entry
        if not as_json:
            t = Table(title=f"{f} ({rec.metadata.get('url', '?')}, {d.size} usable samples)")
            t.add_column("figure")
            t.add_column("value", justify="right")
            for k, v in entry.items():
                t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
            console.print(t)
    if as_json:
        click.echo(json.dumps(out, indent=2, default=float))


def _check_output_dir(path: str | None, option: str) -> None:
    """Refuse an output file whose directory does not exist (never created), before any work."""
    if path is not None and not Path(path).resolve().parent.is_dir():
        raise click.BadParameter(f"the directory of {path!r} does not exist (it is not created)", param_hint=f"'{option}'")


def _sweep_lag_entry(sweeps: list[str], trim_m: float, speed_mm_s: float | None) -> dict[str, Any] | None:
    """The filter lag measured on two opposite sweep files (None for any other number)."""
    if len(sweeps) != 2:
        return None
    from palpate.errors import DataError
    from palpate.probe.characterize import sweep_lag
    from palpate.probe.recording import read_dvrk_sweep

    try:
        lag = sweep_lag([read_dvrk_sweep(f) for f in sweeps], trim_m=trim_m)
    except DataError as exc:
        return {"error": str(exc)}
    p = lag.passes
    entry: dict[str, Any] = {
        "lag_mm": lag.lag_m * 1e3,
        "lag_samples": lag.lag_samples,
        "distance_mm": p.distance_m * 1e3,
        "samples": lag.samples,
        "correlation": p.correlation,
        "edge_distance_mm": p.edge_distance_m * 1e3,
        "edges_apart_mm": p.edges_before * 1e3,
        "edges_apart_corrected_mm": p.edges_after * 1e3,
        "edges_apart_edge_corrected_mm": p.edges_after_edge * 1e3,
        "rows": lag.rows,
        "filter_ms": lag.filter_s * 1e3,
    }
    if lag.windowed is not None:
        entry["edge_window_distance_mm"] = lag.windowed.distance_m * 1e3
        entry["edges_apart_edge_window_corrected_mm"] = lag.windowed.edges_after * 1e3
    if speed_mm_s is not None:
        entry["lag_ms"] = lag.lag_m * 1e3 / speed_mm_s * 1e3
        entry["distance_ms"] = p.distance_m * 1e3 / speed_mm_s * 1e3
    return entry


def _print_lag(console: Any, lag: dict[str, Any]) -> None:
    if "error" in lag:
        console.print(f"filter lag: not measured ({lag['error']})")
        return
    ms = f" = {lag['lag_ms']:.1f} ms at the given speed" if "lag_ms" in lag else ""
    win = (f", {lag['edge_window_distance_mm']:.3f} mm within 1 mm of the edges"
           if "edge_window_distance_mm" in lag else "")
    console.print(
        f"filter lag (forward vs backward, mean of {lag['rows']} rows over the inclusion): "
        f"{lag['lag_mm']:.3f} mm = {lag['lag_samples']:.2f} samples{ms} from the inclusion's edges; "
        f"cross-correlation of the whole profile {lag['distance_mm']:.3f} mm (r = {lag['correlation']:.2f}){win}; "
        f"the filter's own: {lag['filter_ms']:.1f} ms (50 samples at 300 Hz)"
    )
    console.print(
        f"inclusion edges, forward vs backward: {lag['edges_apart_mm']:.2f} mm apart; "
        f"{lag['edges_apart_edge_corrected_mm']:.2f} mm after the edges' correction, "
        f"{lag['edges_apart_corrected_mm']:.2f} mm after the whole-profile cross-correlation's"
    )


def _print_sweeps(console: Any, rep: Any, factor: float, assumed: bool) -> None:
    from rich.table import Table

    from palpate.probe.spec import SPRING_RATE_N_PER_M

    note = " (ASSUMED nominal 0.488 um/unit)" if assumed else ""
    t = Table(title="dVRK sweeps: per row (values in raw units)")
    for c in ("file", "row", "n", "across mm", "dir", "sigma", "SNR", "peak", "baseline"):
        t.add_column(c, justify="right")
    for r in rep.rows:
        t.add_row(
            Path(r.file).name,
            str(r.row),
            str(r.n),
            f"{r.across_m * 1e3:.2f}",
            f"{r.direction:+d}",
            f"{r.sigma:.2f}",
            f"{r.snr:.1f}",
            f"{r.peak:.0f}",
            f"{r.baseline:.0f}",
        )
    console.print(t)
    s = rep.sigma
    console.print(
        f"noise sigma (median over rows, residual about a local quadratic, {rep.noise_window} samples): "
        f"{s:.2f} units = {s * factor:.2f} um{note}"
    )
    console.print(
        f"sensitivity 4 sigma: {4 * s:.2f} units = {4 * s * factor:.2f} um = "
        f"{4 * s * factor * 1e-6 * SPRING_RATE_N_PER_M * 1e3:.3f} mN{note}"
    )
    if rep.hysteresis:
        h = Table(title="hysteresis: forward row vs nearest backward row (raw units)")
        for c in (
            "rows",
            "d across mm",
            "max |f-b|",
            "rms",
            "/ 4 sigma",
            "lag mm",
            "max aligned",
            "rms aligned",
            "offset",
            "max resid",
        ):
            h.add_column(c, justify="right")
        for (i, j, dc), hy in zip(rep.pairs, rep.hysteresis, strict=True):
            h.add_row(
                f"{i}-{j}",
                f"{dc * 1e3:.2f}",
                f"{hy.max_difference:.0f}",
                f"{hy.rms_difference:.0f}",
                f"{hy.within:.1f}",
                f"{hy.lag_m * 1e3:+.2f}",
                f"{hy.max_difference_aligned:.0f}",
                f"{hy.rms_difference_aligned:.0f}",
                f"{hy.offset:+.0f}",
                f"{hy.max_difference_residual:.0f}",
            )
        console.print(h)


@probe_group.command("stream")
@click.option(
    "--port", "url", required=True,
    help="Probe URL: sim:// (quote it in zsh: 'sim://?signal=vessel'), serial:///dev/ttyACM0, socket://host:port, ..."
)
@click.option(
    "--record",
    type=click.Path(dir_okay=False, writable=True),
    default=None,
    help="Write every sample here (CSV).",
)
@click.option(
    "--duration", type=Quantity("s", min=0, min_open=True), default=None,
    help="Seconds to stream (default: until Ctrl-C)."
)
@click.option(
    "--calibration",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="Calibration JSON (from `palpate probe calibrate`).",
)
@click.option(
    "--every", type=Quantity("s", min=0), default=0.2, show_default=True, help="Seconds between printed lines."
)
def stream_cmd(
    url: str, record: str | None, duration: float | None, calibration: str | None, every: float
) -> None:
    """Print live deflection and force; optionally record every sample."""
    from palpate.probe.calibration import Calibration
    from palpate.probe.flags import describe_flags, is_usable
    from palpate.probe.recording import RecordingWriter
    from palpate.probe.urls import open_probe

    _check_output_dir(record, "--record")
    opts: dict[str, Any] = {}
    if calibration is not None:
        opts["calibration"] = Calibration.load(calibration)
    writer = None
    try:
        with open_probe(url, **opts) as probe:
            if calibration is None and not url.startswith("sim:"):
                click.echo("warning: no --calibration: nominal 2 mm / 4096 counts, not linearized", err=True)
            click.echo(f"probe {url}: firmware {probe.firmware}")
            if record:
                writer = RecordingWriter(record, metadata={"url": url, "firmware": probe.firmware})
            end = math.inf if duration is None else time.monotonic() + duration
            next_print = 0.0
            n = 0
            while time.monotonic() < end:
                r = probe.read()
                n += len(r)
                if writer is not None:
                    writer.write(r)
                now = time.monotonic()
                if len(r) and now >= next_print:
                    ok = is_usable(r.flags)
                    d = r.deflection_m[-1]
                    f = r.force_n[-1]
                    click.echo(
                        f"t={r.t_s[-1]:9.3f} s  deflection={d * 1e3:8.4f} mm  force={f * 1e3:8.2f} mN  "
                        f"usable={int(ok.sum())}/{len(r)}  flags={describe_flags(int(r.flags[-1]))}"
                    )
                    next_print = now + every
            st = probe.stats
            click.echo(
                f"{n} samples; rejected {st.rejected} {dict(st.rejected_frames)}; gaps {st.gaps} "
                f"({st.missing} frames missing)"
            )
    except KeyboardInterrupt:
        pass
    finally:
        if writer is not None:
            writer.close()


@probe_group.command("calibrate")
@click.argument("points", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False),
    help="Calibration JSON to write.",
)
@click.option("--degree", type=click.IntRange(min=1), default=6, show_default=True,
              help="Degree of the calibration polynomial.")
@click.option("--max-rms-um", type=Quantity("um", min=0, min_open=True, metavar="UM"), default=10.0, show_default=True,
              help="Refuse a fit whose residual RMS exceeds this, um.")
@click.option("--upload", "upload_port", default=None, metavar="PORT",
              help="Also store the calibration on the probe at PORT (PALP firmware), verified by read-back.")
def calibrate_cmd(points: str, output: str, degree: int, max_rms_um: float, upload_port: str | None) -> None:
    """Fit a calibration from POINTS, a CSV with columns position_m,counts.

    position_m: known tip deflection from the reference stage (metres); counts: unwrapped
    counts averaged while held there.
    """
    from palpate.probe.calibration import fit_calibration, read_calibration_points

    _check_output_dir(output, "--output")
    position_m, counts = read_calibration_points(points)
    cal = fit_calibration(
        position_m,
        counts,
        degree=degree,
        max_rms_m=max_rms_um * 1e-6,
        note=f"from {points}",
    )
    cal.save(output)
    click.echo(
        f"wrote {output}: degree {cal.degree}, {cal.n_points} points, residual RMS "
        f"{cal.residual_rms_m * 1e6:.2f} um, max {cal.residual_max_m * 1e6:.2f} um"
    )
    if upload_port is not None:
        from palpate.probe.upload import upload_for_cli

        click.echo(upload_for_cli(upload_port, cal))
