"""Shared RL pieces: TD(lambda), normalisation, state (de)serialisation, the policy format."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.policy import read_policy
from oprl_cli.rl.base import flatten_state, unflatten_state
from oprl_cli.rl.data import Normalization, Spaces, td_lambda_reference, td_lambda_returns
from oprl_cli.rl.nets import EnsembleMLP
from oprl_cli.rl.degradation import degradation_pct
from oprl_cli.rl.evaluate import iqm, summarize
from oprl_cli.rl.train import save_policy, train
from rl_fixtures import bandit, pendulum


def test_td_lambda_scan_matches_the_backward_loop():
    rng = np.random.default_rng(0)
    T = 5000
    r = rng.normal(size=T)
    v = rng.normal(size=T)
    ends = rng.random(T) < 0.01
    ends[-1] = True
    term = ends & (rng.random(T) < 0.5)
    for lam in (0.0, 0.95, 1.0):
        g = td_lambda_returns(r, v, ends, term, 0.99, lam)
        ref = td_lambda_reference(r, v, ends, term, 0.99, lam)
        np.testing.assert_allclose(g, ref, rtol=1e-9, atol=1e-9)


def test_td_lambda_known_values():
    # one episode of 3 steps, terminal at the end, lambda = 1: discounted returns
    g = td_lambda_returns([1.0, 1.0, 1.0], [5.0, 5.0, 5.0], [False, False, True],
                          [False, False, True], 0.5, 1.0)
    np.testing.assert_allclose(g, [1.75, 1.5, 1.0])
    # a timeout bootstraps from V(s'); lambda = 0 is the one-step target everywhere
    g = td_lambda_returns([0.0, 0.0], [2.0, 4.0], [False, True], [False, False], 0.5, 0.0)
    np.testing.assert_allclose(g, [1.0, 2.0])


def test_normalization_uses_bounds_or_the_data_range():
    ds = pendulum(episodes=2, steps=10)
    sp = Spaces.from_dataset(ds)
    assert sp.low == [-2.0] and sp.high == [2.0] and not sp.discrete
    nm = Normalization.from_dataset(ds, sp)
    np.testing.assert_allclose(nm.act_shift, [0.0])
    np.testing.assert_allclose(nm.act_scale, [2.0])
    np.testing.assert_allclose(nm.obs_shift, ds.observations.mean(0), rtol=1e-5, atol=1e-6)
    ds.meta["action_space"] = {"type": "box", "shape": [1]}  # bounds unknown: data range
    sp = Spaces.from_dataset(ds)
    nm = Normalization.from_dataset(ds, sp)
    lo, hi = ds.actions.min(), ds.actions.max()
    np.testing.assert_allclose(nm.act_shift, [(lo + hi) / 2], rtol=1e-5)
    assert Spaces.from_json(sp.to_json()) == sp


def test_ensemble_members_are_independent_linear_stacks():
    torch.manual_seed(0)
    net = EnsembleMLP(2, 3, (8,), 1)
    x = torch.randn(5, 3)
    y = net(x)
    assert y.shape == (2, 5, 1)
    l0, l1 = net.layers
    ref = torch.relu(x @ l0.weight[1] + l0.bias[1]) @ l1.weight[1] + l1.bias[1]
    torch.testing.assert_close(y[1], ref)


def test_flatten_state_round_trip():
    ds = bandit(T=300)
    res = train(ds, "iql", config={"hidden": [8, 8]}, total=3, seed=0, threads=1)
    sd = res.algo.state_dict()
    arrays, meta = flatten_state(sd)
    back = unflatten_state({k: v.copy() for k, v in arrays.items()}, meta)
    for name, msd in sd["modules"].items():
        for k, v in msd.items():
            assert torch.equal(back["modules"][name][k], v)
    st = sd["optimizers"]["all"]["state"]
    for pid, entry in st.items():
        for k, v in entry.items():
            assert torch.equal(back["optimizers"]["all"]["state"][pid][k], v)


def test_iqm_is_the_papers_formula():
    assert iqm([1.0, 2.0, 10.0]) == pytest.approx((0.25 * 1 + 2 + 0.25 * 10) / 1.5)
    assert iqm([1, 2, 3, 4, 5, 6, 7, 100]) == pytest.approx(np.mean([3, 4, 5, 6]))
    assert iqm([4.0]) == 4.0


def test_summary_scores():
    ret = np.array([[10.0, 20.0], [30.0, 40.0]])
    s = summarize(ret, None, {"d4rl_min": 5.0, "d4rl_max": 105.0, "random_return": 10.0,
                              "gt_return": 35.0})
    assert s["return"]["mean"] == pytest.approx(25.0)
    assert s["return"]["se"] == pytest.approx(np.std([15, 35], ddof=1) / np.sqrt(2))
    assert s["d4rl_score"]["mean"] == pytest.approx(20.0)  # 100 (25 - 5) / (105 - 5)
    assert s["score"]["units"] == pytest.approx([20.0, 100.0])


def test_degradation_formula_matches_the_papers_table():
    # MAZE2D-UMAZE row of the paper's Table 1: GT 104.4, Avg 56.5, Zero 55.0, Random 49.5 -> 87.3
    assert degradation_pct(104.4, 56.5, 55.0, 49.5) == pytest.approx(87.3, abs=0.1)
    # HALFCHEETAH-RANDOM: 11.0, -49.4, -48.3, -285.8 -> 20.0
    assert degradation_pct(11.0, -49.4, -48.3, -285.8) == pytest.approx(20.0, abs=0.1)
    # MAZE2D-MEDIUM: 134.6, 30.5, 34.5, 44.8 -> 86.3
    assert degradation_pct(134.6, 30.5, 34.5, 44.8) == pytest.approx(86.3, abs=0.1)
    assert degradation_pct(10.0, 12.0, 0.0, 0.0) == 0.0


def test_policy_file_round_trip_and_rejects_damage(tmp_path):
    ds = pendulum(episodes=2, steps=10)
    res = train(ds, "bc", config={"hidden": [8]}, total=5, seed=3, threads=1,
                dataset_ref="pend.h5", dataset_sha256="ab" * 32)
    p = save_policy(res, tmp_path / "p.h5", Provenance.make(seed=3))
    pf = read_policy(p)
    assert pf.algo == "bc" and pf.dataset_sha256 == "ab" * 32
    assert pf.policy["obs_dim"] == 3 and pf.spaces["act_dim"] == 1
    assert pf.eval_env_spec["id"] == "Pendulum-v1"
    assert pf.dataset_meta["eval_episode_steps"] == 10
    assert pf.training["units"] == 5 and pf.training["seed"] == 3
    for k, v in res.algo.actor.state_dict().items():
        np.testing.assert_array_equal(pf.actor_state[k], v.numpy())
    with h5py.File(p, "a") as h5:
        del h5["obs_scale"]
    with pytest.raises(FormatError, match="obs_scale"):
        read_policy(p)
    with h5py.File(tmp_path / "other.h5", "w") as h5:
        h5.attrs["kind"] = "labels"
    with pytest.raises(FormatError, match="not a 'policy' file"):
        read_policy(tmp_path / "other.h5")


def _two_behaviours(T_old: int = 3000, T_new: int = 600):
    """One-step episodes: the old part acts at -0.5, the most recent T_new rows at +0.5."""
    from oprl_cli.formats.dataset_type import Dataset
    from rl_fixtures import BOX1

    rng = np.random.default_rng(0)
    T = T_old + T_new
    obs = rng.normal(size=(T, 2)).astype(np.float32)
    a = np.where(np.arange(T) < T_old, -0.5, 0.5).astype(np.float32)[:, None]
    a = np.clip(a + rng.normal(0, 0.05, a.shape), -1, 1).astype(np.float32)
    return Dataset(obs, a, np.zeros(T, np.float32), np.ones(T, bool), np.zeros(T, bool),
                   obs.copy(), {}, {"name": "two", "action_space": BOX1})


def test_recent_window_keeps_whole_last_episodes():
    from oprl_cli.rl.data import recent_start, ReplayBuffer
    from rl_fixtures import chain

    ds = chain(episodes=300, length=10)  # 3,000 rows, episodes start every 10
    assert recent_start(ds, 0) == 0 and recent_start(ds, 10 ** 9) == 0
    assert recent_start(ds, 25) == 2980  # the last 25 rows begin mid-episode: move to 2980
    assert recent_start(ds, 30) == 2970
    spaces = Spaces.from_dataset(ds)
    norm = Normalization.from_dataset(ds, spaces)
    buf = ReplayBuffer(ds, norm, spaces, window=25)
    assert len(buf) == 20
    want = (ds.observations[2980:] - norm.obs_shift) / norm.obs_scale
    np.testing.assert_allclose(buf.obs.numpy(), want, rtol=1e-6)
    np.testing.assert_array_equal(buf.act.numpy(), ds.actions[2980:])
    assert np.flatnonzero(buf.ends.numpy()).tolist() == [9, 19]
    assert buf.next_is_shift


def test_awr_recent_transitions_trains_on_the_recent_behaviour_only():
    ds = _two_behaviours()
    cfg = {"actor_lr": 0.01, "actor_steps": 200, "critic_steps": 20, "actor_hidden": [32],
           "critic_hidden": [32]}
    obs = torch.zeros(64, 2)
    means = {}
    for w in (0, 600):
        res = train(ds, "awr", config=dict(cfg, recent_transitions=w), total=3, seed=0)
        with torch.no_grad():
            means[w] = float(res.algo.actor.act(obs.numpy()).mean())
    assert means[0] < -0.2  # the whole data: mostly the old behaviour
    assert means[600] > 0.35  # only the last 600 rows: the new one


def test_fused_adam_equals_torch_adam_bit_for_bit():
    from oprl_cli.rl.nets import mlp
    from oprl_cli.rl.optim import FusedAdam

    out = []
    for cls in (torch.optim.Adam, FusedAdam):
        torch.manual_seed(0)
        net, q = mlp(5, (16,), 3), EnsembleMLP(2, 5, (8,), 1)
        s, unused = torch.nn.Parameter(torch.tensor(0.3)), torch.nn.Parameter(torch.tensor(0.1))
        opt = cls([{"params": list(net.parameters()), "lr": 1e-3},
                   {"params": list(q.parameters()), "lr": 3e-4}, {"params": [s], "lr": 1e-2},
                   {"params": [unused], "lr": 1e-2}], lr=1e-3, fused=True)
        g = torch.Generator().manual_seed(1)
        for _ in range(5):
            x = torch.randn(8, 5, generator=g)
            loss = net(x).pow(2).mean() + q(x).pow(2).mean() + (s * x.sum()) ** 2
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        out.append(([p.detach().clone() for p in [*net.parameters(), *q.parameters(), s]],
                    opt.state_dict()["state"]))
    (p0, s0), (p1, s1) = out
    for a, b in zip(p0, p1):
        assert torch.equal(a, b)
    assert s0.keys() == s1.keys() and len(s0) == 9  # no state for the parameter without grad
    for k in s0:
        for name in s0[k]:
            assert torch.equal(s0[k][name], s1[k][name])


def test_mixed_precision_keeps_outputs_float32_and_close():
    from oprl_cli.errors import OprlError
    from oprl_cli.rl.nets import check_precision, mixed_precision, mlp

    torch.manual_seed(0)
    net, q = mlp(5, (64, 64), 3), EnsembleMLP(2, 5, (64, 64), 1)
    x = torch.randn(32, 5)
    ref = net(x), q(x)
    with mixed_precision("bfloat16"):
        low = net(x), q(x)
    with mixed_precision("float32"):
        same = net(x), q(x)
    for r, lo, sa in zip(ref, low, same):
        assert lo.dtype == torch.float32
        assert torch.equal(r, sa)
        torch.testing.assert_close(lo, r, rtol=0.05, atol=0.02)
        assert not torch.equal(lo, r)
    y = net(x)  # the scope ended
    assert torch.equal(y, ref[0])
    grads = []  # gradients (through the float32 output layer's bfloat16 backward) agree too
    for p in ("float32", "bfloat16"):
        q.zero_grad()
        xi = x.clone().requires_grad_()
        with mixed_precision(p):
            q(xi).pow(2).sum().backward()
        grads.append([xi.grad, *(w.grad for w in q.parameters())])
    for a, b in zip(*grads):
        assert float((b - a).norm() / a.norm()) < 0.06  # torch.autocast: the same errors
    with pytest.raises(OprlError, match="unknown precision"):
        check_precision("float16")


def test_cql_chunked_critic_loss_equals_one_evaluation(monkeypatch):
    import oprl_cli.rl.cql as cql
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    ds = bandit(T=300)
    runs = []
    for rows in (10 ** 6, 7):  # one chunk; 7 critic inputs = one state per chunk
        monkeypatch.setattr(cql, "CRITIC_CHUNK_ROWS", rows)
        torch.manual_seed(0)
        cfg = make_config("cql", {"hidden": [16], "n_actions": 2, "batch_size": 10,
                                  "lagrange_threshold": 1.0})
        algo, spaces, norm = build("cql", ds, cfg)
        batch = ReplayBuffer(ds, norm, spaces).sample(10)
        algo.opt.zero_grad()
        m = algo._backward(batch)
        grads = [p.grad.clone() for g in algo.opt.param_groups for p in g["params"]]
        runs.append((grads, {k: float(v) for k, v in m.items()}))
    (g0, m0), (g1, m1) = runs
    for a, b in zip(g0, g1):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert m0 == pytest.approx(m1, rel=1e-5)
