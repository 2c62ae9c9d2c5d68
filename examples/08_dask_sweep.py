"""A sweep of feedback structures on a local Dask cluster.

Which states are worth measuring? ``mecc_nlp.studies.sweep.sweep`` designs every structure
(a set of states fed back) and ranks them by cost. Here the RPV's structures built from
p, r, phi and v are designed on a local Dask cluster of two worker processes (the ``dask``
extra, ``pip install 'mecc-nlp[dask]'``); give ``scheduler="tcp://HOST:8786"`` for a real
cluster (its workers need mecc_nlp installed). Each finished design is appended to
``results.jsonl`` in the output folder at once, so rerunning the same sweep resumes it; the
ranked table goes to ``table.md`` and ``table.csv``. The command line does the same:
``mecc-nlp sweep rpv_lateral --states p,r,phi,v --executor dask --out DIR``.
"""

import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt

from mecc_nlp.studies.sweep import structures, sweep, terminal

FAST = os.environ.get("MECC_EXAMPLES_FAST") == "1"  # the tests' small size
OUT = Path(os.environ.get("MECC_EXAMPLES_OUT", "."))  # where the figures go


def main() -> None:
    states = ["p", "r"] if FAST else ["p", "r", "phi", "v"]
    todo = structures(states)  # every non-empty subset: 3 (fast) or 15 structures
    with tempfile.TemporaryDirectory() as folder:  # use a folder of your own to keep (and resume) the records
        records = sweep(
            "rpv_lateral",
            todo,
            folder,
            scenario_options={"points": 4 if FAST else 9},
            executor="dask",  # a local cluster of `jobs` single-threaded workers, started for the sweep
            jobs=2,
            progress=False,
        )
        print(terminal(records))
        print("written:", ", ".join(sorted(p.name for p in Path(folder).iterdir() if not p.name.startswith("."))))

    done = sorted((r for r in records if r.get("cost") is not None), key=lambda r: r["cost"])
    fig, ax = plt.subplots(figsize=(6, 0.35 * len(done) + 1.2))
    ax.barh([r["structure"] for r in done][::-1], [r["cost"] for r in done][::-1])
    ax.set_xlabel("expected cost J")
    ax.set_title("RPV: the cost of each feedback structure")
    fig.tight_layout()
    fig.savefig(OUT / "sweep_costs.png", dpi=100)


if __name__ == "__main__":  # the cluster's worker processes import this file: design only in the main process
    main()
