"""d3rlpy's side of ``benchmarks/bench_vs_d3rlpy.py``: run in d3rlpy's own virtual environment.

Never imported by oprl and never run in oprl's venv (d3rlpy 2.8.1 pins gymnasium 1.0.0, which
breaks gymnasium-robotics). The benchmark starts it as a subprocess and talks to it with one
JSON object per line:

    -> {"cmd": "setup", "algos": ["bc", ...], "obs_dim": 17, "act_dim": 6, "transitions": N,
        "episode_length": L, "batch_size": 256, "hidden": [256, 256], "n_action_samples": 10,
        "threads": 1, "seed": 0, "device": false}
    <- {"ok": true, "settings": {algo: {...}}, "versions": {...}}
    -> {"cmd": "window", "algo": "bc", "seconds": 1.0}
    <- {"ok": true, "steps": n, "wall_s": t, "cpu_s": c}
    -> {"cmd": "flops", "algo": "bc"}   (matmul FLOPs of one step, by torch's FlopCounterMode)
    <- {"ok": true, "flops": f}
    -> {"cmd": "quit"}

A timed step is what ``fit()`` does per gradient step: draw a transition batch from the
dataset (``sample_transition_batch``) and ``update`` on it. Errors come back as
``{"ok": false, "error": "..."}``; nothing else is written to stdout. ``device`` is d3rlpy's
``create(device=...)``: false (the CPU, the default) or "cuda:N".
"""

from __future__ import annotations

import json
import os
import sys
import time
import traceback


_PROTO = None  # the protocol's stream: the original stdout (everything else goes to stderr)


def _out(obj) -> None:
    _PROTO.write(json.dumps(obj) + "\n")
    _PROTO.flush()


def _dataset(req):
    import numpy as np
    from d3rlpy.dataset import MDPDataset

    T, D, A, L = req["transitions"], req["obs_dim"], req["act_dim"], req["episode_length"]
    rng = np.random.default_rng(req.get("seed", 0))
    obs = rng.normal(size=(T, D)).astype(np.float32)
    acts = rng.uniform(-1, 1, (T, A)).astype(np.float32)
    rew = rng.normal(size=T).astype(np.float32)
    term = np.zeros(T, np.float32)
    tout = np.zeros(T, np.float32)
    tout[L - 1::L] = 1.0
    tout[-1] = 1.0
    return MDPDataset(observations=obs, actions=acts, rewards=rew, terminals=term,
                      timeouts=tout)


def _configs(req):
    import d3rlpy
    from d3rlpy.models.encoders import VectorEncoderFactory

    def enc():
        return VectorEncoderFactory(hidden_units=list(req["hidden"]))

    B = req["batch_size"]
    N = req["n_action_samples"]
    a = d3rlpy.algos
    return {
        "bc": a.BCConfig(batch_size=B, encoder_factory=enc()),
        "iql": a.IQLConfig(batch_size=B, actor_encoder_factory=enc(),
                           critic_encoder_factory=enc(), value_encoder_factory=enc()),
        "cql": a.CQLConfig(batch_size=B, actor_encoder_factory=enc(),
                           critic_encoder_factory=enc(), n_action_samples=N),
        "bcq": a.BCQConfig(batch_size=B, actor_encoder_factory=enc(),
                           critic_encoder_factory=enc(), imitator_encoder_factory=enc(),
                           n_action_samples=N),
        "awac": a.AWACConfig(batch_size=B, actor_encoder_factory=enc(),
                             critic_encoder_factory=enc()),
    }


def _describe(cfg) -> dict:
    d = {}
    for k in ("batch_size", "n_critics", "n_action_samples", "policy_type", "learning_rate",
              "actor_learning_rate", "critic_learning_rate", "imitator_learning_rate",
              "conservative_weight", "alpha_threshold", "expectile", "lam", "rl_start_step"):
        if hasattr(cfg, k):
            d[k] = getattr(cfg, k)
    for k in ("encoder_factory", "actor_encoder_factory", "critic_encoder_factory",
              "value_encoder_factory", "imitator_encoder_factory"):
        f = getattr(cfg, k, None)
        if f is not None:
            d[k.replace("_factory", "")] = list(getattr(f, "hidden_units", []))
    return d


def main() -> None:
    global _PROTO
    # d3rlpy logs to stdout: keep the real stdout for the protocol, send the rest to stderr
    _PROTO = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    import torch

    algos: dict = {}
    ds = None
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            req = json.loads(line)
            cmd = req.get("cmd")
            if cmd == "quit":
                _out({"ok": True})
                return
            if cmd == "setup":
                import d3rlpy

                torch.set_num_threads(int(req.get("threads", 1)))
                d3rlpy.seed(int(req.get("seed", 0)))
                ds = _dataset(req)
                cfgs = _configs(req)
                settings = {}
                for name in req["algos"]:
                    algo = cfgs[name].create(device=req.get("device", False))
                    algo.build_with_dataset(ds)
                    algos[name] = algo
                    settings[name] = _describe(cfgs[name])
                _out({"ok": True, "settings": settings,
                      "versions": {"d3rlpy": d3rlpy.__version__, "torch": torch.__version__,
                                   "threads": torch.get_num_threads(),
                                   "device": str(req.get("device", False) or "cpu")}})
            elif cmd == "flops":
                from torch.utils.flop_counter import FlopCounterMode

                algo = algos[req["algo"]]
                batch = ds.sample_transition_batch(algo.config.batch_size)
                with FlopCounterMode(display=False) as fc:
                    algo.update(batch)
                _out({"ok": True, "flops": int(fc.get_total_flops())})
            elif cmd == "window":
                algo = algos[req["algo"]]
                B = algo.config.batch_size
                seconds = float(req["seconds"])
                n = 0
                t0 = time.perf_counter()
                c0 = time.process_time()
                while True:
                    algo.update(ds.sample_transition_batch(B))
                    n += 1
                    dt = time.perf_counter() - t0
                    if dt >= seconds:
                        break
                _out({"ok": True, "steps": n, "wall_s": dt, "cpu_s": time.process_time() - c0})
            else:
                _out({"ok": False, "error": f"unknown command {cmd!r}"})
        except Exception as e:  # report, keep serving
            _out({"ok": False, "error": f"{type(e).__name__}: {e}",
                  "traceback": traceback.format_exc()})


if __name__ == "__main__":
    main()
