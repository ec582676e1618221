"""The exploration harness behind session 2's exploratory numbers (docs/beyond.md).

    PYTHONPATH=src python docs/beyond/session2/explore.py SEED ROWS TRIALS [tumors=a,b] NAME[=PRESET+JSON] ...

ROWS: ``noise`` (Table 3.1's four noise rows, keeping their seeds) or comma-separated
row indices of ``TABLE31_ROWS`` (renumbered: ``0,2`` gives the seeds that ``palpate
compare --noise 0.01 --noise 0.1`` uses). A method is a preset name, or
``NAME=PRESET+JSON`` with TrialSpec overrides (``"extra"`` holds SessionConfig fields),
e.g. ``'se=beyond-m32+{"kernel":"se"}'``. The first method is the baseline of the
paired wins. Prints mean ± standard error and wins per cell.
"""

import json
import sys
import time

import numpy as np

from palpate.experiments.protocols import TABLE31_ROWS
from palpate.experiments.table31 import run_table31
from palpate.methods import get_method


def spec_of(text: str) -> tuple[str, dict]:
    name, _, js = text.partition("=")
    if not js:
        return name, get_method(name).trial_overrides()
    base, _, ov = js.partition("+")
    o = get_method(base).trial_overrides()
    over = json.loads(ov) if ov else {}
    extra = over.pop("extra", {})
    o.update(over)
    o["extra"].update(extra)
    return name, o


def main(argv: list[str]) -> None:
    seed, rowsel, trials = int(argv[0]), argv[1], int(argv[2])
    tumors = ["disk", "horseshoe"]
    specs: dict[str, dict] = {}
    for a in argv[3:]:
        if a.startswith("tumors="):
            tumors = a.split("=", 1)[1].split(",")
            continue
        name, o = spec_of(a)
        specs[name] = o
    rows = TABLE31_ROWS[:4] if rowsel == "noise" else [TABLE31_ROWS[int(i)] for i in rowsel.split(",")]
    t0 = time.time()
    tab = run_table31(trials=trials, seed=seed, jobs=2, rows=rows, tumors=tumors, methods=list(specs), method_specs=specs)
    names = list(specs)
    for r in rows:
        for t in tumors:
            base = np.array(tab.errors[(r.label, t, names[0])])
            line = f"{r.label:10s} {t:10s}"
            for m in names:
                e = np.array(tab.errors[(r.label, t, m)])
                w = int((e < base).sum()) if m != names[0] else 0
                line += f" | {m}: {e.mean():.3f}±{e.std(ddof=1) / np.sqrt(len(e)):.3f} w{w}"
            print(line)
    print(f"{time.time() - t0:.0f}s")


if __name__ == "__main__":
    main(sys.argv[1:])
