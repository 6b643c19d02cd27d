"""Training steps per second of oprl against d3rlpy 2.8.1, measured side by side in one run.

    python benchmarks/bench_vs_d3rlpy.py [--algos bc,iql,cql,bcq,awr] [--seconds 2]
        [--repeats 5] [--threads 1] [--venv PATH] [--no-install] [--precision default]
        [--transitions 100000] [--device cpu] [--json]

d3rlpy cannot share oprl's virtual environment (2.8.1 pins gymnasium 1.0.0, which breaks
gymnasium-robotics), so it runs in its own: ``--venv`` (default
``~/.cache/oprl-bench/d3rlpy-venv``) is created on first use with
``pip install torch==2.13.0 d3rlpy==2.8.1`` (torch pinned to the local CPU build; ``--no-install``
fails instead) and reused afterwards. Its side is ``benchmarks/d3rlpy_worker.py``, started once
as a subprocess and driven over a pipe with one JSON line per command; it builds every algorithm
once and times windows on request.

Equal work on both sides: synthetic data of ``--transitions`` transitions (17-D observations,
6-D actions in [-1, 1], 1,000-step episodes), batch 256, every network 256x256 (actor, critics,
value network, BCQ's VAE encoder and decoder and perturbation network), twin critics,
``--threads`` torch threads in each process (default 1), CQL and BCQ with 10 sampled actions
(d3rlpy's BCQ default is 100), oprl's AWR update (one critic + one actor step) against
d3rlpy's AWAC at batch 256. A timed step is one training step as each library's own training
loop does it: draw a batch from the dataset, one ``update``. oprl runs with the algorithms'
default settings (``--precision`` float32 or bfloat16 overrides the ``precision`` option of the
algorithms that have one; "default" leaves it as a user gets it). Both sides' settings are
printed beside the numbers.

Timing: after a warm-up, ``--repeats`` rounds; in each round, for each algorithm, one window
of ``--seconds`` for oprl and then one for d3rlpy, so that load drift on a shared machine hits
both alike. Reported per algorithm: the median and best steps/s of each side, the ratio of each
adjacent pair of windows (median over the rounds: the headline "ratio"), the best/best ratio,
and the same from CPU time ("cpu ratio": steps per CPU-second of each process, with one thread
close to the uncontended speed), with the load average during that algorithm's rounds. Each
round also times a window of float32 (2048 x 256) @ (256 x 256) products; with the matmul
FLOPs of one oprl step (counted by ``torch.utils.flop_counter``), "ceiling" is the ratio that a
step spending its time in nothing but its matmuls, at that rate, would reach against d3rlpy:
the most any float32 implementation of the same work can show on this CPU.
``--device`` (default cpu; cuda or cuda:N) runs both sides' steps there: oprl's networks and
data are moved to it and its steps run under it as ``oprl train-policy --device`` runs them,
and d3rlpy's algorithms are created with ``create(device="cuda:N")``, whose ``update`` moves
each batch drawn from its dataset to the GPU, as its ``fit()`` does. The matmul window then
times the same product on the device (on a GPU such a small product is bound by its launch,
so the "ceiling" column says little there). ``--json`` prints the whole result as one JSON
object instead of the table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[0]))
sys.path.insert(0, str(HERE))

from oprl_cli import runtime  # noqa: E402

runtime.configure()  # the process settings `oprl` chooses, before torch is imported

D3RLPY_VERSION = "2.8.1"
TORCH_PIN = "torch==2.13.0"
DEFAULT_VENV = Path.home() / ".cache" / "oprl-bench" / "d3rlpy-venv"
PEER = {"bc": "bc", "iql": "iql", "cql": "cql", "bcq": "bcq", "awr": "awac"}
HIDDEN = [256, 256]
BATCH = 256
N_ACTIONS = 10


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def venv_python(venv: Path) -> Path:
    return venv / "bin" / "python"


def venv_ready(venv: Path) -> bool:
    py = venv_python(venv)
    if not py.exists():
        return False
    r = subprocess.run([str(py), "-c", "import d3rlpy, sys; "
                        f"sys.exit(d3rlpy.__version__ != '{D3RLPY_VERSION}')"],
                       capture_output=True)
    return r.returncode == 0


def ensure_venv(venv: Path, install: bool) -> Path:
    """d3rlpy's virtual environment, created (``torch==2.13.0 d3rlpy==2.8.1``) when missing."""
    if venv_ready(venv):
        return venv_python(venv)
    if not install:
        sys.exit(f"bench_vs_d3rlpy: {venv} holds no d3rlpy {D3RLPY_VERSION}; run without "
                 "--no-install to create it, or pass --venv")
    log(f"creating d3rlpy's venv at {venv} (pip install {TORCH_PIN} d3rlpy=={D3RLPY_VERSION}; "
        "a few minutes) ...")
    venv.parent.mkdir(parents=True, exist_ok=True)
    if not venv_python(venv).exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    subprocess.run([str(venv_python(venv)), "-m", "pip", "install", "--quiet", TORCH_PIN,
                    f"d3rlpy=={D3RLPY_VERSION}"], check=True)
    if not venv_ready(venv):
        sys.exit(f"bench_vs_d3rlpy: d3rlpy {D3RLPY_VERSION} did not install into {venv}")
    return venv_python(venv)


class Peer:
    """The d3rlpy worker subprocess."""

    def __init__(self, python: Path, threads: int):
        env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
        env.pop("PYTHONPATH", None)
        self.proc = subprocess.Popen([str(python), str(HERE / "d3rlpy_worker.py")],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, env=env)

    def ask(self, **req) -> dict:
        assert self.proc.stdin and self.proc.stdout
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            sys.exit(f"bench_vs_d3rlpy: the d3rlpy worker exited (code {self.proc.wait()})")
        out = json.loads(line)
        if not out.get("ok"):
            sys.exit(f"bench_vs_d3rlpy: d3rlpy worker: {out.get('error')}\n"
                     f"{out.get('traceback', '')}")
        return out

    def close(self) -> None:
        try:
            self.ask(cmd="quit")
        except SystemExit:
            pass
        self.proc.wait(timeout=30)


#: issue 27's goals: (ratio, in every window rather than the median); AWR has none (its
#: peer, AWAC, is another algorithm)
GOALS = {"bc": (3.0, True), "iql": (3.0, False), "cql": (1.6, False), "bcq": (2.3, False)}


def oprl_settings(algo: str, precision: str | None) -> dict:
    """The oprl config the stepper builds, as printed beside the numbers."""
    from bench_rl import overrides

    from oprl_cli.rl.base import config_to_dict
    from oprl_cli.rl.train import make_config

    d = config_to_dict(make_config(algo, overrides(algo, precision)))
    keep = ("hidden", "actor_hidden", "critic_hidden", "vae_hidden", "batch_size", "n_actions",
            "n_samples", "precision", "lr", "actor_lr", "critic_lr", "expectile", "lmbda",
            "min_q_weight", "lagrange_threshold")
    return {k: d[k] for k in keep if k in d}


def oprl_window(step, seconds: float) -> dict:
    n = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    while True:
        step()
        n += 1
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return {"steps": n, "wall_s": dt, "cpu_s": time.process_time() - c0}


def step_flops(step) -> int:
    """Matrix-multiplication FLOPs of one oprl step (forward and backward), counted by torch."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as fc:
        step()
    return int(fc.get_total_flops())


def matmul_window(seconds: float, rows: int = 2048, device: str = "cpu") -> dict:
    """A window of float32 (rows x 256) @ (256 x 256) products: this core's (or the device's)
    matmul rate now."""
    import torch

    dev = torch.device(device)
    a, b = torch.randn(rows, 256).to(dev), torch.randn(256, 256).to(dev)
    out = torch.empty(rows, 256, device=dev)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    sync()
    n = 0
    t0 = time.perf_counter()
    while True:
        torch.mm(a, b, out=out)
        n += 1
        if n % 64 == 0 or dev.type == "cpu":
            sync()
            dt = time.perf_counter() - t0
            if dt >= seconds:
                return {"flop_s": 2.0 * rows * 256 * 256 * n / dt}


def rates(w: dict) -> tuple[float, float]:
    return w["steps"] / w["wall_s"], w["steps"] / max(w["cpu_s"], 1e-9)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algos", default="bc,iql,cql,bcq,awr",
                    help="oprl algorithms (awr is compared with d3rlpy's awac)")
    ap.add_argument("--seconds", type=float, default=2.0, help="length of one timed window")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds per algorithm")
    ap.add_argument("--threads", type=int, default=1, help="torch threads on each side")
    ap.add_argument("--venv", type=Path, default=DEFAULT_VENV, help="d3rlpy's virtual env")
    ap.add_argument("--no-install", action="store_true", help="fail instead of creating --venv")
    ap.add_argument("--precision", default="default",
                    choices=["default", "float32", "bfloat16"],
                    help="oprl's `precision` option where an algorithm has one (default: "
                    "each algorithm's default)")
    ap.add_argument("--transitions", type=int, default=100_000)
    ap.add_argument("--device", default="cpu", help="where both sides' steps run: cpu "
                    "(default), cuda or cuda:N")
    ap.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    args = ap.parse_args()
    algos = args.algos.split(",")
    bad = [a for a in algos if a not in PEER]
    if bad:
        sys.exit(f"bench_vs_d3rlpy: unknown algorithm(s) {', '.join(bad)}; known: "
                 f"{', '.join(PEER)}")

    from oprl_cli.device import describe, resolve_device
    from oprl_cli.errors import OprlError

    try:
        dev = resolve_device(args.device)
    except OprlError as e:  # no such device on this machine
        sys.exit(f"bench_vs_d3rlpy: {e}")
    peer_device = False if dev.type == "cpu" else f"cuda:{dev.index or 0}"  # d3rlpy's spelling
    python = ensure_venv(args.venv.expanduser(), not args.no_install)
    load0 = os.getloadavg()
    peer = Peer(python, args.threads)
    log("building d3rlpy's algorithms ...")
    info = peer.ask(cmd="setup", algos=[PEER[a] for a in algos], obs_dim=17, act_dim=6,
                    transitions=args.transitions, episode_length=1000, batch_size=BATCH,
                    hidden=HIDDEN, n_action_samples=N_ACTIONS, threads=args.threads, seed=0,
                    device=peer_device)

    from bench_rl import make_stepper, synthetic

    import torch

    from oprl_cli.runtime import set_threads, tune_allocator

    tune_allocator()  # as `oprl train-policy` does
    set_threads(args.threads)
    prec = None if args.precision == "default" else args.precision
    ds = synthetic(args.transitions, 17, 6, 1000)
    results = {}
    for algo in algos:
        log(f"{algo} vs d3rlpy {PEER[algo]} ...")
        step = make_stepper(algo, ds, prec, dev)
        oprl_window(step, min(args.seconds, 1.0))  # warm-up, both sides
        peer.ask(cmd="window", algo=PEER[algo], seconds=min(args.seconds, 1.0))
        # torch counts the FLOPs of the products it runs: those of a compiled step happen in C,
        # so count them on the same algorithm's pure-torch step
        os.environ["OPRL_ENGINE"], prev = "torch", os.environ.get("OPRL_ENGINE")
        try:
            count = make_stepper(algo, ds, prec, dev)
            count()
            flops = step_flops(count)
        finally:
            os.environ.pop("OPRL_ENGINE") if prev is None else os.environ.update(OPRL_ENGINE=prev)
        del count
        peer_flops = peer.ask(cmd="flops", algo=PEER[algo])["flops"]
        la = os.getloadavg()[0]
        ours, theirs, mm = [], [], []
        for _ in range(args.repeats):
            ours.append(oprl_window(step, args.seconds))
            theirs.append(peer.ask(cmd="window", algo=PEER[algo], seconds=args.seconds))
            mm.append(matmul_window(min(args.seconds, 0.5), device=str(dev)))
        lb = os.getloadavg()[0]
        o = [rates(w) for w in ours]
        t = [rates(w) for w in theirs]
        results[algo] = {
            "peer": PEER[algo],
            "oprl": {"median": statistics.median(x[0] for x in o), "best": max(x[0] for x in o),
                     "cpu_best": max(x[1] for x in o), "windows": ours,
                     "settings": oprl_settings(algo, prec)},
            "d3rlpy": {"median": statistics.median(x[0] for x in t),
                       "best": max(x[0] for x in t), "cpu_best": max(x[1] for x in t),
                       "windows": theirs, "settings": info["settings"][PEER[algo]]},
            "ratio": statistics.median(a[0] / b[0] for a, b in zip(o, t)),
            "ratio_min": min(a[0] / b[0] for a, b in zip(o, t)),
            "window_ratios": [a[0] / b[0] for a, b in zip(o, t)],
            "ratio_best": max(x[0] for x in o) / max(x[0] for x in t),
            "cpu_ratio": statistics.median(a[1] / b[1] for a, b in zip(o, t)),
            "load": [la, lb],
            "gflop_per_step": flops / 1e9,
            "d3rlpy_gflop_per_step": peer_flops / 1e9,
            "matmul_gflop_s": statistics.median(w["flop_s"] for w in mm) / 1e9,
            # a step doing only its matmuls, at the rate of a float32 GEMM measured in the
            # same round: the most any float32 implementation of this work reaches
            "ceiling_ratio": statistics.median(w["flop_s"] / flops / b[0]
                                               for w, b in zip(mm, t)),
        }
        del step
    peer.close()
    load1 = os.getloadavg()
    out = {"cores": os.cpu_count(), "device": describe(dev), "threads": args.threads,
           "seconds": args.seconds,
           "repeats": args.repeats, "transitions": args.transitions,
           "oprl_torch": torch.__version__, "d3rlpy": info["versions"],
           "load_start": load0, "load_end": load1, "results": results,
           "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}
    if args.json:
        print(json.dumps(out))
        return
    print(f"oprl vs d3rlpy {info['versions']['d3rlpy']} (torch {torch.__version__} / "
          f"{info['versions']['torch']}), {args.threads} thread(s) each, batch {BATCH}, "
          f"networks {HIDDEN[0]}x{HIDDEN[1]}, 17-D obs, 6-D actions, {args.transitions:,} "
          f"transitions; {args.repeats} alternating windows of {args.seconds:g} s")
    print(f"device {describe(dev)} (d3rlpy: {peer_device or 'cpu'}); cores {os.cpu_count()}; "
          f"load average at start {load0[0]:.2f} {load0[1]:.2f} "
          f"{load0[2]:.2f}, at end {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    print(f"\n{'oprl':5} {'d3rlpy':6} {'oprl/s':>8} {'(best)':>8} {'d3rlpy/s':>9} {'(best)':>8} "
          f"{'ratio':>6} {'min':>5} {'best':>6} {'cpu':>6}  {'load':>9}  {'goal':12} {'GFLOP':>6} "
          f"{'(d3rlpy)':>8} {'ceiling':>7}")
    for algo, r in results.items():
        goal, every = GOALS.get(algo, (None, False))
        if goal is None:
            ok = "-"
        else:
            met = (r["ratio_min"] if every else r["ratio"]) >= goal
            ok = f"{goal:g}x{' all' if every else ''} {'yes' if met else 'NO'}"
        print(f"{algo:5} {r['peer']:6} {r['oprl']['median']:8.1f} {r['oprl']['best']:8.1f} "
              f"{r['d3rlpy']['median']:9.1f} {r['d3rlpy']['best']:8.1f} {r['ratio']:6.2f} "
              f"{r['ratio_min']:5.2f} "
              f"{r['ratio_best']:6.2f} {r['cpu_ratio']:6.2f}  "
              f"{r['load'][0]:4.1f}-{r['load'][1]:<4.1f}"
              f"  {ok:12} {r['gflop_per_step']:6.3f} {r['d3rlpy_gflop_per_step']:8.3f} "
              f"{r['ceiling_ratio']:7.2f}")
    print("(steps/s: median of the windows; ratio: median over rounds of oprl/d3rlpy in adjacent "
          "windows; best: best/best; cpu: the same ratio in steps per CPU-second; GFLOP: matmul "
          "FLOPs of one oprl (d3rlpy) step, forward and backward; ceiling: the ratio a step doing "
          "nothing but those FLOPs at this core's float32 GEMM rate, measured in each round "
          f"(median {statistics.median(r['matmul_gflop_s'] for r in results.values()):.0f} "
          "GFLOP/s), would reach)")
    print("\nsettings:")
    for algo, r in results.items():
        print(f"  oprl {algo}: {json.dumps(r['oprl']['settings'])}")
        print(f"  d3rlpy {r['peer']}: {json.dumps(r['d3rlpy']['settings'])}")
    print("  both: a step = draw a batch of 256 from the dataset + one update; oprl awr's update "
          "= 1 critic + 1 actor step")
    from oprl_cli import fused

    print(f"  oprl's compiled step loop (OPRL_ENGINE={fused.engine_choice()}): "
          f"{fused.engine_name()}; it runs BC's, IQL's, CQL's and BCQ's steps (BEAR's: torch's autograd)")


if __name__ == "__main__":
    main()
