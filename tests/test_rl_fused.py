"""The compiled step loop (oprl_cli/fused_steps.c via oprl_cli.fused): each mode's block
of SGD steps equals the pure-torch steps of the AWR engine within float rounding, the value
pass's forward equals StackedMLP's, BC's, IQL's, CQL's and BCQ's compiled updates equal their
autograd steps, a training through either loop gives the same policy, and
when the library cannot be built training falls back (auto) or stops with a clear error
(compiled)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from oprl_cli.errors import OprlError
from oprl_cli import fused
from oprl_cli.rl.awr_batched import AWREngine, StackedMLP, StackedSGD


def mlp(dims, seed):
    torch.manual_seed(seed)
    layers = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def lib():
    return fused.library(required=True)  # must build on every machine the suite runs on


def stacks(dims, K, momentum):
    nets = [mlp(dims, k) for k in range(K)]
    net = StackedMLP(nets)
    opt = StackedSGD(net.params, 0.01, momentum)
    opt.ensure_buffers()
    if opt.bufs is not None:  # non-zero momentum state, as after some steps
        g = torch.Generator().manual_seed(1)
        for b in opt.bufs:
            b.copy_(torch.randn(b.shape, generator=g) * 0.01)
    return net, opt


def torch_steps(net, opt, mode, X, Y, Wt, inv_var=1.0, lam=0.0):
    """The pure-torch loop of AWREngine (critic_phase / actor_runs), for comparison."""
    n, K, B = X.shape[:3]
    inv_b = 1.0 / B
    R = torch.empty(n, K, B, net.W[-1].shape[2])
    V = torch.empty_like(R)
    acc = torch.zeros(K)
    for j in range(n):
        out, hs = net.forward(X[j])
        if mode == "critic":
            g = torch.sub(out, Y[j], out=R[j]) * inv_b
        elif mode == "gaussian":
            g = torch.sub(Y[j], out, out=R[j]) * (Wt[j] * (-inv_var * inv_b))
            if lam:
                g.add_(torch.sub(out, out.clamp(-1.0, 1.0), out=V[j]), alpha=lam * inv_b)
        else:
            logp_all = torch.log_softmax(out, -1)
            acc.sub_((Wt[j] * logp_all.gather(2, Y[j])).sum((1, 2)), alpha=inv_b)
            g = logp_all.exp_()
            g.scatter_add_(2, Y[j], torch.full_like(Wt[j], -1.0))
            g.mul_(Wt[j] * inv_b)
        opt.step(net.backward(hs, g))
    return R, V, acc


def block(mode, dims, K, n=6, B=32, seed=0):
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, K, B, dims[0], generator=g)
    Wt = torch.rand(n, K, B, 1, generator=g) * 2
    if mode == "discrete":
        Y = torch.randint(0, dims[-1], (n, K, B, 1), generator=g)
    elif mode == "gaussian":
        Y = torch.rand(n, K, B, dims[-1], generator=g) * 2 - 1
    else:
        Y = torch.randn(n, K, B, 1, generator=g)
    return X, Y, Wt


@pytest.mark.parametrize("mode,dims", [
    ("critic", [5, 32, 16, 1]),
    ("gaussian", [5, 32, 16, 2]),     # a narrow output (hand-written loops)
    ("gaussian", [3, 24, 20]),        # one hidden layer, a wide output (BLAS)
    ("discrete", [4, 32, 16, 3]),
    ("discrete", [4, 16, 12]),
])
@pytest.mark.parametrize("momentum", [0.9, 0.0])
def test_a_compiled_block_equals_the_torch_steps(mode, dims, momentum):
    K = 3
    X, Y, Wt = block(mode, dims, K)
    lam = 0.7 if mode == "gaussian" else 0.0
    inv_var = 2.5
    a_net, a_opt = stacks(dims, K, momentum)
    Ra, Va, acc_a = torch_steps(a_net, a_opt, mode, X, Y, Wt, inv_var, lam)
    b_net, b_opt = stacks(dims, K, momentum)
    n, _, B = X.shape[:3]
    R = torch.empty(n, K, B, dims[-1]) if mode != "discrete" else None
    V = torch.empty(n, K, B, dims[-1]) if lam else None
    acc = torch.zeros(K)
    fused.sgd_steps(lib(), b_net.W, b_net.b, b_opt.bufs, mode, X, lr=b_opt.lr,
                    momentum=b_opt.momentum, inv_b=1.0 / B, Y=Y,
                    Wt=None if mode == "critic" else Wt, R=R, V=V, acc=acc,
                    inv_var=inv_var, lam=lam)
    for pa, pb in zip(a_net.params, b_net.params):
        np.testing.assert_allclose(pb.numpy(), pa.numpy(), rtol=0, atol=2e-5)
    if momentum:
        for ba, bb in zip(a_opt.bufs, b_opt.bufs):
            np.testing.assert_allclose(bb.numpy(), ba.numpy(), rtol=0, atol=2e-5)
    if mode == "discrete":
        np.testing.assert_allclose(acc.numpy(), acc_a.numpy(), rtol=1e-5, atol=1e-5)
    else:
        np.testing.assert_allclose(R.numpy(), Ra.numpy(), rtol=0, atol=2e-5)
    if lam:
        np.testing.assert_allclose(V.numpy(), Va.numpy(), rtol=0, atol=2e-5)
    # the steps moved the weights (the comparison is not between two untouched copies)
    fresh, _ = stacks(dims, K, momentum)
    assert not torch.allclose(fresh.W[0], b_net.W[0])


def test_a_discrete_action_out_of_range_is_an_error_not_a_write_out_of_bounds():
    net, opt = stacks([4, 8, 3], 1, 0.9)
    X, Y, Wt = block("discrete", [4, 8, 3], 1)
    Y[0, 0, 0, 0] = 3
    with pytest.raises(OprlError, match="out of range"):
        fused.sgd_steps(lib(), net.W, net.b, opt.bufs, "discrete", X, lr=0.01, momentum=0.9,
                        inv_b=1 / 32, Y=Y, Wt=Wt, acc=torch.zeros(1))


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("shared", [True, False])
def test_the_compiled_forward_pass_equals_stacked_mlp(shared, threads):
    K, n = 3, 1000
    net, _ = stacks([4, 32, 16, 1], K, 0.0)
    g = torch.Generator().manual_seed(0)
    x = torch.randn(n, 4, generator=g) if shared else torch.randn(K, n, 4, generator=g)
    want = torch.empty(K, n, 1)
    net.evaluate_into(x, want, [])
    got = torch.empty(K, n, 1)
    work: list = []
    for i in range(0, n, 300):  # slices along n (the value pass's chunks), small work chunks
        fused.forward_into(lib(), net.W, net.b, x[..., i:i + 300, :], got[:, i:i + 300], work,
                           chunk=16, threads=threads)
    np.testing.assert_allclose(got.numpy(), want.numpy(), rtol=1e-5, atol=1e-5)


def test_the_library_is_cached_per_source_and_machine(tmp_path, monkeypatch):
    monkeypatch.setenv("OPRL_CACHE_DIR", str(tmp_path))
    p = fused.build()
    assert p.parent == tmp_path and p.exists()
    mtime = p.stat().st_mtime_ns
    assert fused.build() == p and p.stat().st_mtime_ns == mtime  # built once
    assert not list(tmp_path.glob("*.tmp.so"))  # no temporary file left behind


@pytest.fixture
def no_compiler(monkeypatch, tmp_path):
    monkeypatch.setenv("OPRL_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(fused, "_compiler", lambda: None)
    fused.reset()
    yield
    fused.reset()


def test_without_a_compiler_auto_falls_back_with_one_warning(no_compiler, monkeypatch):
    monkeypatch.setenv("OPRL_ENGINE", "auto")
    with pytest.warns(UserWarning, match="no C compiler"):
        assert fused.library() is None
    assert fused.engine_name() == "torch"  # and no second warning (pytest would not fail on
    # one, so count them)
    import warnings
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        fused.library()
    assert not w


def test_without_a_compiler_engine_compiled_is_a_clear_error(no_compiler, monkeypatch):
    monkeypatch.setenv("OPRL_ENGINE", "compiled")
    with pytest.raises(OprlError, match="OPRL_ENGINE=compiled.*no C compiler"):
        fused.library()


def test_a_bad_engine_name_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("OPRL_ENGINE", "fast")
    with pytest.raises(OprlError, match="OPRL_ENGINE='fast'"):
        fused.engine_choice()


def test_a_training_through_either_loop_gives_the_same_policy(monkeypatch):
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config
    from test_rl_awr_batched import episodic

    ds = episodic()
    cfg = make_config("awr", {"actor_hidden": [32, 16], "critic_hidden": [32, 16],
                              "actor_steps": 60, "critic_steps": 30, "batch_size": 64})
    out = {}
    for loop in ("torch", "compiled"):
        torch.manual_seed(0)
        algo, spaces, norm = build("awr", ds, cfg)
        e = AWREngine([algo], [ReplayBuffer(ds, norm, spaces, 0)], overlap="off",
                      step_loop=loop)
        assert e.engine == loop
        for _ in range(3):
            e.train_unit(None)
        e.write_back()
        out[loop] = [p.detach().clone() for p in (*algo.actor.parameters(),
                                                  *algo.critic.parameters())]
    start = mlp([3, 32, 16, 1], 0)  # not the trained weights
    for a, b in zip(out["torch"], out["compiled"]):
        np.testing.assert_allclose(b.numpy(), a.numpy(), rtol=0, atol=1e-4)
    assert not torch.allclose(out["compiled"][-1], start[-1].bias.detach())


def bc_train(ds, loop, monkeypatch, total=300, **cfg):
    from oprl_cli.rl.train import train

    monkeypatch.setenv("OPRL_ENGINE", loop)
    used = []

    def hook(algo):
        used.append(algo)

    res = train(ds, "bc", config={"hidden": [32, 16], **cfg}, total=total, seed=0, threads=1,
                on_build=hook)
    algo = used[0]
    # the loop asked for ran: every step but the first (which makes Adam's state) compiled
    assert (algo._fast.calls if algo._fast else 0) == (total - 1 if loop == "compiled" else 0)
    return res


@pytest.mark.parametrize("data", ["behaviour_mean", "chain"])
def test_bc_through_the_compiled_step_equals_the_autograd_step(data, monkeypatch):
    """Continuous (fixed-std Gaussian: MSE on the mean) and discrete (cross-entropy) BC: the
    same policy, Adam state and losses either way, within float rounding."""
    import rl_fixtures

    ds = getattr(rl_fixtures, data)()
    a = bc_train(ds, "torch", monkeypatch)
    b = bc_train(ds, "compiled", monkeypatch)
    sa, sb = a.algo.actor.state_dict(), b.algo.actor.state_dict()
    for k in sa:
        np.testing.assert_allclose(sb[k].numpy(), sa[k].numpy(), rtol=0, atol=2e-4, err_msg=k)
    oa, ob = a.algo.opt.state_dict()["state"], b.algo.opt.state_dict()["state"]
    for i in oa:
        assert float(ob[i]["step"]) == float(oa[i]["step"]) == 300
        np.testing.assert_allclose(ob[i]["exp_avg_sq"].numpy(), oa[i]["exp_avg_sq"].numpy(),
                                   rtol=1e-3, atol=1e-7)


def test_compiled_bc_still_learns_the_behaviour_mean(monkeypatch):
    from rl_fixtures import behaviour_mean

    ds = behaviour_mean()
    res = bc_train(ds, "compiled", monkeypatch, total=400)
    x = np.linspace(-0.8, 0.8, 9, dtype=np.float32)
    a = res.algo.actor.act(np.stack([x, np.zeros_like(x)], 1))[:, 0]
    assert np.abs(a - 0.5 * x).max() < 0.1, a


def test_bfloat16_bc_keeps_the_autograd_step(monkeypatch):
    from rl_fixtures import behaviour_mean

    bc_train(behaviour_mean(), "torch", monkeypatch, total=20, precision="bfloat16")
    from oprl_cli.rl.train import train

    monkeypatch.setenv("OPRL_ENGINE", "compiled")
    got = []
    train(behaviour_mean(), "bc", config={"hidden": [32, 16], "precision": "bfloat16"},
          total=20, seed=0, threads=1, on_build=got.append)
    assert got[0]._fast is False  # bfloat16: no compiled step


def iql_train(ds, loop, monkeypatch, total=200, **cfg):
    from oprl_cli.rl.train import train

    monkeypatch.setenv("OPRL_ENGINE", loop)
    used = []
    res = train(ds, "iql", config={"hidden": [32, 16], "batch_size": 64, **cfg}, total=total,
                seed=0, threads=1, on_build=used.append)
    f = used[0]._fast
    assert (f.calls if f else 0) == (total - 1 if loop == "compiled" else 0)
    return res


def test_iql_through_the_compiled_step_equals_the_autograd_step(monkeypatch):
    """Value, twin critics, their Polyak targets, the tanh-mean actor and its learned log-std,
    and Adam's state: the same after 200 steps either way, within float rounding."""
    from test_rl_awr_batched import episodic

    ds = episodic()
    a = iql_train(ds, "torch", monkeypatch)
    b = iql_train(ds, "compiled", monkeypatch)
    for name in ("actor", "q", "q_target", "v"):
        sa = getattr(a.algo, name).state_dict()
        sb = getattr(b.algo, name).state_dict()
        for k in sa:
            if sa[k].dtype.is_floating_point:
                np.testing.assert_allclose(sb[k].numpy(), sa[k].numpy(), rtol=0, atol=5e-4,
                                           err_msg=f"{name}.{k}")
    oa, ob = a.algo.opt.state_dict()["state"], b.algo.opt.state_dict()["state"]
    assert all(float(ob[i]["step"]) == float(oa[i]["step"]) == 200 for i in oa)
    start = iql_train(ds, "torch", monkeypatch, total=1)  # the weights did move
    assert not torch.allclose(start.algo.actor.log_std, b.algo.actor.log_std)


def test_iql_metrics_of_a_compiled_step_match_the_autograd_step(monkeypatch):
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config
    from test_rl_awr_batched import episodic

    ds = episodic()
    cfg = make_config("iql", {"hidden": [32, 16], "batch_size": 64})
    out = {}
    for loop in ("torch", "compiled"):
        monkeypatch.setenv("OPRL_ENGINE", loop)
        torch.manual_seed(0)
        algo, spaces, norm = build("iql", ds, cfg)
        buf = ReplayBuffer(ds, norm, spaces)
        g = torch.Generator().manual_seed(3)
        batches = [buf.batch(torch.randint(0, len(buf), (64,), generator=g)) for _ in range(4)]
        out[loop] = [algo.update(bt) for bt in batches]
    for ma, mb in zip(out["torch"][1:], out["compiled"][1:]):  # step 0: torch's either way
        for k in ma:
            assert mb[k] == pytest.approx(ma[k], rel=1e-4, abs=1e-6), k


CQL_VARIANTS = {
    "default": {},  # auto alpha, fixed min-Q weight, deterministic backup
    "lagrange": {"lagrange_threshold": 2.0},
    "fixed-alpha, entropy backup": {"auto_alpha": False, "deterministic_backup": False,
                                    "alpha": 0.3},
}


CQL_SMALL = {"hidden": [32, 16], "batch_size": 64, "n_actions": 4}


def loop_train(algo, ds, loop, monkeypatch, cfg, total=120):
    """A training of ``algo`` through one step loop; the compiled one takes every step after
    the first (torch's, which makes Adam's state)."""
    from oprl_cli.rl.train import train

    monkeypatch.setenv("OPRL_ENGINE", loop)
    used = []
    res = train(ds, algo, config=cfg, total=total, seed=0, threads=1, on_build=used.append)
    f = used[0]._fast
    assert (f.calls if f else 0) == (total - 1 if loop == "compiled" else 0)
    return res


def assert_same_training(a, b):
    """Every floating-point tensor of every module of trainings ``a`` and ``b`` within 5e-4, and
    the same tensors in Adam's state; returns both states."""
    ma, mb = a.algo.modules(), b.algo.modules()
    assert ma.keys() == mb.keys()
    for name in ma:
        sa, sb = ma[name].state_dict(), mb[name].state_dict()
        for k in sa:
            if sa[k].dtype.is_floating_point:
                np.testing.assert_allclose(sb[k].numpy(), sa[k].numpy(), rtol=0, atol=5e-4,
                                           err_msg=f"{name}.{k}")
    oa, ob = a.algo.opt.state_dict()["state"], b.algo.opt.state_dict()["state"]
    assert oa.keys() == ob.keys()
    return oa, ob


def cql_train(ds, loop, monkeypatch, total=120, **cfg):
    return loop_train("cql", ds, loop, monkeypatch, {**CQL_SMALL, **cfg}, total)


@pytest.mark.parametrize("variant", list(CQL_VARIANTS))
def test_cql_through_the_compiled_step_equals_the_autograd_step(variant, monkeypatch):
    """The tanh-Gaussian actor, the twin critics with the conservative penalty, their Polyak
    targets, the temperature (and the Lagrange multiplier) and Adam's state: the same after
    120 steps either way, within float rounding, with the same random draws."""
    from test_rl_awr_batched import episodic

    ds = episodic()
    cfg = CQL_VARIANTS[variant]
    a = cql_train(ds, "torch", monkeypatch, **cfg)
    b = cql_train(ds, "compiled", monkeypatch, **cfg)
    oa, ob = assert_same_training(a, b)  # the same tensors stepped (log_alpha_prime: lagrange)
    i_alpha = len(list(a.algo.actor.parameters())) + len(list(a.algo.q.parameters()))
    assert (i_alpha in oa) == cfg.get("auto_alpha", True)
    assert (i_alpha + 1 in oa) == ("lagrange" in variant)
    assert all(float(ob[i]["step"]) == float(oa[i]["step"]) == 120 for i in oa)
    for i in oa:
        va = oa[i]["exp_avg_sq"].numpy()
        np.testing.assert_allclose(ob[i]["exp_avg_sq"].numpy(), va, rtol=1e-2,
                                   atol=1e-3 * float(np.abs(va).max()))
    start = cql_train(ds, "torch", monkeypatch, total=1, **cfg)  # the weights did move
    moved = a.algo.log_alpha_prime if "lagrange" in variant else a.algo.log_alpha
    if cfg.get("auto_alpha", True) or "lagrange" in variant:
        assert not torch.allclose(start.algo.modules()["scalars"].state_dict()[
            "log_alpha_prime" if "lagrange" in variant else "log_alpha"], moved.detach())
    assert not torch.allclose(start.algo.q.layers[0].weight, b.algo.q.layers[0].weight)


@pytest.mark.parametrize("algo,cfg,keys", [
    ("cql", {**CQL_SMALL, "n_actions": 3, "lagrange_threshold": 1.0},
     {"q_loss", "cql_gap", "actor_loss", "alpha", "q"}),
    ("bcq", None, {"vae_loss", "q_loss", "actor_loss", "q"}),
])
def test_metrics_of_a_compiled_step_match_the_autograd_step(algo, cfg, keys, monkeypatch):
    """Single steps from the same networks, batches and random draws: the same losses."""
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config
    from test_rl_awr_batched import episodic

    ds = episodic()
    cfg = make_config(algo, cfg or BCQ_SMALL)
    out = {}
    for loop in ("torch", "compiled"):
        monkeypatch.setenv("OPRL_ENGINE", loop)
        torch.manual_seed(0)
        a, spaces, norm = build(algo, ds, cfg)
        buf = ReplayBuffer(ds, norm, spaces)
        g = torch.Generator().manual_seed(3)
        batches = [buf.batch(torch.randint(0, len(buf), (64,), generator=g)) for _ in range(4)]
        torch.manual_seed(1)
        out[loop] = [a.update(bt) for bt in batches]
        assert a.step_loop == loop
    assert set(out["compiled"][-1]) == keys
    for ma, mb in zip(out["torch"][1:], out["compiled"][1:]):  # step 0: torch's either way
        assert mb.keys() == ma.keys()
        for k in ma:
            assert mb[k] == pytest.approx(ma[k], rel=1e-4, abs=1e-6), k


def test_cql_keeps_the_autograd_step_where_the_compiled_one_does_not_apply(monkeypatch):
    """bfloat16, a batch of another size (the last partial batch of a custom loop) and a
    learning rate changed between steps take torch's step, which stays correct."""
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config
    from test_rl_awr_batched import episodic

    monkeypatch.setenv("OPRL_ENGINE", "compiled")
    ds = episodic()
    algo, spaces, norm = build("cql", ds, make_config("cql", {"hidden": [16], "batch_size": 32,
                                                               "precision": "bfloat16"}))
    buf = ReplayBuffer(ds, norm, spaces)
    for _ in range(2):
        algo.update(buf.sample(32))
    assert algo._fast is False and algo.step_loop == "torch"
    algo, spaces, norm = build("cql", ds, make_config("cql", {"hidden": [16], "batch_size": 32}))
    algo.update(buf.sample(32))
    algo.update(buf.sample(32))
    assert algo._fast.calls == 1
    algo.update(buf.sample(20))  # another batch size
    algo.opt.param_groups[0]["lr"] = 1e-3  # a schedule: torch's step reads the new rate
    algo.update(buf.sample(32))
    assert algo._fast.calls == 1


BCQ_SMALL = {"actor_hidden": [32, 16], "critic_hidden": [24], "vae_hidden": [32, 16],
             "batch_size": 64, "n_samples": 4}


def bcq_train(ds, loop, monkeypatch, total=120, **cfg):
    return loop_train("bcq", ds, loop, monkeypatch, {**BCQ_SMALL, **cfg}, total)


@pytest.mark.parametrize("cfg", [{}, {"phi": 0.5, "lmbda": 0.3, "kl_weight": 1.0}],
                         ids=["default", "wide-perturbation"])
def test_bcq_through_the_compiled_step_equals_the_autograd_step(cfg, monkeypatch):
    """The VAE (encoder, clipped-latent decoder), the perturbation network and its target, the
    twin critics and theirs, and Adam's state: the same after 120 steps either way, within
    float rounding, with the same random draws."""
    from test_rl_awr_batched import episodic

    ds = episodic()
    a = bcq_train(ds, "torch", monkeypatch, **cfg)
    b = bcq_train(ds, "compiled", monkeypatch, **cfg)
    oa, ob = assert_same_training(a, b)
    assert all(float(ob[i]["step"]) == float(oa[i]["step"]) == 120 for i in oa)
    start = bcq_train(ds, "torch", monkeypatch, total=1, **cfg)  # the weights did move
    for name in ("actor", "encoder", "perturb_target"):
        w0 = next(iter(start.algo.modules()[name].parameters()))
        w1 = next(iter(b.algo.modules()[name].parameters()))
        assert not torch.allclose(w0, w1), name


@pytest.mark.parametrize("loop", ["compiled", "torch"])
def test_the_policy_file_records_the_step_loop(loop, tmp_path, monkeypatch):
    from oprl_cli.formats.policy import read_policy
    from oprl_cli.formats.common import Provenance
    from oprl_cli.rl.train import save_policy, train
    from rl_fixtures import behaviour_mean

    monkeypatch.setenv("OPRL_ENGINE", loop)
    for algo, cfg in (("bc", {"hidden": [16]}), ("awr", {"actor_hidden": [16],
                      "critic_hidden": [16], "actor_steps": 5, "critic_steps": 5})):
        res = train(behaviour_mean(T=300), algo, config=cfg, total=2, seed=0, threads=1)
        out = save_policy(res, tmp_path / f"{algo}.h5", Provenance.make(seed=0))
        assert read_policy(out).training["step_loop"] == loop, algo
