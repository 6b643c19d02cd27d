"""Tie counts and paired comparisons of an acquisition sweep (examples/acquisition_bench.sh).

Reads every ``summary.json`` under RUNS (``RUNS/DATASET/ACQ-seedS/``) and prints markdown:

* per dataset and acquisition, the mean over seeds and active rounds of ``top_ties`` (scored
  pairs sharing the top score) and ``top_ties_after`` (left after the tie-break), with the
  range over rounds;
* with ``--at LABELS``, per dataset, every acquisition's IQM [95 % CI] of held-out accuracy
  after that many labels and its probability of improvement over Random (oprl_cli.tables.stats);
* with ``--pair A,B``, the paired per-seed difference A - B of final accuracy over every
  (dataset, seed) both have (results/acquisition.md's tie-break rule).

    python benchmarks/acquisition_ties.py /tmp/bench/runs --at 10 --pair ensem-dis@soft,ensem-dis@random
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def load(runs: Path) -> dict:
    """``{dataset: {label: {seed: summary}}}``."""
    out: dict = {}
    for f in sorted(runs.glob("*/*-seed*/summary.json")):
        ds = f.parent.parent.name
        label, _, seed = f.parent.name.rpartition("-seed")
        out.setdefault(ds, {}).setdefault(label, {})[int(seed)] = json.loads(f.read_text())
    return out


def acc_at(s: dict, labels: int | None) -> float | None:
    h = s["history"]
    if labels is None:
        return h[-1]["heldout_accuracy"]
    for r in h:
        if int(r["labels"]) == labels:
            return r["heldout_accuracy"]
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", type=Path)
    ap.add_argument("--at", type=int, default=None, help="labels for the statistics table")
    ap.add_argument("--pair", default=None, help="A,B: paired final-accuracy difference A - B")
    ap.add_argument("--reps", type=int, default=2000)
    args = ap.parse_args()
    data = load(args.runs)
    print("| dataset | acquisition | seeds | top ties, mean (min-max over rounds) | "
          "after the tie-break, mean (min-max) |\n|---|---|---|---|---|")
    for ds, by in data.items():
        for label, seeds in sorted(by.items()):
            t, a = [], []
            for s in seeds.values():
                for h in s["history"][1:]:
                    srch = h.get("search") or {}
                    if srch.get("top_ties") is not None:
                        t.append(srch["top_ties"])
                        a.append(srch["top_ties_after"])
            if t:
                print(f"| {ds} | {label} | {len(seeds)} | {np.mean(t):.1f} ({min(t)}-{max(t)}) "
                      f"| {np.mean(a):.1f} ({min(a)}-{max(a)}) |")
    if args.at is not None:
        from oprl_cli.tables import stats

        for ds, by in data.items():
            base = {k: acc_at(v, args.at) for k, v in by.get("random", {}).items()}
            rows = []
            for label, seeds in sorted(by.items()):
                x = {k: acc_at(v, args.at) for k, v in seeds.items()}
                if any(v is None for v in x.values()):
                    continue
                b = stats.iqm_interval(x.values(), args.reps)
                imp = None if label == "random" else stats.improvement(x, base, args.reps)
                rows.append(f"| {label} (n={len(x)}) | {stats.fmt_interval(b)} | "
                            f"{stats.fmt_poi(imp)} | {stats.fmt_paired(imp)} |")
            if rows:
                print(f"\n{ds}, held-out accuracy after {args.at} labels\n\n| acquisition | IQM "
                      "[95 % CI] | P(improvement over Random) | paired diff., W/T/L |\n"
                      "|---|---|---|---|\n" + "\n".join(rows))
    if args.pair:
        a, b = args.pair.split(",")
        d = [acc_at(by[a][s], None) - acc_at(by[b][s], None)
             for ds, by in data.items() if a in by and b in by
             for s in sorted(set(by[a]) & set(by[b]))]
        if d:
            print(f"\n{a} - {b}, final held-out accuracy, {len(d)} (dataset, seed) pairs: mean "
                  f"{np.mean(d):+.4f}, wins / ties / losses {sum(x > 0 for x in d)} / "
                  f"{sum(x == 0 for x in d)} / {sum(x < 0 for x in d)}")


if __name__ == "__main__":
    main()
