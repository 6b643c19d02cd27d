"""Peak resident memory of `oprl pool`, `oprl relabel` (and `oprl export` when present) on a
dataset larger than we would want in memory: 10M steps by default.

The dataset is synthetic and made quickly: an oprl HDF5 file of random arrays written chunk by
chunk (HalfCheetah's widths: 17-dimensional observations, 6-dimensional actions; episodes of
1,000 steps), about 1.7 GB on disk, in a temporary folder under /tmp that is deleted at the end.
Each command runs as its own subprocess; its peak resident set size is the ``ru_maxrss`` that
``os.wait4`` reports for it. (Linux carries a process's peak RSS across fork and exec, so this
parent stays lean -- it imports neither numpy nor oprl; the dataset and the model file are made
by subprocesses -- or the parent's own size would show up in every measurement.) The target (issue 10): pool and relabel under 2 GiB on 10M steps.

For contrast, ``--whole-read`` also measures loading the dataset whole (``read_dataset``),
which is what the commands did before they streamed.

Usage::

    python benchmarks/bench_memory.py                     # 10M steps
    python benchmarks/bench_memory.py --steps 1000000     # quicker
    python benchmarks/bench_memory.py --whole-read --reward model --reward gt
    python benchmarks/bench_memory.py --format minari     # a Minari folder, as the hub's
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

ROOT = Path(__file__).resolve().parents[1]

GIB = 1 << 30


def make_dataset(path: Path, steps: int, obs_dim: int, act_dim: int, ep_len: int,
                 seed: int = 0, chunk: int = 1 << 17) -> Path:
    """A random oprl HDF5 dataset of ``steps`` rows, written ``chunk`` rows at a time."""
    import numpy as np

    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import write_hdf5_chunks

    rng = np.random.default_rng(seed)
    starts = np.arange(0, steps, ep_len, dtype=np.int64)

    def chunks():
        for i in range(0, steps, chunk):
            j = min(i + chunk, steps)
            n = j - i
            rows = np.arange(i, j)
            last = ((rows + 1) % ep_len == 0) | (rows == steps - 1)
            obs = rng.standard_normal((n, obs_dim), dtype=np.float32)
            yield {"observations": obs, "next_observations": obs + 0.01,
                   "actions": rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
                   "rewards": rng.standard_normal(n, dtype=np.float32),
                   "terminals": np.zeros(n, bool), "timeouts": last}

    meta = {"name": "synthetic-10m", "description": "random arrays for bench_memory.py",
            "observation_space": {"type": "box", "shape": [obs_dim]},
            "action_space": {"type": "box", "shape": [act_dim], "low": [-1.0] * act_dim,
                             "high": [1.0] * act_dim},
            "gt_reward": None}
    return write_hdf5_chunks(path, chunks(), steps=steps, obs_dim=obs_dim,
                             actions=((act_dim,), np.float32), episode_starts=starts,
                             meta=meta, prov=Provenance.make(seed=seed))


def make_minari(folder: Path, steps: int, obs_dim: int, act_dim: int, ep_len: int,
                seed: int = 0, batch: int = 100) -> Path:
    """A random Minari dataset (hdf5 backend) of ``steps`` rows, as the hub lays one out,
    written ``batch`` episodes at a time through Minari's own API (create, then
    ``update_dataset_from_buffer``)."""
    import warnings

    import gymnasium as gym
    import numpy as np

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import minari
        from minari.data_collector import EpisodeBuffer

    rng = np.random.default_rng(seed)
    n_eps = -(-steps // ep_len)
    os.environ["MINARI_DATASETS_PATH"] = str(folder)
    dsid = "bench/synthetic-v0"

    def buffers(first, last):
        out = []
        for e in range(first, last):
            n = min(ep_len, steps - e * ep_len)
            out.append(EpisodeBuffer(
                id=e, observations=rng.standard_normal((n + 1, obs_dim), dtype=np.float32),
                actions=rng.uniform(-1, 1, (n, act_dim)).astype(np.float32),
                rewards=rng.standard_normal(n, dtype=np.float32),
                terminations=np.zeros(n, bool), truncations=np.eye(n, dtype=bool)[-1]))
        return out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.create_dataset_from_buffers(
            dsid, buffers(0, min(batch, n_eps)),
            observation_space=gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32),
            action_space=gym.spaces.Box(-1, 1, (act_dim,), np.float32), algorithm_name="random",
            author="bench_memory.py", description="random arrays")
        for first in range(batch, n_eps, batch):
            ds.update_dataset_from_buffer(buffers(first, min(first + batch, n_eps)))
    return folder / dsid


def small_model(path: Path, obs_dim: int, act_dim: int) -> Path:
    """A reward-model file (1 member, 64x64: the forward pass is not what is measured here)."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.reward.model import RewardConfig, RewardModel, save_reward_model


    m = RewardModel.create(RewardConfig(members=1, hidden=(64, 64)), obs_dim, act_dim, 0)
    return save_reward_model(m, path, Provenance.make(seed=0))


def peak_rss(cmd: list[str], cwd: Path) -> tuple[int, float, int, str]:
    """(peak RSS in bytes, wall seconds, exit code, stderr tail) of one subprocess."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    lines = err.strip().splitlines()
    return ru.ru_maxrss * 1024, wall, p.returncode, lines[-1] if lines else ""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000_000)
    ap.add_argument("--obs-dim", type=int, default=17)
    ap.add_argument("--act-dim", type=int, default=6)
    ap.add_argument("--episode-length", type=int, default=1000)
    ap.add_argument("--reward", action="append", default=None,
                    help="relabel reward sources to measure: model (a small reward-model "
                    "file), zero, gt, random (the paper's 512-256-128-64-32 net: slow on 10M "
                    "steps on 2 cores) (default: model and zero)")
    ap.add_argument("--whole-read", action="store_true",
                    help="also measure read_dataset (loading the dataset whole)")
    ap.add_argument("--dir", default="/tmp", help="where the temporary dataset goes")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder")
    ap.add_argument("--format", choices=["hdf5", "minari"], default="hdf5",
                    help="the dataset's format: oprl HDF5 (written in chunks, fast) or a Minari "
                    "folder (hdf5 backend, written through Minari: slower)")
    ap.add_argument("--make", choices=["dataset", "minari", "model"], help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.make:  # a helper subprocess: the heavy imports happen here, not in the parent
        sys.path.insert(0, str(ROOT))
        if a.make == "dataset":
            make_dataset(Path(a.out), a.steps, a.obs_dim, a.act_dim, a.episode_length)
        elif a.make == "minari":
            make_minari(Path(a.out), a.steps, a.obs_dim, a.act_dim, a.episode_length)
        else:
            small_model(Path(a.out), a.obs_dim, a.act_dim)
        return
    dims = ["--steps", str(a.steps), "--obs-dim", str(a.obs_dim), "--act-dim", str(a.act_dim),
            "--episode-length", str(a.episode_length)]
    rewards = a.reward or ["model", "zero"]
    work = Path(tempfile.mkdtemp(prefix="oprl-bench-memory-", dir=a.dir))
    py = sys.executable
    oprl = [py, "-m", "oprl_cli"]
    env_note = f"load {os.getloadavg()[0]:.1f} (1 min), {os.cpu_count()} CPUs"
    try:
        t0 = time.perf_counter()
        if a.format == "hdf5":
            data = work / "big.h5"
            subprocess.run([py, __file__, "--make", "dataset", "--out", str(data), *dims],
                           check=True)
            size = data.stat().st_size
        else:
            subprocess.run([py, __file__, "--make", "minari", "--out", str(work / "root"),
                            *dims], check=True)
            data = work / "root" / "bench" / "synthetic-v0"
            size = (data / "data" / "main_data.hdf5").stat().st_size
        in_mem = a.steps * (2 * a.obs_dim + a.act_dim + 1) * 4 + 2 * a.steps
        print(f"dataset ({a.format}): {a.steps:,} steps, obs {a.obs_dim}, act {a.act_dim}: {size / GIB:.2f} "
              f"GiB on disk, {in_mem / GIB:.2f} GiB as arrays in memory; made in "
              f"{time.perf_counter() - t0:.1f} s ({env_note})")
        runs = [("python -c pass (baseline)", [py, "-c", "pass"]),
                ("pool", oprl + ["pool", str(data), "-o", str(work / "big.pool.h5")])]
        for r in rewards:
            src = r
            if r == "model":
                src = str(work / "small.reward.h5")
                subprocess.run([py, __file__, "--make", "model", "--out", src, *dims], check=True)
            runs.append((f"relabel --reward {r}" + (" (1x 64x64)" if r == "model" else ""),
                         oprl + ["relabel", str(data), "--reward", src, "-o",
                                 str(work / f"relabeled-{r}")
                                 + (".h5" if a.format == "hdf5" else "")]))
        have_export = subprocess.run(oprl + ["export", "--help"], capture_output=True).returncode \
            == 0
        if have_export:
            runs.append(("export --format d4rl",
                         oprl + ["export", str(data), "--format", "d4rl", "-o",
                                 str(work / "big.d4rl.hdf5")]))
        if a.whole_read:
            runs.append(("read_dataset (whole, for contrast)",
                         [py, "-c", "import sys; from oprl_cli.formats.dataset import "
                          "read_dataset; read_dataset(sys.argv[1])", str(data)]))
        print(f"{'command':<36} {'peak RSS':>10} {'wall':>8}  result")
        for name, cmd in runs:
            rss, wall, code, err = peak_rss(cmd, work)
            verdict = "ok" if code == 0 else f"exit {code}: {err}"
            if code == 0 and name.split()[0] in ("pool", "relabel", "export"):
                verdict += ", under 2 GiB" if rss < 2 * GIB else ", OVER 2 GiB"
            print(f"{name:<36} {rss / GIB:>8.3f} G {wall:>7.1f}s  {verdict}", flush=True)
            for f in work.glob("relabeled-*"):  # keep the disk use to one extra copy
                shutil.rmtree(f) if f.is_dir() else f.unlink()
        if not have_export:
            print("export: `oprl export` is not in this checkout; not measured")
        print(f"({env_note} at the end)")
    finally:
        if a.keep:
            print(f"kept {work}")
        else:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
