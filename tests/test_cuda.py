"""`--device cuda` against `--device cpu`: every command that takes --device, and the library.

Each test runs the same thing twice, on the CPU and on the ``other`` device, and compares what
came out: the files, leaf by leaf (:func:`compare_outputs`), floats within a stated tolerance,
everything else (integers such as picked pairs and labels, strings, dtypes, shapes, the set of
datasets and attributes) exactly. A file must not depend on the device it was made on
(:mod:`oprl_cli.device`: "Nothing device-specific is ever written to a file"), so apart from
the tolerance the two outputs must be the same file; the only things allowed to differ are
the clock (``created``, ``*_s`` timings, answer times), the ``--device`` word of the recorded
command line, and what a test names itself (e.g. which step loop trained: the compiled one is
CPU-only).

``other`` is a fixture over two devices:

* ``cpu`` (the ``[cpu]`` variants): CPU against CPU. They run in CI, without a GPU: they prove
  that the command lines work and that the comparison itself runs (it must report nothing for
  two runs of the same command made at different times). The tests at the end show that it
  can fail: another seed, a changed dtype, a value moved beyond the tolerance are reported.
* ``cuda`` (the ``[cuda]`` variants, marked ``cuda``): CPU against the GPU. Without one they
  are skipped with the reason; on a machine with one, ``python -m pytest -m cuda
  tests/test_cuda.py`` runs only them (``benchmarks/gpu_check.sh`` does, see PERFORMANCE.md).

Tolerances: :data:`FORWARD` for what one forward pass computes (the same float32 sums in
another order: cuBLAS against MKL or the compiled loop), :data:`TRAINED` for what a dozen or
two optimiser steps made. Measured on the CPU, the compiled step loop against torch's (another
summation order, as a GPU's is) differs by at most 3e-8 in any weight after BC's or IQL's 12
steps here, so 1e-4 leaves three orders of magnitude for the GPU's orders and its atomic
(unordered) sums in the backward passes of gathers; another seed moves every initial weight by
about 1/sqrt(fan_in), 0.1-0.5 here (:func:`test_the_comparison_reports_another_seed`). One
caveat: Adam divides each gradient by its running magnitude, so a gradient component that is
zero up to rounding would take a step of about ``lr`` of either sign on either device; a
failure whose differences are multiples of ``lr`` in a few weights is that, not a device bug.

Sizes are tiny (a 420-step dataset, 16-unit networks, a handful of steps): each run takes well
under a second once torch is up.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
from contextlib import contextmanager
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import oprl_cli.device as device_mod
from reward_helpers import write_synthetic

# ---- the two devices ------------------------------------------------------------------------

HAS_CUDA = torch.cuda.is_available()
NO_CUDA_WHY = (f"needs a CUDA GPU: torch {torch.__version__} sees none ("
               + ("a CPU-only build" if torch.version.cuda is None else
                  "driver or CUDA_VISIBLE_DEVICES") + ")")
DEVICES = [pytest.param("cpu", id="cpu"),
           pytest.param("cuda", id="cuda",
                        marks=[pytest.mark.cuda, pytest.mark.skipif(not HAS_CUDA,
                                                                    reason=NO_CUDA_WHY)])]

#: one forward pass: the same float32 products and sums, in another order
FORWARD = {"rtol": 1e-4, "atol": 1e-5}
#: after a dozen or two optimiser steps (see the module docstring)
TRAINED = {"rtol": 1e-4, "atol": 1e-4}


@pytest.fixture(params=DEVICES)
def other(request) -> str:
    """The device compared with the CPU: ``cpu`` (runs everywhere) or ``cuda``."""
    return request.param


@pytest.fixture(autouse=True)
def _fresh_device(monkeypatch):
    """Every test starts on the library's default (the CPU) and leaves no device behind:
    ``--device`` also sets ``OPRL_DEVICE`` in os.environ, which the in-process runner does not
    undo, and ``--precision`` is process-wide too."""
    import oprl_cli.reward.model as rm

    monkeypatch.setattr(device_mod, "_CURRENT", [None])
    monkeypatch.setenv("OPRL_DEVICE", "")
    monkeypatch.setattr(rm, "DEFAULT_PRECISION", "float32")


@contextmanager
def on_cpu():
    """The process's device is the CPU inside (for module fixtures, which no monkeypatch of
    a test covers)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(device_mod, "_CURRENT", [torch.device("cpu")])
        mp.setenv("OPRL_DEVICE", "cpu")
        yield


# ---- the comparison ---------------------------------------------------------------------------

#: leaves whose *value* is the clock's, not the computation's (their presence is still checked)
VOLATILE = (r"(^|[./@\]])created$", r"_s$", r"(^|[./@])seconds$", r"(^|\|)ds:time$",
            r"(^|[./@])latencies(_s)?(\[\d+\])?$")


def _flatten(obj, key: str, out: dict) -> None:
    if isinstance(obj, dict):
        if not obj:
            out[key] = {}
        for k, v in obj.items():
            _flatten(v, f"{key}.{k}", out)
    elif isinstance(obj, (list, tuple)):
        if obj and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in obj):
            out[key] = np.asarray(obj, dtype=np.float64 if any(isinstance(x, float) for x in obj)
                                  else np.int64)
        elif not obj:
            out[key] = []
        else:
            for i, v in enumerate(obj):
                _flatten(v, f"{key}[{i}]", out)
    else:
        out[key] = obj


def _attr_value(v):
    if isinstance(v, bytes):
        v = v.decode()
    if isinstance(v, str):
        try:
            return json.loads(v)
        except ValueError:
            return v
    if isinstance(v, np.generic):
        return v.item()
    return v


def leaves(path: str | Path) -> dict:
    """Every leaf of an HDF5 or JSON file as ``{key: value}``: a dataset is ``ds:NAME`` (a
    numpy array; strings decoded), an attribute ``attr:GROUP@NAME`` (JSON text parsed and
    flattened, ``attr:@metrics.loss``). A folder: the leaves of every file in it, keyed by
    file name."""
    p = Path(path)
    out: dict = {}
    if p.is_dir():
        for f in sorted(p.iterdir()):
            if f.suffix in (".h5", ".json"):
                out.update({f"{f.name}|{k}": v for k, v in leaves(f).items()})
        return out
    if p.suffix == ".json":
        _flatten(json.loads(p.read_text()), "json:", out)
        return out
    with h5py.File(p, "r") as f:
        def attrs(name, obj):
            for k, v in obj.attrs.items():
                _flatten(_attr_value(v), f"attr:{name}@{k}", out)

        attrs("", f)

        def visit(name, obj):
            attrs(name, obj)
            if isinstance(obj, h5py.Dataset):
                a = obj[()]
                if a.dtype.kind in "OS":
                    a = np.asarray([x.decode() if isinstance(x, bytes) else x
                                    for x in np.ravel(a)], dtype=object).reshape(np.shape(a))
                out[f"ds:{name}"] = a

        f.visititems(visit)
    return out


def _normal_text(s: str, runs: tuple) -> str:
    for r in runs:
        s = s.replace(str(r), "<run>")
    return re.sub(r"\s--device[= ]\S+", "", s)


def compare_outputs(a, b, runs: tuple = (), rtol: float = 0.0, atol: float = 0.0,
                    ignore: tuple = ()) -> list[str]:
    """What differs between outputs ``a`` and ``b`` (files or folders), one line each; empty
    when they are the same file apart from the clock and the device.

    Structure is compared exactly: the same leaves, the same dtypes and shapes. Values:
    floats with ``np.allclose(rtol, atol)``, everything else exactly. ``runs``: the folders
    the two runs wrote into, replaced by ``<run>`` in every string and key (a file records its
    own path and its inputs'); ``--device X`` is taken out of every string (the recorded command
    line). Leaves matching :data:`VOLATILE` or a regex of ``ignore`` are checked for presence
    only."""
    la, lb = ({_normal_text(k, runs): v for k, v in leaves(x).items()} for x in (a, b))
    probs = [f"only in {tag}: {k}" for tag, x, y in (("A", la, lb), ("B", lb, la))
             for k in sorted(set(x) - set(y))]
    skip = [re.compile(r) for r in (*VOLATILE, *ignore)]
    for k in sorted(set(la) & set(lb)):
        va, vb = la[k], lb[k]
        if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
            va, vb = np.asarray(va), np.asarray(vb)
            if va.shape != vb.shape or (va.dtype != vb.dtype and "O" not in
                                        (va.dtype.kind, vb.dtype.kind)) \
                    or (va.dtype.kind == "O") != (vb.dtype.kind == "O"):
                probs.append(f"{k}: {va.dtype}{list(va.shape)} vs {vb.dtype}{list(vb.shape)}")
                continue
        elif type(va) is not type(vb) and not (isinstance(va, (int, float)) and
                                                isinstance(vb, (int, float)) and
                                                not isinstance(va, bool) and
                                                not isinstance(vb, bool)):
            probs.append(f"{k}: {type(va).__name__} vs {type(vb).__name__}")
            continue
        if any(r.search(k) for r in skip):
            continue
        if isinstance(va, np.ndarray):
            if va.dtype.kind in "fc":
                if not np.allclose(va, vb, rtol=rtol, atol=atol, equal_nan=True):
                    d = np.abs(va.astype(np.float64) - vb.astype(np.float64))
                    probs.append(f"{k}: differs by up to {np.nanmax(d):.3g} "
                                 f"(tolerance {atol:g} + {rtol:g} x |value|)")
            elif va.dtype.kind == "O":
                na = [_normal_text(x, runs) if isinstance(x, str) else x for x in va.ravel()]
                nb = [_normal_text(x, runs) if isinstance(x, str) else x for x in vb.ravel()]
                if na != nb:
                    probs.append(f"{k}: {na[:4]} vs {nb[:4]}")
            elif not np.array_equal(va, vb):
                n = int((va != vb).sum())
                probs.append(f"{k}: {n} of {va.size} entries differ ({va.ravel()[:8].tolist()} "
                             f"vs {vb.ravel()[:8].tolist()})")
        elif isinstance(va, float) or isinstance(vb, float):
            if not (math.isclose(va, vb, rel_tol=rtol, abs_tol=atol) or
                    (math.isnan(va) and math.isnan(vb))):
                probs.append(f"{k}: {va!r} vs {vb!r}")
        elif isinstance(va, str):
            if _normal_text(va, runs) != _normal_text(vb, runs):
                probs.append(f"{k}: {va[:120]!r} vs {vb[:120]!r}")
        elif va != vb:
            probs.append(f"{k}: {va!r} vs {vb!r}")
    return probs


def assert_same_output(a, b, runs: tuple = (), tol: dict | None = None, ignore: tuple = ()):
    probs = compare_outputs(a, b, runs, **(tol or {}), ignore=ignore)
    assert not probs, f"{a} and {b} differ:\n  " + "\n  ".join(probs[:40])


def assert_no_device_recorded(path, device: str) -> None:
    """Nothing in the file names the device it was made on, except the command line."""
    if device == "cpu":
        return
    for k, v in leaves(path).items():
        if k.endswith("@command") or k.endswith(".command") or k.endswith("json:.command"):
            continue
        text = " ".join(map(str, np.ravel(v))) if isinstance(v, np.ndarray) else str(v)
        assert "cuda" not in text.lower(), f"{path}: {k} records the device: {text[:200]}"


# ---- shared inputs (made once, on the CPU) ----------------------------------------------------

@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A 420-step synthetic dataset, a pool of 60 pairs, 8 oracle labels, a 3-member ensemble
    fitted on them and an untrained MC-dropout model: the inputs both devices share."""
    from oprl_cli import api
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.reward.model import RewardConfig, RewardModel, save_reward_model

    d = tmp_path_factory.mktemp("cuda")
    with on_cpu():
        ds_path = write_synthetic(d / "ds.h5", n_episodes=8, mean_len=60)
        pool = api.pool(ds_path, d / "pool.h5", length=10, snippets=20, pairs=60,
                        heldout=10).path
        q0 = api.choose_queries(pool, "random", 8, output=d / "q0.h5").path
        lab = api.label(q0, d / "labels.h5").path
        cfg = api.reward_config(members=3, hidden=(16, 8), epochs=3, lr=1e-3)
        ens = api.fit_reward(lab, d / "ensemble.h5", config=cfg, seed=0).path
        ds = read_dataset(ds_path)
        drop = RewardModel.create(RewardConfig(kind="dropout", hidden=(16, 8), mc_samples=8),
                                  ds.obs_dim, ds.act_dim, seed=3)
        drop_path = save_reward_model(drop, d / "dropout.h5", Provenance.make(seed=3))
    return {"dir": d, "ds": ds_path, "pool": Path(pool), "labels": Path(lab),
            "ensemble": Path(ens), "dropout": drop_path}


def _two_runs(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir()
    b.mkdir()
    return a, b


def _run(cli, *args):
    r = cli(*map(str, args))
    assert r.code == 0, f"oprl {' '.join(map(str, args))} exited {r.code}:\n{r.err[-3000:]}"
    return r


# ---- the commands -------------------------------------------------------------------------------

@pytest.mark.parametrize("model", ["ensemble", "dropout"])
def test_relabel(cli, data, tmp_path, other, model):
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "relabel", data["ds"], "--reward", data[model], "--precision", "float32",
             "--device", dev, "-o", d / "out.h5")
    assert_same_output(a / "out.h5", b / "out.h5", (a, b), FORWARD)
    assert_no_device_recorded(b / "out.h5", other)
    from oprl_cli.formats.dataset import read_dataset

    r = read_dataset(b / "out.h5").rewards
    assert r.dtype == np.float32 and np.isfinite(r).all() and r.std() > 0


def test_relabel_auto_precision_is_recorded(cli, data, tmp_path, other):
    """``--precision auto`` resolves per device (bfloat16 where the hardware multiplies it:
    every CUDA GPU, AMX / AVX512-BF16 CPUs); the file records the resolved one, and the
    rewards stay within 2 % of the range of float32's."""
    from oprl_cli.formats.dataset import read_dataset
    from oprl_cli.reward.model import resolve_precision

    _run(cli, "relabel", data["ds"], "--reward", data["ensemble"], "--precision", "float32",
         "--device", "cpu", "-o", tmp_path / "f32.h5")
    _run(cli, "relabel", data["ds"], "--reward", data["ensemble"], "--precision", "auto",
         "--device", other, "-o", tmp_path / "auto.h5")
    got = read_dataset(tmp_path / "auto.h5")
    want = resolve_precision("auto", device_mod.resolve_device(other))
    assert got.meta["reward"]["precision"] == want
    ref = read_dataset(tmp_path / "f32.h5").rewards
    assert np.abs(got.rewards - ref).max() <= 0.02 * (ref.max() - ref.min())


@pytest.mark.parametrize("kind", ["ensemble", "dropout"])
def test_fit_reward(cli, data, tmp_path, other, kind):
    """Training on the device: the initialisation and every random draw (shuffles, dropout
    masks) are made on the CPU (oprl_cli.reward.fit), so the same seed trains the same model."""
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "fit-reward", data["labels"], "--kind", kind, "--members", "3", "--hidden",
             "16,8", "--mc-samples", "8", "--epochs", "4", "--lr", "1e-3", "--seed", "5",
             "--device", dev, "-o", d / "reward.h5")
    assert_same_output(a / "reward.h5", b / "reward.h5", (a, b), TRAINED)
    assert_no_device_recorded(b / "reward.h5", other)
    from oprl_cli.reward.model import load_reward_model

    m = load_reward_model(b / "reward.h5")  # loads on the CPU, whatever made it
    assert m.device.type == "cpu" and m.config.kind == kind
    assert m.metrics["epochs"] == 4 and m.metrics["steps"] > 0


@pytest.mark.parametrize("case", ["ensem-dis-model", "drop-info-model", "ensem-info-labels"])
def test_query(cli, data, tmp_path, other, case):
    """Picked pairs must be the same pairs (exactly), their scores within the forward (or,
    when a model is fitted from --labels first, the trained) tolerance. Float rounding could
    flip a pick only where two candidates' scores, or one member's two snippet returns for the
    hard-vote ensem-dis, lie within rounding (~1e-7 relative) of each other; among the few
    hundred such comparisons here that is too unlikely to excuse a difference, so an agreement
    rate below 1 is reported as a failure, with the pairs, rather than allowed."""
    acq, how = case.rsplit("-", 1)
    src = {"model": ["--model", data["dropout" if acq.startswith("drop") else "ensemble"]],
           "labels": ["--labels", data["labels"]]}[how]
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "query", data["pool"], "--acq", acq, "-n", "6", *src, "--seed", "4",
             "--precision", "float32", "--device", dev, "-o", d / "q.h5")
    assert_same_output(a / "q.h5", b / "q.h5", (a, b), TRAINED if how == "labels" else FORWARD)
    assert_no_device_recorded(b / "q.h5", other)
    from oprl_cli.formats.queries import read_queries

    q = read_queries(b / "q.h5")
    assert len(q) == 6 and q.acquisition == acq and len(set(q.pair_index.tolist())) == 6


def test_label_live_active(cli, data, tmp_path, other, monkeypatch):
    """``label --interactive --oracle --active``: refit after every answer and pick the next
    pair on the device (with the speculative look-ahead's thread)."""
    monkeypatch.setenv("OPRL_TTY", "none")
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "label", "--interactive", "--oracle", "--active", data["pool"], "--model",
             data["ensemble"], "--acq", "ensem-dis", "-n", "4", "--seed", "2", "--precision",
             "float32", "--device", dev, "-o", d / "live.h5")
    assert_same_output(a / "live.h5", b / "live.h5", (a, b), TRAINED)
    # the session's record beside the labels (what a resumed session replays from)
    assert_same_output(a / "live.h5.live.json", b / "live.h5.live.json", (a, b))
    from oprl_cli.formats.labels import read_labels

    lab = read_labels(b / "live.h5")
    assert len(lab) == 4 and all(t.startswith("oracle:") for t in lab.teacher)
    assert_no_device_recorded(b / "live.h5", other)


def test_learn_reward(cli, data, tmp_path, other):
    """The whole active loop: every round's picks, labels and refits, and the final model."""
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "learn-reward", data["ds"], "--acq", "ensem-dis", "--initial", "2",
             "--rounds", "2", "--per-round", "2", "--members", "3", "--hidden", "16,8", "--lr",
             "1e-3", "--length", "10", "--snippets", "20", "--pairs", "60", "--heldout", "10",
             "--precision", "float32", "--seed", "1", "--device", dev, "-o", d / "loop")
    # the folder's own files (pool, queries, labels) are hashed with their creation time in
    # them: their SHA-256s differ between any two runs, so those are checked for presence only
    assert_same_output(a / "loop", b / "loop", (a, b), TRAINED,
                       ignore=(r"sha256$", r"@inputs\.", r"\.inputs\."))
    s = json.loads((b / "loop" / "summary.json").read_text())
    assert s["labels"] == 6 and [h["labels"] for h in s["history"]] == [2, 4, 6]
    for f in ("reward.h5", "labels.h5", "summary.json"):
        assert_no_device_recorded(b / "loop" / f, other)


#: train-policy and the update test: tiny settings per algorithm
ALGOS = {
    "awr": ["--iterations", "2", "--set", "actor_steps=5", "--set", "critic_steps=3"],
    "iql": ["--steps", "12"],
    "cql": ["--steps", "12"],
    "bc": ["--steps", "12"],
    "bcq": ["--steps", "12", "--set", "vae_hidden=[16,16]"],
    "bear": ["--steps", "12", "--set", "vae_hidden=[16,16]", "--set", "warmup_steps=6"],
}


@pytest.mark.parametrize("algo", list(ALGOS))
def test_train_policy(cli, data, tmp_path, other, algo):
    """The policy file (weights, config, spaces, training record) is the same file on both
    devices. The training record says which step loop ran: the compiled one (BC, IQL on the
    CPU) or torch's; off the CPU it is always torch's."""
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "train-policy", data["ds"], "--algo", algo, *ALGOS[algo], "--hidden", "16,16",
             "--batch-size", "32", "--seed", "3", "--device", dev, "-o", d / "policy.h5")
    assert_same_output(a / "policy.h5", b / "policy.h5", (a, b), TRAINED,
                       ignore=(r"@training\.step_loop$",))
    assert_no_device_recorded(b / "policy.h5", other)
    from oprl_cli.formats.policy import read_policy

    pf = read_policy(b / "policy.h5")
    assert pf.algo == algo and pf.training["units"] == pf.training["total"]
    if other != "cpu":
        assert pf.training["step_loop"] == "torch"
    assert all(isinstance(v, np.ndarray) for v in pf.actor_state.values())


@pytest.mark.parametrize("algo,workers", [("awr", "1"), ("bc", "2")])
def test_degradation(cli, tmp_path, other, algo, workers):
    """The GT / Avg / Zero table on the device: trainings in this process (AWR's batched
    engine) or in spawned worker processes, which inherit the device through OPRL_DEVICE; each
    policy is evaluated from its file, on the CPU."""
    if other == "cpu" and workers != "1":
        pytest.skip("CPU-only worker processes are tests/test_degradation.py's (here they "
                    "would add half a minute to CI: two spawned interpreters per run)")
    pytest.importorskip("gymnasium", reason="the Pendulum-v1 evaluation env needs gymnasium")
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.dataset import write_dataset
    from rl_fixtures import pendulum

    pend = tmp_path / "pend.h5"
    write_dataset(pendulum(episodes=4, steps=15), pend, Provenance.make(seed=0))
    budget = {"awr": ["--iterations", "2", "--set", "actor_steps=5", "--set", "critic_steps=3",
                      "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]"],
              "bc": ["--steps", "10", "--set", "hidden=[8]", "--set", "batch_size=16"]}[algo]
    a, b = _two_runs(tmp_path)
    for d, dev in ((a, "cpu"), (b, other)):
        _run(cli, "degradation", pend, "--algo", algo, "--seeds", "1", "--workers", workers,
             *budget, "--eval-episodes", "2", "--device", dev, "-o", d / "deg.json")
    # the table: returns of rollouts of the policies (which are compared at TRAINED below) and
    # the degradation %, a ratio of differences between such returns that magnifies a weight
    # difference by 1 / (GT - min): 1 % for those; the policy files carry the comparison
    assert_same_output(a / "deg.json", b / "deg.json", (a, b), {"rtol": 1e-2, "atol": 1e-2},
                       ignore=(r"\.reused$",))
    res = json.loads((b / "deg.json").read_text())
    for job in res["jobs"]:
        pa = Path(str(job["policy"]).replace(str(b), str(a)))
        assert_same_output(pa, job["policy"], (a, b), TRAINED,
                           ignore=(r"@training\.step_loop$",))
        assert_no_device_recorded(job["policy"], other)


# ---- the library ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ds(data):
    from oprl_cli.formats.dataset import read_dataset

    return read_dataset(data["ds"])


@pytest.mark.parametrize("kind,backend", [("ensemble", "loop"), ("ensemble", "bmm"),
                                          ("dropout", None)])
def test_reward_forward(ds, other, kind, backend):
    """RewardModel's forward pass on the device: every posterior sample's reward and the
    posterior mean, against the same model on the CPU (for the CPU, the loop backend is the
    compiled one where it is built); bfloat16 on the device stays within 2 % of the range."""
    from oprl_cli.reward.model import RewardConfig, RewardModel

    cpu = RewardModel.create(RewardConfig(kind=kind, members=3, hidden=(32, 16), mc_samples=6),
                             ds.obs_dim, ds.act_dim, seed=1)
    dev = cpu.copy().to(other)
    assert dev.device.type == other and all(W.device.type == other for W, _ in dev.layers)
    want = cpu.state_rewards(ds.observations, seed=2, precision="float32")
    got = dev.state_rewards(ds.observations, seed=2, backend=backend, precision="float32",
                            chunk=128)  # several chunks
    assert isinstance(got, np.ndarray) and got.shape == want.shape and got.dtype == np.float32
    np.testing.assert_allclose(got, want, **FORWARD)
    np.testing.assert_allclose(dev.mean_rewards(ds.observations, precision="float32"),
                               cpu.mean_rewards(ds.observations, precision="float32"), **FORWARD)
    low = dev.state_rewards(ds.observations, seed=2, backend=backend, precision="bfloat16")
    assert np.abs(low - want).max() <= 0.02 * (want.max() - want.min())
    # and the weights it would save are the CPU arrays it started from
    for k, v in dev.state_dict().items():
        assert isinstance(v, np.ndarray)
        np.testing.assert_array_equal(v, cpu.state_dict()[k])


@pytest.mark.parametrize("kind", ["ensemble", "dropout"])
def test_reward_fit(ds, data, other, kind):
    """``fit_reward(device=...)``: the same model and metrics as on the CPU."""
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.reward.fit import fit_reward
    from oprl_cli.reward.model import RewardConfig

    labels = read_labels(data["labels"])
    cfg = RewardConfig(kind=kind, members=3, hidden=(16, 8), mc_samples=6, epochs=4, lr=1e-3)
    m_cpu, met_cpu = fit_reward(ds, labels, cfg, seed=7, device="cpu")
    m_dev, met_dev = fit_reward(ds, labels, cfg, seed=7, device=other)
    assert m_dev.device.type == other
    for k, v in m_cpu.state_dict().items():
        np.testing.assert_allclose(m_dev.state_dict()[k], v, **TRAINED, err_msg=k)
    for k in ("final_loss", "train_loss", "train_accuracy"):
        assert met_dev[k] == pytest.approx(met_cpu[k], rel=TRAINED["rtol"], abs=TRAINED["atol"])
    assert met_dev["loss_curve"] == pytest.approx(met_cpu["loss_curve"], rel=TRAINED["rtol"],
                                                  abs=TRAINED["atol"])
    assert met_dev["steps"] == met_cpu["steps"]


#: tiny networks per algorithm, for building one in the library tests
SMALL = {"awr": {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "actor_steps": 4,
                 "critic_steps": 3},
         "bcq": {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "vae_hidden": [16, 16]},
         "bear": {"actor_hidden": [16, 16], "critic_hidden": [16, 16], "vae_hidden": [16, 16],
                  "warmup_steps": 2}}


def _to(batch, dev):
    return dataclasses.replace(batch, **{f.name: getattr(batch, f.name).to(dev)
                                         for f in dataclasses.fields(batch)
                                         if getattr(batch, f.name) is not None})


@pytest.mark.parametrize("algo", list(ALGOS))
def test_rl_update(ds, other, algo):
    """Each algorithm's ``update`` on the device, from the same initial networks (built on the
    CPU, then moved, as the training driver moves them) on the same batches, with the same
    random draws (the updates draw on the CPU's generator and move the numbers,
    :func:`oprl_cli.device.cpu_draw`; each step is seeded alike for both): every step's
    metrics and the whole training state (networks, optimiser state, counters) must match the
    CPU's. This is the arithmetic alone; test_train_policy is the whole training as a user
    runs it (initialisation, batch draws and all)."""
    from oprl_cli.rl.base import flatten_state
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    cfg = make_config(algo, {**SMALL.get(algo, {"hidden": [16, 16]}), "batch_size": 32})
    algos = []
    for dev in ("cpu", other):
        torch.manual_seed(11)
        alg, spaces, norm = build(algo, ds, cfg)
        for m in alg.modules().values():
            m.to(dev)
        algos.append(alg)
    buf = ReplayBuffer(ds, norm, spaces)
    gen = torch.Generator().manual_seed(0)
    extra = {}
    if algo == "awr":  # AWR's update regresses on given targets with given weights
        extra = {"target": torch.randn(len(buf), generator=gen),
                 "weight": torch.rand(len(buf), generator=gen) * 2}
    metrics = ([], [])
    for _ in range(5):
        idx = torch.randint(0, len(buf), (32,), generator=gen)
        batch = buf.batch(idx, **{k: v.index_select(0, idx) for k, v in extra.items()})
        for alg, dev, out in zip(algos, ("cpu", other), metrics):
            with torch.random.fork_rng(devices=[]), torch.device(dev):
                torch.manual_seed(int(idx[0]))  # the same draws for both
                out.append(alg.update(_to(batch, dev)))
    for step, (m_cpu, m_dev) in enumerate(zip(*metrics)):
        assert set(m_cpu) == set(m_dev)
        for k in m_cpu:
            assert m_dev[k] == pytest.approx(m_cpu[k], rel=TRAINED["rtol"],
                                             abs=TRAINED["atol"]), f"step {step}: {k}"
    (a_cpu, meta_cpu), (a_dev, meta_dev) = (flatten_state(alg.state_dict()) for alg in algos)
    assert meta_dev == meta_cpu and set(a_dev) == set(a_cpu)
    for k, v in a_cpu.items():
        assert a_dev[k].dtype == v.dtype and a_dev[k].shape == v.shape, k
        np.testing.assert_allclose(a_dev[k], v, **TRAINED, err_msg=k)


# ---- random draws: the CPU's generator on every device (run without a GPU) ---------------------
# A CUDA generator is another stream: a draw made on the default device (the GPU's, in a CUDA
# training) would train another model from the same seed. The tests below make the default
# device ``meta`` (tensors without data: a draw made there is lost and mixing it with the CPU
# tensors fails), which shows on the CPU that every draw names the CPU.

@pytest.mark.parametrize("algo", list(ALGOS))
def test_training_initialises_on_the_cpu_whatever_the_device(ds, algo):
    """The driver builds (initialises) the networks on the CPU's generator and only then moves
    them to the device: the initial weights are the CPU run's, exactly."""
    from oprl_cli.rl.train import train

    cfg = {**SMALL.get(algo, {"hidden": [16, 16]}), "batch_size": 32}
    built = []

    def grab(alg):
        built.append({k: v.clone() for m in alg.modules().values()
                      for k, v in m.state_dict().items()})

    train(ds, algo, config=cfg, total=0, seed=3, device="cpu", on_build=grab)
    res = train(ds, algo, config=cfg, total=0, seed=3, device=torch.device("meta"),
                on_build=grab)
    want, got = built
    assert set(got) == set(want)
    for k, v in want.items():
        assert got[k].device.type == "cpu", k
        assert torch.equal(got[k], v), k
    assert all(p.device.type == "meta" for p in res.algo.actor.parameters())  # then moved


@pytest.mark.parametrize("algo", list(ALGOS))
def test_training_draws_on_the_cpu_whatever_the_default_device(ds, algo, monkeypatch):
    """Training units (batch indices, sampled actions, VAE noise, CQL's uniform actions; AWR's
    autograd path) on CPU tensors under a ``meta`` default device: bit for bit the units made
    without it, with the global generator left in the same state."""
    from oprl_cli.rl.base import flatten_state
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    monkeypatch.setenv("OPRL_ENGINE", "torch")  # a GPU's step loop (the compiled one is CPU's)
    cfg = make_config(algo, {**SMALL.get(algo, {"hidden": [16, 16]}), "batch_size": 32})
    runs = []
    for default in ("cpu", "meta"):
        torch.manual_seed(11)
        alg, spaces, norm = build(algo, ds, cfg)
        alg.use_engine = False  # AWR: the autograd path (the engine's draws: the next test)
        buf = ReplayBuffer(ds, norm, spaces)
        with torch.device(default):
            ms = [alg.train_unit(buf) for _ in range(3)]
        runs.append((ms, flatten_state(alg.state_dict())[0], torch.get_rng_state()))
    (m0, s0, r0), (m1, s1, r1) = runs
    assert m1 == m0 and torch.equal(r1, r0)
    for k, v in s0.items():
        np.testing.assert_array_equal(s1[k], v, err_msg=k)


def test_awr_engine_draws_on_the_cpu_whatever_the_default_device(ds):
    """The batched AWR engine's batch indices come from each run's CPU generator, whatever the
    default device, and are moved to the engine's device."""
    from oprl_cli.rl.awr_batched import AWREngine
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    torch.manual_seed(11)
    alg, spaces, norm = build("awr", ds, make_config("awr", {**SMALL["awr"], "batch_size": 32}))
    eng = AWREngine([alg], [ReplayBuffer(ds, norm, spaces)], overlap=False)
    gen = alg.critic_gen
    state = gen.get_state()
    want = eng._indices([gen], 5)
    gen.set_state(state)
    with torch.device("meta"):
        got = eng._indices([gen], 5)
    assert got.device.type == "cpu" and torch.equal(got, want)


def test_a_model_moved_to_the_device_saves_the_same_file(ds, tmp_path, other):
    """Where a model's tensors are does not reach its file (exactly), and a file loads onto
    any device."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.reward.model import (RewardConfig, RewardModel, load_reward_model,
                                       save_reward_model)

    m = RewardModel.create(RewardConfig(members=2, hidden=(8,)), ds.obs_dim, ds.act_dim, seed=0)
    save_reward_model(m, tmp_path / "cpu.h5", Provenance.make(seed=0))
    save_reward_model(m.copy().to(other), tmp_path / "dev.h5", Provenance.make(seed=0))
    assert_same_output(tmp_path / "cpu.h5", tmp_path / "dev.h5")  # exactly: no tolerance
    back = load_reward_model(tmp_path / "dev.h5", device=other)
    assert back.device.type == other
    np.testing.assert_allclose(back.mean_rewards(ds.observations[:50], precision="float32"),
                               m.mean_rewards(ds.observations[:50], precision="float32"),
                               **FORWARD)


# ---- the comparison can fail --------------------------------------------------------------------

def test_the_comparison_reports_another_seed(cli, data, tmp_path):
    """The same commands with another --seed (on the CPU): the comparison must report the
    weights, at the tolerances the device tests use."""
    a, b = _two_runs(tmp_path)
    for d, seed in ((a, "0"), (b, "1")):
        _run(cli, "fit-reward", data["labels"], "--members", "3", "--hidden", "16,8",
             "--epochs", "2", "--lr", "1e-3", "--seed", seed, "-o", d / "reward.h5")
        _run(cli, "train-policy", data["ds"], "--algo", "bc", "--steps", "5", "--hidden", "16",
             "--batch-size", "32", "--seed", seed, "-o", d / "policy.h5")
    probs = compare_outputs(a / "reward.h5", b / "reward.h5", (a, b), **TRAINED)
    assert any(p.startswith("ds:weights/layers.0.weight: differs") for p in probs), probs
    assert any(p.startswith("attr:@seed: 0 vs 1") for p in probs), probs
    probs = compare_outputs(a / "policy.h5", b / "policy.h5", (a, b), **TRAINED)
    assert any(p.startswith("ds:actor/net.0.weight: differs") for p in probs), probs
    # rewards relabelled with the two models differ too (at the forward tolerance)
    for d in (a, b):
        _run(cli, "relabel", data["ds"], "--reward", d / "reward.h5", "-o", d / "rel.h5")
    probs = compare_outputs(a / "rel.h5", b / "rel.h5", (a, b), **FORWARD)
    assert any(p.startswith("ds:rewards: differs") for p in probs), probs


def test_the_comparison_reports_format_and_value_changes(data, tmp_path):
    """A copy of a reward-model file, changed one way at a time: each change is reported;
    a change within the tolerance, a new creation time and another folder are not."""
    src = data["ensemble"]
    run_a, run_b = _two_runs(tmp_path)
    ref = run_a / "m.h5"
    shutil.copy(src, ref)

    def changed(edit):
        p = run_b / "m.h5"
        shutil.copy(src, p)
        with h5py.File(p, "r+") as f:
            edit(f)
        return compare_outputs(ref, p, (run_a, run_b), **TRAINED)

    assert changed(lambda f: None) == []

    def touch(f):
        f.attrs["created"] = "2031-01-01T00:00:00+00:00"
        f.attrs["command"] = f.attrs["command"] + " --device cuda"
    assert changed(touch) == []

    def nudge(by):
        def edit(f):
            w = f["weights/layers.1.weight"]
            a = w[()]
            a[0, 0, 0] += by
            w[...] = a
        return edit

    assert changed(nudge(0.5 * TRAINED["atol"])) == []
    probs = changed(nudge(10 * TRAINED["atol"]))
    assert len(probs) == 1 and probs[0].startswith(
        f"ds:weights/layers.1.weight: differs by up to {10 * TRAINED['atol']:.3g}"), probs

    def retype(f):
        a = f["weights/input.std"][()]
        del f["weights/input.std"]
        f["weights/input.std"] = a.astype(np.int32)
    assert changed(retype) == ["ds:weights/input.std: float32[4] vs int32[4]"]

    def extra(f):
        f["weights/device"] = np.zeros(3, np.float32)
    assert changed(extra) == ["only in B: ds:weights/device"]

    def drop_attr(f):
        del f.attrs["seed"]
    assert changed(drop_attr) == ["only in A: attr:@seed"]

    def relabel_metric(f):
        m = json.loads(f.attrs["metrics"])
        m["pairs"] += 1
        m["fit_s"] = 123.0  # a timing: volatile, not reported
        f.attrs["metrics"] = json.dumps(m)
    with h5py.File(ref, "r") as f:
        pairs = json.loads(f.attrs["metrics"])["pairs"]
    assert changed(relabel_metric) == [f"attr:@metrics.pairs: {pairs} vs {pairs + 1}"]


def test_a_cuda_variant_needs_a_gpu():
    """The cuda variants are marked (``-m cuda`` selects them) and skip, with the reason,
    exactly when torch sees no GPU."""
    cuda = DEVICES[1]
    assert any(m.name == "cuda" for m in cuda.marks)
    skip = next(m for m in cuda.marks if m.name == "skipif")
    assert skip.args == (not HAS_CUDA,) and "needs a CUDA GPU" in skip.kwargs["reason"]
    if not HAS_CUDA:
        from oprl_cli.errors import OprlError

        with pytest.raises(OprlError, match="--device cuda"):
            device_mod.resolve_device("cuda")


def test_the_device_in_words(other):
    """What the benchmarks print in their headers: ``cpu``, or the GPU's index and name."""
    words = device_mod.describe(other)
    if other == "cpu":
        assert words == "cpu"
    else:
        assert words == f"cuda:0 ({torch.cuda.get_device_name(0)})"
