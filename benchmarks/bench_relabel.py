"""`oprl relabel` wall time: a dataset relabelled with a 7-member ensemble, reading and writing
included, and where the time goes.

Prints, with the load average beside every timing (the machine is shared):
  * the end-to-end wall time of ``oprl relabel DATASET --reward MODEL -o OUT`` run as a
    subprocess (interpreter and torch start-up, reading, the forward pass, writing), once per
    ``--precision``;
  * the same stages timed in this process: read, forward (posterior mean of every transition,
    ``oprl_cli.relabelling.model_rewards``), write (same format as the input), and the forward
    pass's GFLOP/s;
  * with bfloat16 in ``--precision``: the relabelled rewards' largest error relative to
    float32 (of the range and the std) and their Spearman rank correlation, and whether this CPU
    multiplies bfloat16 natively (AMX / AVX512-BF16; without it oneDNN emulates it, slower).

The model is a freshly initialised 7-member ensemble of the paper's MLP (512-256-128-64-32);
its speed does not depend on its weights. Usage::

    python benchmarks/bench_relabel.py --dataset umaze.h5            # oprl HDF5, 1M steps
    python benchmarks/bench_relabel.py --dataset umaze.h5 --precision float32,bfloat16
    python benchmarks/bench_relabel.py --dataset maze2d-umaze        # a Minari folder
    python benchmarks/bench_relabel.py --dataset umaze.h5 --device cuda  # on a GPU

``--device`` (default cpu; cuda or cuda:N) is where the model scores (``oprl relabel --device``,
in this process and in the subprocess runs); off the CPU the "float32 floor" is the FLOPs at
the device's measured rate on the same product (a GPU's is far from its peak at that size),
and ``bfloat16 native`` is always true on a CUDA GPU.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported


def load() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="dataset path (oprl HDF5 or Minari folder)")
    ap.add_argument("--members", type=int, default=7)
    ap.add_argument("--precision", default="float32",
                    help="comma-separated: float32, bfloat16, auto")
    ap.add_argument("--no-cli", action="store_true", help="skip the subprocess runs")
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--device", default="cpu", help="where the model scores: cpu (default), "
                    "cuda or cuda:N")
    args = ap.parse_args()

    import torch

    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import read_dataset, write_dataset
    from oprl_cli.relabelling import model_rewards, output_format_for
    from oprl_cli.reward.model import (RewardConfig, RewardModel, configure_threads,
                                       native_bfloat16, save_reward_model, use_precision)

    from oprl_cli.device import describe, use_device
    from oprl_cli.errors import OprlError

    try:
        dev = use_device(args.device)  # the process's: the model below is made there
    except OprlError as e:  # no such device on this machine
        sys.exit(f"bench_relabel: {e}")
    threads = configure_threads()
    print(f"torch {torch.__version__}, {threads} threads, device {describe(dev)}, bfloat16 "
          f"native on this {'CPU' if dev.type == 'cpu' else 'device'}: {native_bfloat16(dev)}; "
          f"{load()} at start", flush=True)
    work = Path(args.workdir or tempfile.mkdtemp(prefix="oprl-bench-relabel-"))
    work.mkdir(parents=True, exist_ok=True)
    precs = [p.strip() for p in args.precision.split(",") if p.strip()]

    t = time.perf_counter()
    ds = read_dataset(args.dataset)
    t_read = time.perf_counter() - t
    print(f"read {args.dataset}: {len(ds):,} steps in {t_read:.2f} s ({load()})", flush=True)
    cfg = RewardConfig(members=args.members)
    model = RewardModel.create(cfg, ds.obs_dim, ds.act_dim, seed=0)
    mp = save_reward_model(model, work / "reward.h5", Provenance.make(seed=0))
    sizes = [model.in_dim, *cfg.hidden, 1]
    flops = 2 * sum(a * b for a, b in zip(sizes[:-1], sizes[1:])) * len(ds) * args.members
    fmt = output_format_for(ds, None)
    ext = ".h5" if fmt == "hdf5" else ""

    # the float32 floor: the pass's FLOPs at this CPU's single-thread rate on the pass's
    # widest product (a chunk of 2,048 rows x 512 x 256), times the threads
    a_, b_ = torch.randn(2048, cfg.hidden[0]), torch.randn(cfg.hidden[0], cfg.hidden[1])
    o_ = torch.empty(2048, cfg.hidden[1])
    from oprl_cli import fused

    if dev.type == "cpu":
        torch.set_num_threads(1)
        torch.mm(a_, b_, out=o_)
        t = time.perf_counter()
        for _ in range(200):
            torch.mm(a_, b_, out=o_)
        rate = 200 * 2 * a_.numel() * b_.shape[1] / (time.perf_counter() - t)
        torch.set_num_threads(threads)
        floor = flops / (rate * threads)
        print(f"float32 floor: {rate / 1e9:.1f} GFLOP/s per thread on 2048x{cfg.hidden[0]}x"
              f"{cfg.hidden[1]} products x {threads} threads -> {floor:.2f} s for the forward "
              f"pass; step loop: {fused.engine_name()} ({load()})", flush=True)
    else:  # the same product on the device, timed to its end
        a_, b_, o_ = a_.to(dev), b_.to(dev), o_.to(dev)
        torch.mm(a_, b_, out=o_)
        torch.cuda.synchronize(dev)
        t = time.perf_counter()
        for _ in range(2000):
            torch.mm(a_, b_, out=o_)
        torch.cuda.synchronize(dev)
        rate = 2000 * 2 * a_.numel() * b_.shape[1] / (time.perf_counter() - t)
        floor = flops / rate
        print(f"float32 floor: {rate / 1e9:.1f} GFLOP/s on 2048x{cfg.hidden[0]}x{cfg.hidden[1]} "
              f"products on {describe(dev)} -> {floor:.2f} s for the forward pass ({load()})",
              flush=True)
    rewards = {}
    for p in precs:
        use_precision(p)
        t = time.perf_counter()
        r = model_rewards(model, ds)
        dt = time.perf_counter() - t
        rewards[p] = r
        print(f"forward {p}: {dt:.2f} s, {flops / 1e12:.2f} TFLOP, {flops / dt / 1e9:.1f} GFLOP/s "
              f"= {dt / floor:.2f}x the float32 floor ({load()})", flush=True)
    use_precision("float32")
    t = time.perf_counter()
    write_dataset(ds.with_rewards(rewards[precs[0]], {"source": "bench"}), work / f"w{ext}",
                  Provenance.make(seed=0), fmt=fmt)
    print(f"write ({fmt}): {time.perf_counter() - t:.2f} s ({load()})", flush=True)
    if "float32" in rewards and "bfloat16" in rewards:
        from bench_reward_forward import spearman

        a, b = rewards["float32"].astype(np.float64), rewards["bfloat16"].astype(np.float64)
        e = np.abs(b - a)
        print(f"bfloat16 vs float32 rewards: largest error {100 * e.max() / (a.max() - a.min()):.3f}"
              f"% of the range, {100 * e.max() / a.std():.3f}% of the std, mean "
              f"{100 * e.mean() / a.std():.4f}% of the std; Spearman {spearman(a, b):.6f}")

    if not args.no_cli:
        for p in precs:
            out = work / f"cli-{p}{ext}"
            cmd = [sys.executable, "-m", "oprl_cli", "relabel", str(args.dataset), "--reward",
                   str(mp), "--precision", p, "--device", args.device, "-o", str(out),
                   "--force"]
            t = time.perf_counter()
            rc = subprocess.call(cmd, stdout=subprocess.DEVNULL)
            dt = time.perf_counter() - t
            print(f"oprl relabel --precision {p}: {dt:.2f} s wall end to end (rc {rc}; "
                  f"{load()}) = {dt / floor:.2f}x the forward pass's float32 floor; goal <= 26 s: "
                  f"{'met' if rc == 0 and dt <= 26 else 'NOT met'}", flush=True)
    print(f"files in {work}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
