"""Each algorithm learns the known answer of a tiny problem (not just "runs")."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from oprl_cli.rl.train import train
from rl_fixtures import bandit, behaviour_mean, chain

H = [32, 32]
ASTAR = 0.5


@pytest.fixture(scope="module")
def bandit_ds():
    return bandit(T=2000, astar=ASTAR, seed=0)


def _mean_action(res, ds, n=300):
    return float(res.algo.actor.act(ds.observations[:n]).mean())


def test_bc_recovers_the_behaviour_mean():
    ds = behaviour_mean()
    res = train(ds, "bc", config={"hidden": H}, total=400, seed=0, threads=1)
    x = np.linspace(-0.8, 0.8, 9, dtype=np.float32)
    obs = np.stack([x, np.zeros_like(x)], 1)
    a = res.algo.actor.act(obs)[:, 0]
    assert np.abs(a - 0.5 * x).max() < 0.1, a


PRECISIONS = ["float32", "bfloat16"]


@pytest.mark.parametrize("precision", PRECISIONS)
def test_bc_on_the_bandit_ignores_rewards(bandit_ds, precision):
    res = train(bandit_ds, "bc", config={"hidden": H, "precision": precision}, total=300, seed=0,
                threads=1)
    assert abs(_mean_action(res, bandit_ds)) < 0.1  # behaviour mean 0, not a* = 0.5


def test_awr_bandit_moves_to_the_best_action(bandit_ds):
    # one-step episodes: discount 0 keeps the critic in reward units (AWR's value scale is
    # 1 / (1 - discount)); temperature 0.3 makes the weighted fixed point ~0.46
    cfg = {"actor_hidden": H, "critic_hidden": H, "actor_lr": 1e-3, "actor_steps": 100,
           "critic_steps": 50, "temperature": 0.3, "discount": 0.0}
    res = train(bandit_ds, "awr", config=cfg, total=30, seed=0, threads=1)
    a = _mean_action(res, bandit_ds)
    assert abs(a - ASTAR) < 0.1, a


@pytest.mark.parametrize("precision", PRECISIONS)
def test_iql_bandit_finds_the_best_action(bandit_ds, precision):
    res = train(bandit_ds, "iql", config={"hidden": H, "beta": 10.0, "precision": precision},
                total=1500, seed=0, threads=1)
    a = _mean_action(res, bandit_ds)
    assert abs(a - ASTAR) < 0.1, a


@pytest.mark.parametrize("precision", PRECISIONS)
def test_cql_bandit_finds_the_best_action(precision):
    ds = bandit(T=2000, astar=ASTAR, seed=0, scale=10.0)
    cfg = {"hidden": [64, 64], "auto_alpha": False, "alpha": 0.01, "n_actions": 4,
           "batch_size": 128, "critic_lr": 3e-3, "actor_lr": 1e-3, "precision": precision}
    res = train(ds, "cql", config=cfg, total=500, seed=0, threads=1)
    a = _mean_action(res, ds)
    assert abs(a - ASTAR) < 0.15, a
    # the conservative critic still ranks the data's best action above the extremes
    q = res.algo.q(torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, 0.5]])).min(0).values.squeeze(-1)
    assert q[1] > q[0] + 5


def test_bcq_bandit_finds_the_best_supported_action():
    # BCQ only chooses among (slightly perturbed) actions its VAE decodes from latents in
    # [-0.5, 0.5], i.e. the centre of the behaviour's support: a* = 0.25 lies inside it
    ds = bandit(T=2000, astar=0.25, seed=0)
    cfg = {"actor_hidden": H, "critic_hidden": H, "vae_hidden": [64, 64]}
    res = train(ds, "bcq", config=cfg, total=700, seed=0, threads=1)
    a = _mean_action(res, ds)
    assert abs(a - 0.25) < 0.15, a
    np.testing.assert_array_equal(res.algo.actor.act(ds.observations[:5]),
                                  res.algo.actor.act(ds.observations[:5]))  # deterministic


# BEAR on the bandit: rewards x10 so that the Q term is not dwarfed by alpha * MMD in a short
# run; epsilon 0.15 lies above what the (biased, 5-sample) MMD estimate gives for a narrow
# policy inside U(-1, 1) and below what it gives for one at 0.5 against U(-1, 0)
BEAR_BANDIT = {"actor_hidden": H, "critic_hidden": [64, 64], "vae_hidden": [64, 64],
               "actor_lr": 1e-3, "critic_lr": 3e-3, "alpha_lr": 1e-2, "warmup_steps": 100,
               "epsilon": 0.15}


def test_bear_bandit_finds_the_best_supported_action():
    ds = bandit(T=2000, astar=0.25, seed=0, scale=10.0)  # behaviour U(-1, 1) covers a* = 0.25
    res = train(ds, "bear", config=BEAR_BANDIT, total=600, seed=0, threads=1)
    a = _mean_action(res, ds)
    assert abs(a - 0.25) < 0.1, a
    np.testing.assert_array_equal(res.algo.actor.act(ds.observations[:5]),
                                  res.algo.actor.act(ds.observations[:5]))  # deterministic


def _tanh_mean(res, ds, n=300):
    """The constrained actor's own action (the exported policy picks among its samples)."""
    from oprl_cli.rl.nets import Actor

    a = res.algo.actor
    with torch.no_grad():
        obs_n = a.normalize_obs(torch.from_numpy(ds.observations[:n]))
        return float(Actor.mean_action(a, obs_n).mean())


def test_bear_stays_in_the_data_support():
    # behaviour U(-1, 0); the reward's peak a* = 0.5 lies outside it, where the critic only
    # extrapolates: the MMD-constrained actor goes to the best end of the support (0), not to
    # a*; without the constraint (epsilon too large to bind) the same run leaves the support.
    # (The exported best-of-10-samples policy can still pick samples beyond the edge: 0.41.)
    ds = bandit(T=2000, astar=0.5, seed=0, scale=10.0, high=0.0)
    res = train(ds, "bear", config=BEAR_BANDIT, total=600, seed=0, threads=1)
    a = _tanh_mean(res, ds)
    assert -0.2 < a < 0.2, a  # from the behaviour mean -0.5 up to the support's edge
    free = train(ds, "bear", config={**BEAR_BANDIT, "epsilon": 10.0}, total=600, seed=0,
                 threads=1)
    assert _tanh_mean(free, ds) > 0.5


EYE = np.eye(5, dtype=np.float32)


def _p_right(res) -> np.ndarray:
    a = res.algo.actor
    with torch.no_grad():
        return torch.softmax(a.net(a.normalize_obs(torch.from_numpy(EYE))), -1)[:, 1].numpy()


@pytest.fixture(scope="module")
def chain_ds():
    return chain(episodes=300, p_right=0.3, seed=0)


def test_bc_discrete_copies_the_behaviour(chain_ds):
    res = train(chain_ds, "bc", config={"hidden": H}, total=300, seed=0, threads=1)
    p = _p_right(res)
    assert np.abs(p - 0.3).max() < 0.1, p
    assert (res.algo.actor.act(EYE) == 0).all()  # mostly-left behaviour -> left


def test_awr_discrete_chain_values_and_actions(chain_ds):
    cfg = {"actor_hidden": H, "critic_hidden": H, "actor_lr": 1e-2, "actor_steps": 100,
           "critic_steps": 100, "discount": 0.9}
    res = train(chain_ds, "awr", config=cfg, total=20, seed=0, threads=1)
    v = res.algo.values(res.algo.actor.normalize_obs(torch.from_numpy(EYE))).numpy()
    assert (np.diff(v) > 0).all(), v  # the value grows towards the rewarding end
    p = _p_right(res)
    assert (p[1:] > 0.35).all(), p  # pushed above the behaviour's 0.3 towards "right"
    assert (res.algo.actor.act(EYE[2:]) == 1).all(), p


def test_iql_discrete_chain_q_ordering(chain_ds):
    res = train(chain_ds, "iql", config={"hidden": H, "discount": 0.9}, total=1500, seed=0,
                threads=1)
    algo = res.algo
    obs = algo.actor.normalize_obs(torch.from_numpy(EYE))
    with torch.no_grad():
        q = algo.q(obs).min(0).values.numpy()
        v = algo.v(obs).squeeze(-1).numpy()
    assert (q[:, 1] > q[:, 0]).all(), q  # right is the better action in every state
    assert (np.diff(v) > 0).all(), v
    assert (res.algo.actor.act(EYE[1:]) == 1).all(), _p_right(res)


def test_cql_rejects_discrete_actions(chain_ds):
    from oprl_cli.errors import OprlError

    with pytest.raises(OprlError, match="discrete"):
        train(chain_ds, "cql", total=1, threads=1)


def test_bear_rejects_discrete_actions(chain_ds):
    from oprl_cli.errors import OprlError

    with pytest.raises(OprlError, match="has discrete actions, which bear does not support"):
        train(chain_ds, "bear", total=1, threads=1)
