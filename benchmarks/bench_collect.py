"""Benchmark for `oprl collect`: does the maze controller solve the mazes, and how fast is it?

    python benchmarks/bench_collect.py           # full: times `oprl collect maze2d-umaze
                                                 #   --steps 1000000` (target: < 3 minutes)
    python benchmarks/bench_collect.py --quick   # smaller timings (100,000 umaze steps)

1. The waypoint controller on each maze's *evaluation* env (goal fixed in the goal cell,
   random start cell, evaluation-length episodes, stepped through ``env.step``): episodes in
   which it reaches the goal (Gymnasium-Robotics' success: within 0.45), steps to the goal,
   return and D4RL-normalised score. Required: 20 of 20 for umaze and medium.
2. Wall-clock time of the real command line (a subprocess: interpreter start-up, simulation,
   writing the Minari dataset) for each name; steps per second.

Prints numbers on stdout; exits 1 if a requirement fails. Timings depend on the machine and
its load (the shared 2-core machine drifts by up to 2x): compare within one run.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

from oprl_cli.envs.maze import ShortestPaths, controller_episode  # noqa: E402
from oprl_cli.envs.make import make_env  # noqa: E402
from oprl_cli.envs.tasks import MAZES, maze_eval_env_spec  # noqa: E402

REQUIRED = ("maze2d-umaze", "maze2d-medium")


def bench_controller(episodes: int) -> bool:
    print(f"## controller on the evaluation envs ({episodes} episodes each, seeds 0..)")
    print(f"{'maze':15s} {'reached':>8s} {'steps to goal mean/max':>23s} {'return':>8s} "
          f"{'D4RL-norm':>9s} {'eval len':>8s}")
    ok = True
    for name, m in MAZES.items():
        env = make_env(maze_eval_env_spec(m))
        paths = ShortestPaths(m.layout)
        res = [controller_episode(env, seed, layout=m.layout, paths=paths)
               for seed in range(episodes)]
        env.close()
        n = sum(r["success"] for r in res)
        st = [r["steps_to_goal"] for r in res if r["success"]]
        ret = float(np.mean([r["return"] for r in res]))
        norm = 100 * (ret - m.ref_min_score) / (m.ref_max_score - m.ref_min_score)
        print(f"{name:15s} {n:>4d}/{episodes:<3d} {np.mean(st) if st else float('nan'):>14.1f} / "
              f"{max(st) if st else 0:<6d} {ret:>8.1f} {norm:>9.1f} {m.eval_steps:>8d}")
        if name in REQUIRED and n < episodes:
            ok = False
    return ok


def bench_cli(sizes: dict[str, int]) -> None:
    print("## `oprl collect NAME --steps N` wall clock (subprocess, Minari output)")
    print(f"{'name':20s} {'steps':>9s} {'seconds':>8s} {'steps/s':>9s}  stderr summary")
    tmp = Path(tempfile.mkdtemp(prefix="oprl-bench-"))
    env = dict(os.environ)
    try:
        for name, n in sizes.items():
            out = tmp / name
            t0 = time.perf_counter()
            p = subprocess.run([sys.executable, "-m", "oprl_cli", "collect", name, "--steps",
                                str(n), "-o", str(out)], capture_output=True, text=True,
                               cwd=ROOT, env=env)
            dt = time.perf_counter() - t0
            if p.returncode != 0:
                print(f"{name:20s} FAILED rc={p.returncode}: {p.stderr.strip()}")
                continue
            summary = " ".join(p.stderr.split())[-110:]
            print(f"{name:20s} {n:>9,d} {dt:>8.1f} {n / dt:>9,.0f}  {summary}")
            if name == "maze2d-umaze":
                check_output(out, n)
            shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def check_output(out: Path, n: int) -> None:
    """The result loads with Minari (and recovers its env) and shows in `oprl info`."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
    mds = minari.MinariDataset(str(out / "data"))
    env = mds.recover_environment(eval_env=True)
    env.reset(seed=0)
    env.close()
    p = subprocess.run([sys.executable, "-m", "oprl_cli", "info", str(out), "--json"],
                       capture_output=True, text=True, cwd=ROOT)
    steps = None
    if p.returncode == 0:
        import json

        d = json.loads(p.stdout)
        steps = d.get("steps", (d.get("summary") or {}).get("steps"))
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
    print(f"{'':20s} minari: {mds.total_episodes} episodes, {mds.total_steps:,} steps, eval env "
          f"{env.spec.id}; `oprl info` rc={p.returncode} steps={steps}; {size:.0f} MiB")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller timing runs")
    ap.add_argument("--episodes", type=int, default=20, help="controller episodes per maze")
    a = ap.parse_args()
    print(f"# bench_collect ({'quick' if a.quick else 'full'}), {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.2f}")
    ok = bench_controller(a.episodes)
    if a.quick:
        sizes = {"maze2d-umaze": 100_000, "maze2d-medium": 50_000, "maze2d-large": 50_000,
                 "maze2d-open": 50_000, "halfcheetah-random": 20_000, "hopper-random": 20_000,
                 "cartpole-free": 20_000}
    else:
        sizes = {"maze2d-umaze": 1_000_000, "maze2d-medium": 200_000, "maze2d-large": 200_000,
                 "maze2d-open": 200_000, "halfcheetah-random": 100_000,
                 "hopper-random": 100_000, "cartpole-free": 200_000}
    bench_cli(sizes)
    print("controller requirement (20/20 on umaze and medium):", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
