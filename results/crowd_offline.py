"""The offline crowd of results/crowd.md: each of 60 pairs given to K = 3 of 5 simulated
annotators by a seeded assignment; every annotator answers with `oprl label --oracle` and their
knobs (B-Pref's beta and mistake). Writes crowd.h5 (all answers, annotator names recorded)
and assignment.json in OUT.

usage: python results/crowd_offline.py OUT QUERIES [SEED]   (after `oprl label --oracle`
wrote OUT/raw-<name>.h5 for every annotator on every query; this keeps the assigned rows;
SEED, default 0, seeds the assignment)
"""

import json
import sys
from pathlib import Path

import numpy as np

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import concat_labels, read_labels, take_labels, write_labels

ANNOTATORS = {"m0.0": 0.0, "m0.1": 0.1, "m0.2": 0.2, "m0.3": 0.3, "m0.4": 0.4}
K = 3
SEED = 0


def main(out: str, queries: str, seed: str = "0") -> None:
    global SEED
    SEED = int(seed)
    out = Path(out)
    names = list(ANNOTATORS)
    raw = {n: read_labels(out / f"raw-{n}.h5") for n in names}
    n_pairs = len(raw[names[0]])
    rng = np.random.default_rng(SEED)
    assign = [sorted(rng.choice(len(names), K, replace=False).tolist()) for _ in range(n_pairs)]
    crowd = None
    for k, n in enumerate(names):
        rows = [i for i, a in enumerate(assign) if k in a]
        lab = take_labels(raw[n], rows)
        lab.annotator = [n] * len(lab)
        crowd = lab if crowd is None else concat_labels(crowd, lab)
    write_labels(crowd, out / "crowd.h5",
                 Provenance.make([queries] + [out / f"raw-{n}.h5" for n in names], seed=SEED))
    (out / "assignment.json").write_text(json.dumps(
        {"annotators": names, "per_pair": K, "seed": SEED,
         "pairs": [[names[k] for k in a] for a in assign]}, indent=1) + "\n")
    per = {n: sum(k in a for a in assign) for k, n in enumerate(names)}
    print(json.dumps({"answers": len(crowd), "per_annotator": per}))


if __name__ == "__main__":
    main(*sys.argv[1:4])
