"""Shared RL pieces: TD(lambda), normalisation, state (de)serialisation, the policy format."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
import torch

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.policy import read_policy
from oprl_cli.rl.common import (EnsembleMLP, Normalization, Spaces, flatten_state,
                                td_lambda_reference, td_lambda_returns, unflatten_state)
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
    s = summarize(ret, None, {"d4rl_min": 0.0, "d4rl_max": 100.0, "random_return": 10.0,
                              "gt_return": 35.0})
    assert s["return"]["mean"] == pytest.approx(25.0)
    assert s["return"]["se"] == pytest.approx(np.std([15, 35], ddof=1) / np.sqrt(2))
    assert s["d4rl_score"]["mean"] == pytest.approx(25.0)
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
