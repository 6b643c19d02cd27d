"""Learning curve of one training: evaluate the actor at given units while it trains.

    python benchmarks/awr_curve.py DATASET COND --at 25,50,100,200 [--algo awr]
        [--set recent_transitions=50000] [--episodes 5] [--seed 0] --out curve.jsonl

COND is a relabelling (gt, zero, avg, random or a reward-model file, as `oprl relabel
--reward`). At each unit in ``--at`` the current actor is rolled out in the dataset's
evaluation environment (``--episodes`` episodes, evaluation seed 0) and one JSON line is
printed and appended to ``--out``: units, wall seconds, mean return and its standard error,
success rate (mazes) and the training metrics of that unit. One process, one training: the
same seed gives the same curve as `oprl train-policy` would reach at those units.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

import numpy as np  # noqa: E402


def main() -> None:
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.relabelling import relabel
    from oprl_cli.rl.evaluate import Evaluated, evaluate
    from oprl_cli.rl.train import train

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("cond")
    ap.add_argument("--at", default="25,50,100,200", help="units at which to evaluate")
    ap.add_argument("--algo", default="awr")
    ap.add_argument("--set", action="append", default=[], help="config KEY=JSON, repeatable")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    at = sorted(int(x) for x in a.at.split(","))
    over = {}
    for kv in a.set:
        k, v = kv.split("=", 1)
        over[k] = json.loads(v)
    ds = relabel(read_dataset(a.dataset), a.cond)
    spec = ds.meta.get("eval_env_spec") or ds.meta.get("env_spec")
    box = {}
    t0 = time.time()

    def on_unit(done: int, m: dict) -> None:
        if done not in at:
            return
        actor = box["algo"].actor
        actor.eval()
        ev = Evaluated(label=f"{a.cond}@{done}", act_fn=actor.act, obs_dim=ds.obs_dim,
                       act_dim=ds.act_dim, discrete=ds.discrete, env_spec=spec,
                       meta=dict(ds.meta), info={"path": None})
        rep = evaluate([ev], episodes=a.episodes, seeds=[0])
        actor.train()
        r = rep.returns
        row = {"cond": a.cond, "iter": done, "t": round(time.time() - t0, 1),
               "return": float(r.mean()), "se": float(r.std() / np.sqrt(r.size)),
               "success": None if rep.success is None else float(rep.success.mean()),
               "m": {k: float(v) for k, v in m.items()}}
        print(json.dumps(row), flush=True)
        with open(a.out, "a") as f:
            f.write(json.dumps(row) + "\n")

    train(ds, a.algo, config=over, total=max(at), seed=a.seed, on_unit=on_unit,
          on_build=lambda algo: box.__setitem__("algo", algo))


if __name__ == "__main__":
    main()
