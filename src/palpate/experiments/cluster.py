"""Sweeps that stream to a results file, resume, and run locally or on Dask distributed.

One code path serves both: trials are joblib tasks; with ``scheduler=None`` they run on
local worker processes (loky), with ``scheduler="tcp://HOST:PORT"`` on a Dask cluster
through joblib's dask backend (install the ``[cluster]`` extra; palpate must be
importable on the workers). Each finished trial is appended to a JSON-lines results file
(one object per line, flushed and fsynced) before it is reported, so an interrupted sweep
started again with the same file skips every trial already there. A trial is identified
by the SHA-1 of its :class:`~palpate.experiments.trial.TrialSpec` as canonical JSON, so
changing any field (seed included) makes it a new trial.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from palpate.errors import ConfigError, DataError
from palpate.experiments.sweep import run_trials
from palpate.experiments.trial import TrialResult, TrialSpec

__all__ = ["load_sweep_config", "specs_from_config", "spec_key", "spec_to_dict", "spec_from_dict", "result_to_dict", "result_from_dict", "ResultsFile", "run_sweep", "dask_backend"]


def specs_from_config(config: dict[str, Any]) -> list[TrialSpec]:
    """The trials a sweep configuration describes, in a fixed order.

    Either an explicit list, ``{"trials": [{TrialSpec fields}, ...]}`` (each used as
    given, its ``seed`` included), or a grid::

        {"base": {TrialSpec fields shared by all},
         "grid": {field: [values, ...], ...},   # every combination, in key order
         "repeats": 5,                          # trials per combination
         "seed": 0}                             # base seed

    Repeat ``r`` of every combination gets the seed ``SeedSequence([seed, r])``, so the
    combinations are compared on common random numbers (as in Table 3.1).
    """
    import itertools

    import numpy as np

    if not isinstance(config, dict):
        raise ConfigError(f"a sweep configuration is a table/object; got {type(config).__name__}")
    from palpate.limits import check_trials

    allowed = {"trials", "base", "grid", "repeats", "seed"}
    unknown = set(config) - allowed
    if unknown:
        raise ConfigError(f"unknown sweep key(s) {', '.join(sorted(unknown))}; expected some of {', '.join(sorted(allowed))}")
    if not ({"trials", "base", "grid", "repeats"} & set(config)):
        raise ConfigError("an empty sweep configuration: give 'trials' (a list of trial tables) or 'base' and 'grid'")
    if "trials" in config:
        if set(config) - {"trials"}:
            raise ConfigError("a sweep gives either 'trials' (an explicit list) or 'base'/'grid'/'repeats'/'seed', not both")
        trials = config["trials"]
        if not isinstance(trials, list) or not trials:
            raise ConfigError("'trials' must be a non-empty list of trial tables")
        check_trials(len(trials), "the sweep")
        if not all(isinstance(t, dict) for t in trials):
            raise ConfigError("every entry of 'trials' must be a table of trial fields")
        return [spec_from_dict(dict(t)) for t in trials]
    for key in ("base", "grid"):
        if not isinstance(config.get(key, {}), dict):
            raise ConfigError(f"'{key}' must be a table of trial fields; got {type(config[key]).__name__}")
    base = dict(config.get("base", {}))
    grid = dict(config.get("grid", {}))
    repeats = config.get("repeats", 1)
    seed = config.get("seed", 0)
    if not (isinstance(repeats, int) and repeats >= 1):
        raise ConfigError(f"repeats must be an integer >= 1; got {repeats!r}")
    if not isinstance(seed, int):
        raise ConfigError(f"seed must be an integer; got {seed!r}")
    if "seed" in grid or "seed" in base:
        raise ConfigError("seeds derive from the sweep's 'seed' and 'repeats'; do not put 'seed' in base or grid")
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise ConfigError(f"grid.{k} must be a non-empty list of values; got {v!r}")
    n_trials = repeats
    for v in grid.values():
        n_trials *= len(v)
    check_trials(n_trials, f"the sweep ({' x '.join(str(len(v)) for v in grid.values()) or '1'} combinations x {repeats} repeats)")
    spec_from_dict(base)  # validates the shared fields once
    keys = list(grid)
    out = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        for r in range(repeats):
            s = int(np.random.SeedSequence([seed, r]).generate_state(1)[0])
            out.append(spec_from_dict({**base, **dict(zip(keys, combo, strict=True)), "seed": s}))
    return out


def load_sweep_config(path: str | Path) -> list[TrialSpec]:
    """Read a sweep configuration from JSON (``.json``) or TOML (``.toml``); see
    :func:`specs_from_config`."""
    p = Path(path)
    from palpate.limits import read_text

    try:
        text = read_text(p, "config", what="sweep configuration")
    except OSError as exc:
        raise ConfigError(f"could not read sweep configuration {str(p)!r}: {exc}") from exc
    try:
        if p.suffix.lower() == ".toml":
            import tomllib

            data: Any = tomllib.loads(text)
        else:
            data = json.loads(text)
    except (ValueError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{p}: not valid {'TOML' if p.suffix.lower() == '.toml' else 'JSON'}: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{p}: nested too deeply to be a sweep configuration") from None
    if isinstance(data, list):
        data = {"trials": data}
    return specs_from_config(data)


def spec_to_dict(spec: TrialSpec) -> dict[str, Any]:
    """A TrialSpec as a JSON-friendly dict (:meth:`TrialSpec.to_dict`)."""
    return spec.to_dict()


def spec_from_dict(d: dict[str, Any]) -> TrialSpec:
    """The TrialSpec of a dict made by :func:`spec_to_dict` (or written by hand; see
    :meth:`TrialSpec.from_dict`). Unknown keys raise ``ConfigError`` naming them."""
    return TrialSpec.from_dict(d)


def spec_key(spec: TrialSpec) -> str:
    """A stable identity of a trial: SHA-1 of its fields as sorted, compact JSON."""
    text = json.dumps(spec_to_dict(spec), sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha1(text.encode()).hexdigest()


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return {"nonfinite": repr(v)}
    return v


def _restore(v: Any) -> Any:
    if isinstance(v, dict) and set(v) == {"nonfinite"}:
        return float(v["nonfinite"])
    return v


def result_to_dict(result: TrialResult) -> dict[str, Any]:
    """A TrialResult as a JSON-friendly dict (floats round-trip exactly; inf/NaN kept)."""
    return {
        "key": spec_key(result.spec),
        "spec": spec_to_dict(result.spec),
        "metrics": {k: _finite_or_none(v) for k, v in result.metrics.items()},
        "errors": [_finite_or_none(e) for e in result.errors],
        "n_measurements": result.n_measurements,
        "path_length_m": result.path_length_m,
        "seconds": result.seconds,
        "level_fallbacks": result.level_fallbacks,
    }


def result_from_dict(d: dict[str, Any]) -> TrialResult:
    """The TrialResult of a dict made by :func:`result_to_dict`."""
    return TrialResult(
        spec=spec_from_dict(d["spec"]),
        metrics={k: float(_restore(v)) for k, v in d["metrics"].items()},
        errors=[float(_restore(e)) for e in d["errors"]],
        n_measurements=int(d["n_measurements"]),
        path_length_m=float(d["path_length_m"]),
        seconds=float(d["seconds"]),
        level_fallbacks=int(d.get("level_fallbacks", 0)),
    )


class ResultsFile:
    """A JSON-lines file of finished trials, appended one line per trial.

    A torn last line (the process was killed mid-write) is ignored when reading and
    cut off before the next append, so the trial it held runs again; any other
    malformed line raises ``DataError`` with its line number.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> dict[str, TrialResult]:
        """Finished trials by :func:`spec_key` (empty if the file does not exist)."""
        out: dict[str, TrialResult] = {}
        if not self.path.exists():
            return out
        from palpate.limits import read_text

        lines = read_text(self.path, "recording", what="results file (JSON lines)").splitlines()
        for i, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
                res = result_from_dict(rec)
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
                if i == len(lines):
                    break  # a torn final line: that trial simply runs again
                raise DataError(f"{self.path}:{i}: not a palpate trial result ({exc}); remove the line or use another file") from exc
            out[spec_key(res.spec)] = res
        return out

    def append(self, result: TrialResult) -> None:
        """Append one result, flushed and fsynced before returning.

        A torn final line left by an earlier kill is cut off first (its trial is not in
        the file and runs again), so every line stays one complete record.
        """
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(result_to_dict(result), separators=(",", ":"))
        self._drop_torn_tail()
        with self.path.open("a") as fh:
            fh.write(line + "\n")
            fh.flush()
            os.fsync(fh.fileno())

    def _drop_torn_tail(self) -> None:
        if not self.path.exists():
            return
        data = self.path.read_bytes()
        if not data or data.endswith(b"\n"):
            return
        with self.path.open("r+b") as fh:
            fh.truncate(data.rfind(b"\n") + 1)


@contextlib.contextmanager
def dask_backend(scheduler: str | None, *, timeout: float = 30.0) -> Iterator[str | None]:
    """Connect to a Dask scheduler and make joblib use it; yields the backend name.

    ``None`` yields ``None`` (local processes) and connects to nothing; a scheduler not
    reached within ``timeout`` seconds raises ``ConfigError``.
    """
    if scheduler is None:
        yield None
        return
    try:
        from dask.distributed import Client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ConfigError("--scheduler needs Dask distributed: pip install 'palpate[cluster]'") from exc
    import joblib

    try:
        client = Client(scheduler, timeout=timeout)
    except OSError as exc:
        raise ConfigError(f"could not reach the Dask scheduler at {scheduler!r}: {exc}") from exc
    try:
        with joblib.parallel_config(backend="dask"):
            yield "dask"
    finally:
        client.close()


def run_sweep(
    specs: Sequence[TrialSpec],
    *,
    jobs: int = 1,
    scheduler: str | None = None,
    results_path: str | Path | None = None,
    on_result: Callable[[int, TrialResult], None] | None = None,
    backend: Any = None,
    connect_timeout: float = 30.0,
) -> list[TrialResult]:
    """Run ``specs`` (skipping those already in ``results_path``); results in spec order.

    ``jobs`` local worker processes, or every worker of the Dask cluster at
    ``scheduler``. Each result is appended to ``results_path`` (JSON lines) as it
    finishes, then ``on_result(index, result)`` is called; trials found in the file are
    reported through ``on_result`` first, without running. Duplicate specs run once.
    """
    if not (isinstance(jobs, int) and jobs >= 1):
        raise ConfigError(f"jobs must be an integer >= 1; got {jobs!r}")
    store = ResultsFile(results_path) if results_path is not None else None
    done = store.load() if store is not None else {}
    keys = [spec_key(s) for s in specs]
    by_key: dict[str, TrialResult] = {}
    todo: list[int] = []
    seen: set[str] = set()
    for i, k in enumerate(keys):
        if k in done:
            by_key[k] = done[k]
        elif k not in seen:
            todo.append(i)
        seen.add(k)
    if on_result is not None:
        for i, k in enumerate(keys):
            if k in by_key:
                on_result(i, by_key[k])
    positions: dict[str, list[int]] = {}
    for i, k in enumerate(keys):
        positions.setdefault(k, []).append(i)

    def finished(j: int, res: TrialResult) -> None:
        k = keys[todo[j]]
        if store is not None:
            store.append(res)
        by_key[k] = res
        if on_result is not None:
            for i in positions[k]:
                on_result(i, res)

    if todo:
        with dask_backend(scheduler, timeout=connect_timeout) as dask_name:
            chosen = dask_name if dask_name is not None else backend
            run_trials([specs[i] for i in todo], jobs=-1 if dask_name is not None else jobs, on_result=finished, backend=chosen)
    return [by_key[k] for k in keys]
