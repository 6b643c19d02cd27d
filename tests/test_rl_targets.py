"""Hand-computed TD targets and episode-end masking in every Q-learning algorithm.

The critics are set to known functions of the state (a probe network computes
``scale_e * relu(s_0) + bias_e`` for member ``e``: every weight zero but the path from the first
input feature), the online critics to zero, and one update runs on a 4-transition batch where
terminal transitions sit beside bootstrapped ones. The reported critic loss is then a known
function of the TD targets ``r + discount (1 - done) * (value of s')``, worked out by hand in
numpy. A target that bootstraps through a terminal step, ignores the discount, reads ``s``
instead of ``s'`` or combines the twin critics the wrong way gives another loss.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from oprl_cli.rl.data import Batch, ReplayBuffer, td_lambda_returns
from oprl_cli.rl.nets import EnsembleLinear
from oprl_cli.rl.train import build, make_config
from rl_fixtures import bandit, chain

GAMMA = 0.9
R = np.array([1.0, 2.0, 3.0, 4.0])
DONE = np.array([1.0, 0.0, 1.0, 0.0])  # terminal rows 0 and 2 compete with bootstrapped 1, 3
S0 = np.array([0.5, 1.0, 1.5, 2.0])  # first feature of s
S0_NEXT = np.array([2.0, 1.5, 0.5, 3.0])  # first feature of s' (differs from s's)
Q_SCALE, Q_BIAS = (1.0, 2.0), (3.0, 5.0)  # target critics: Q'_e = scale_e * s_0 + bias_e


def probe(net: nn.Module, scales, biases) -> nn.Module:
    """Make ``net`` (an MLP or an ensemble MLP) compute ``scales[e] * relu(x_0) + biases[e]``."""
    lin = [m for m in net.modules() if isinstance(m, (nn.Linear, EnsembleLinear))]
    assert lin, net
    with torch.no_grad():
        for i, m in enumerate(lin):
            last = i == len(lin) - 1
            m.weight.zero_()
            m.bias.zero_()
            if isinstance(m, nn.Linear):  # weight (out, in)
                m.weight[0, 0] = float(scales[0]) if last else 1.0
                if last:
                    m.bias[0] = float(biases[0])
            else:  # weight (E, in, out), bias (E, 1, out)
                for e in range(m.weight.shape[0]):
                    m.weight[e, 0, 0] = float(scales[e]) if last else 1.0
                    if last:
                        m.bias[e, 0, 0] = float(biases[e])
    return net


def batch(s0=S0, s0_next=S0_NEXT) -> Batch:
    rng = np.random.default_rng(0)
    obs = np.stack([s0, rng.normal(size=4)], 1)
    nxt = np.stack([s0_next, rng.normal(size=4)], 1)
    act = rng.uniform(-0.9, 0.9, (4, 1))
    f = lambda x: torch.tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
    return Batch(f(obs), f(act), f(R), f(nxt), f(DONE))


def target_q(s0) -> np.ndarray:
    """(2, B) target critics' values at states with first feature ``s0``."""
    return np.stack([sc * np.maximum(s0, 0) + b for sc, b in zip(Q_SCALE, Q_BIAS)])


def targets(next_value) -> np.ndarray:
    return R + GAMMA * (1.0 - DONE) * next_value


ZERO = ((0.0, 0.0), (0.0, 0.0))
SMALL = {"discount": GAMMA}
CONFIGS = {
    "iql": {**SMALL, "hidden": [8], "expectile": 0.7},
    "cql": {**SMALL, "hidden": [8], "n_actions": 2, "deterministic_backup": True},
    "bcq": {**SMALL, "actor_hidden": [8], "critic_hidden": [8], "vae_hidden": [8],
            "n_samples": 3, "eval_samples": 4, "lmbda": 0.75},
    "bear": {**SMALL, "actor_hidden": [8], "critic_hidden": [8], "vae_hidden": [8],
             "n_mmd_samples": 2, "n_target_samples": 3, "lmbda": 0.75, "warmup_steps": 0},
}


def algo(name):
    torch.manual_seed(0)
    a, _, _ = build(name, bandit(T=50), make_config(name, CONFIGS[name]))
    return a


def online_critic(a, name):
    return a.actor.q if name == "bcq" else a.q


def test_iql_target_value_loss_and_masking():
    a = algo("iql")
    probe(online_critic(a, "iql"), *ZERO)
    probe(a.q_target, Q_SCALE, Q_BIAS)
    probe(a.v, (1.0,), (0.0,))  # V(s) = s_0
    m = a.update(batch())
    y = targets(S0_NEXT)  # V(s') = s'_0
    assert m["q_loss"] == pytest.approx(np.mean(y ** 2), rel=1e-5)  # mean over the twin critics
    # value: expectile regression of V(s) = s_0 on min_e Q'_e(s, a) = s_0 + 3: u = 3 > 0
    q_min = target_q(S0).min(0)
    assert m["q"] == pytest.approx(q_min.mean(), rel=1e-5)
    u = q_min - S0
    assert m["v_loss"] == pytest.approx(np.mean(np.where(u > 0, 0.7, 0.3) * u ** 2), rel=1e-5)


def test_cql_target_takes_the_smaller_critic_at_the_next_state():
    a = algo("cql")
    probe(a.q, *ZERO)
    probe(a.q_target, Q_SCALE, Q_BIAS)  # independent of the sampled next action
    m = a.update(batch())
    y = targets(target_q(S0_NEXT).min(0))
    assert float(m["q_loss"]) == pytest.approx(2 * np.mean(y ** 2), rel=1e-5)  # sum over critics


@pytest.mark.parametrize("name", ["bcq", "bear"])
def test_soft_clipped_double_q_target(name):
    a = algo(name)
    probe(online_critic(a, name), *ZERO)
    probe(a.q_target, Q_SCALE, Q_BIAS)
    m = a.update(batch())
    q = target_q(S0_NEXT)
    y = targets(0.75 * q.min(0) + 0.25 * q.max(0))
    assert m["q_loss"] == pytest.approx(2 * np.mean(y ** 2), rel=1e-5)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_terminal_rows_ignore_their_next_state_and_others_use_it(name):
    """With the algorithm's own random networks: moving the next states of the terminal rows
    changes no critic loss; moving those of the bootstrapped rows does."""
    import copy

    a = algo(name)

    def loss(s0_next):
        b = copy.deepcopy(a)
        torch.manual_seed(1)  # the same sampled actions in every call
        return float(b.update(batch(s0_next=s0_next))["q_loss"])

    base = loss(S0_NEXT)
    moved_terminal = S0_NEXT + np.array([5.0, 0.0, -3.0, 0.0])
    moved_boot = S0_NEXT + np.array([0.0, 5.0, 0.0, -3.0])
    assert loss(moved_terminal) == base
    assert loss(moved_boot) != pytest.approx(base, rel=1e-4)


def test_bear_critic_target_hand_example():
    from oprl_cli.rl.bear import critic_target

    # (E=2 critics, K=2 sampled next actions, B=2 states)
    q_next = torch.tensor([[[1.0, 4.0], [3.0, 0.0]],
                           [[2.0, 2.0], [5.0, 1.0]]])
    # per sample: 0.75 min + 0.25 max over critics; then the max over samples
    soft = np.array([[0.75 * 1 + 0.25 * 2, 0.75 * 2 + 0.25 * 4],
                     [0.75 * 3 + 0.25 * 5, 0.75 * 0 + 0.25 * 1]])
    want = np.array([1.0, 2.0]) + 0.5 * np.array([1.0, 0.0]) * soft.max(0)
    got = critic_target(q_next, torch.tensor([1.0, 2.0]), torch.tensor([0.0, 1.0]), 0.5, 0.75)
    np.testing.assert_allclose(got.numpy(), want, rtol=1e-6)


def test_replay_buffer_bootstraps_through_timeouts():
    """Time-limit ends (the chain's) are episode ends, not terminals: done stays 0."""
    ds = chain(episodes=4, length=5)
    assert ds.timeouts.any() and not ds.terminals.any()
    a, spaces, norm = build("iql", ds, make_config("iql", {"hidden": [8]}))
    buf = ReplayBuffer(ds, norm, spaces)
    assert float(buf.done.sum()) == 0.0
    ds.terminals[[3, 9]] = True
    ds.timeouts[[4, 9]] = True
    buf = ReplayBuffer(ds, norm, spaces)
    np.testing.assert_array_equal(buf.done.numpy(), ds.terminals.astype(np.float32))


# ---- AWR's advantages, weights and critic scale ------------------------------------------------

def test_awr_advantage_weights_hand_example():
    from oprl_cli.rl.awr import advantage_weights

    adv = np.array([1.0, 3.0, 5.0, 11.0])
    z = (adv - adv.mean()) / (adv.std() + 1e-5)  # standardised: mean 5, std ~3.74
    np.testing.assert_allclose(advantage_weights(adv, 0.5, 20.0),
                               np.minimum(np.exp(z / 0.5), 20.0), rtol=1e-5)
    assert advantage_weights(adv, 0.5, 20.0)[-1] == pytest.approx(20.0)  # clipped
    # without standardisation: exp(A / T) straight
    np.testing.assert_allclose(advantage_weights([0.0, 1.0], 2.0, 20.0, normalize=False),
                               np.exp([0.0, 0.5]), rtol=1e-6)


def test_awr_critic_loss_is_in_units_of_one_over_one_minus_discount():
    from oprl_cli.rl.awr import critic_loss

    v_norm = torch.tensor([1.0, 2.0])
    g = torch.tensor([100.0, 100.0])  # returns; the critic predicts (1 - discount) G
    assert float(critic_loss(v_norm, g, 0.99)) == pytest.approx(0.5 * (0 + 1) / 2)


def test_awr_returns_mask_terminals_and_bootstrap_timeouts():
    """AWR's TD(lambda) returns on a 2-episode dataset: the first ends in a terminal (no
    bootstrap), the second in a timeout (bootstraps from V(s'))."""
    g = td_lambda_returns([1.0, 1.0, 1.0, 1.0], [10.0, 10.0, 10.0, 10.0],
                          [False, True, False, True], [False, True, False, False], 0.5, 0.5)
    # ep 1: G1 = 1; G0 = 1 + 0.5 (0.5 * 10 + 0.5 * 1) = 3.75
    # ep 2: G3 = 1 + 0.5 * 10 = 6; G2 = 1 + 0.5 (0.5 * 10 + 0.5 * 6) = 5
    np.testing.assert_allclose(g, [3.75, 1.0, 5.0, 6.0])
