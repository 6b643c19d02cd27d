"""`oprl eval`: deterministic rollouts, scores, reports and one-line errors."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from oprl_cli.formats.dataset_type import Dataset
from oprl_cli.formats.eval_report import read_eval_report
from oprl_cli.formats.policy import read_policy
from oprl_cli.rl.evaluate import ActionSpace, rollout
from oprl_cli.rl.train import save_policy, train
from rl_fixtures import chain, pendulum


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("eval")
    ds = pendulum(episodes=4, steps=20)
    write_dataset(ds, d / "pend.h5", Provenance.make(seed=0))
    res = train(ds, "bc", config={"hidden": [16]}, total=50, seed=0, threads=1,
                dataset_ref=str(d / "pend.h5"))
    pol = save_policy(res, d / "pol.h5", Provenance.make(seed=0))
    res2 = train(ds, "bc", config={"hidden": [16]}, total=50, seed=1, threads=1)
    pol2 = save_policy(res2, d / "pol2.h5", Provenance.make(seed=1))
    bare = pendulum(episodes=2, steps=10, with_env=False)
    r3 = train(bare, "bc", config={"hidden": [8]}, total=5, seed=0, threads=1)
    nometa = save_policy(r3, d / "nometa.h5", Provenance.make(seed=0))
    two = pendulum(episodes=2, steps=10)  # same observations, 2-D actions
    two = Dataset(two.observations, np.repeat(two.actions, 2, 1), two.rewards, two.terminals,
                  two.timeouts, two.next_observations, {},
                  dict(two.meta, action_space={"type": "box", "shape": [2], "low": [-2, -2],
                                               "high": [2, 2]}))
    r4 = train(two, "bc", config={"hidden": [8]}, total=5, seed=0, threads=1)
    act2 = save_policy(r4, d / "act2.h5", Provenance.make(seed=0))
    r5 = train(chain(episodes=5), "bc", config={"hidden": [8]}, total=5, seed=0, threads=1)
    disc = save_policy(r5, d / "disc.h5", Provenance.make(seed=0))
    return {"dir": d, "pol": pol, "pol2": pol2, "nometa": nometa, "act2": act2, "disc": disc}


def test_eval_is_deterministic_under_a_seed(cli, tmp_path, files):
    outs = []
    for name, seeds in (("a", "0,1"), ("b", "0,1"), ("c", "2,3")):
        r = cli("eval", str(files["pol"]), "--episodes", "3", "--seeds", seeds,
                "-o", str(tmp_path / f"{name}.h5"), "--json")
        assert r.code == 0, r.err
        outs.append(json.loads(r.out))
    a, b, c = (read_eval_report(tmp_path / f"{n}.h5") for n in "abc")
    np.testing.assert_array_equal(a.returns, b.returns)
    assert a.returns.shape == (2, 3) and not np.array_equal(a.returns, c.returns)
    assert (a.lengths == 20).all()  # the dataset's eval_episode_steps
    assert a.reward == "env" and a.env["id"] == "Pendulum-v1"
    s = outs[0]["summary"]["return"]
    assert s["mean"] == pytest.approx(a.returns.mean(axis=1).mean())
    assert s["se"] == pytest.approx(np.std(a.returns.mean(axis=1), ddof=1) / np.sqrt(2))
    assert "units" in s and len(s["units"]) == 2


def test_a_bcq_policy_is_rebuilt_and_evaluated(cli, tmp_path):
    ds = pendulum(episodes=2, steps=10)
    res = train(ds, "bcq", config={"actor_hidden": [8], "critic_hidden": [8],
                                   "vae_hidden": [8], "eval_samples": 5}, total=3, seed=0,
                threads=1)
    p = save_policy(res, tmp_path / "bcq.h5", Provenance.make(seed=0))
    outs = []
    for n in "ab":
        r = cli("eval", str(p), "--episodes", "2", "-o", str(tmp_path / f"{n}.h5"))
        assert r.code == 0, r.err
        outs.append(read_eval_report(tmp_path / f"{n}.h5").returns)
    np.testing.assert_array_equal(outs[0], outs[1])


def test_a_bear_policy_is_rebuilt_and_evaluated(cli, tmp_path):
    from oprl_cli.rl.evaluate import load_policy

    ds = pendulum(episodes=2, steps=10)
    res = train(ds, "bear", config={"actor_hidden": [8], "critic_hidden": [8],
                                    "vae_hidden": [8], "eval_samples": 5, "warmup_steps": 1},
                total=3, seed=0, threads=1)
    p = save_policy(res, tmp_path / "bear.h5", Provenance.make(seed=0))
    obs = ds.observations[:7]
    np.testing.assert_array_equal(load_policy(p).act_fn(obs), res.algo.actor.act(obs))
    r = cli("eval", str(p), "--episodes", "2", "-o", str(tmp_path / "e.h5"))
    assert r.code == 0, r.err


def test_several_policies_and_the_papers_normalisation(cli, tmp_path, files):
    r = cli("eval", str(files["pol"]), "--uniform-random", "--episodes", "3", "-o",
            str(tmp_path / "rand.h5"))
    assert r.code == 0, r.err
    rnd = read_eval_report(tmp_path / "rand.h5")
    assert rnd.policies[0]["algo"] == "uniform-random"
    r = cli("eval", str(files["pol"]), "--uniform-random", "--episodes", "3", "-o",
            str(tmp_path / "rand2.h5"))
    np.testing.assert_array_equal(read_eval_report(tmp_path / "rand2.h5").returns, rnd.returns)
    r = cli("eval", str(files["pol"]), str(files["pol2"]), "--episodes", "3",
            "--random-return", str(tmp_path / "rand.h5"), "--gt-return", "-100",
            "-o", str(tmp_path / "two.h5"), "--json")
    assert r.code == 0, r.err
    rep = read_eval_report(tmp_path / "two.h5")
    assert rep.returns.shape == (2, 3) and list(rep.unit_policy) == [0, 1]
    rr = rnd.returns.mean()
    want = 100 * (rep.returns.mean(axis=1) - rr) / (-100 - rr)
    np.testing.assert_allclose(json.loads(r.out)["summary"]["score"]["units"], want)
    assert rep.references["random_return"] == pytest.approx(rr)


def test_env_override_and_bad_inputs_exit_2(cli, tmp_path, files):
    # the dataset recorded no env and no --env: one line, exit 2
    r = cli("eval", str(files["nometa"]), "-o", str(tmp_path / "x.h5"))
    assert r.code == 2 and "--env" in r.err and len(r.err.strip().splitlines()) == 1, r.err
    r = cli("eval", str(files["nometa"]), "--env", "Pendulum-v1", "--episodes", "2",
            "--max-steps", "7", "-o", str(tmp_path / "y.h5"))
    assert r.code == 0, r.err
    assert (read_eval_report(tmp_path / "y.h5").lengths == 7).all()
    # a policy for another action size / kind
    r = cli("eval", str(files["pol"]), "--env", "MountainCarContinuous-v0", "-o",
            str(tmp_path / "z.h5"))
    assert r.code == 2 and "observations" in r.err and len(r.err.strip().splitlines()) == 1
    r = cli("eval", str(files["act2"]), "-o", str(tmp_path / "w.h5"))  # its own env: Pendulum
    assert r.code == 2 and "2-dimensional actions" in r.err and "takes 1-dimensional" in r.err
    assert len(r.err.strip().splitlines()) == 1
    r = cli("eval", str(files["disc"]), "--env", "CartPole-v1", "-o", str(tmp_path / "w2.h5"))
    assert r.code == 2 and "observations" in r.err  # 5-state chain vs CartPole's 4
    r = cli("eval", str(files["pol"]), "--env", "NoSuchEnv-v9", "-o", str(tmp_path / "v.h5"))
    assert r.code == 2 and "NoSuchEnv-v9" in r.err and len(r.err.strip().splitlines()) == 1
    r = cli("eval", str(files["pol"]), "--seeds", "x", "-o", str(tmp_path / "u.h5"))
    assert r.code == 2 and "--seeds" in r.err
    r = cli("eval", str(files["dir"] / "pend.h5"), "-o", str(tmp_path / "t.h5"))
    assert r.code == 2 and "is a dataset file, not a policy" in r.err and "train-policy" in r.err


class PointEnv(gym.Env):
    """A point on a line moving by its action; used to check success and task rewards."""

    observation_space = gym.spaces.Box(-10, 10, (2,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-3, -2))
        return np.array([self.x, 0.0], np.float32), {}

    def step(self, a):
        self.x += float(a[0])
        return np.array([self.x, 0.0], np.float32), -abs(self.x), False, False, {}


def test_rollout_success_and_task_rewards():
    aspace = ActionSpace(False, 1, np.array([-1.0]), np.array([1.0]))
    towards = lambda obs: np.full((len(obs), 1), 0.5)  # noqa: E731 - moves right 0.5 a step
    out = rollout(towards, PointEnv, episodes=4, seed=0, max_steps=10, aspace=aspace,
                  goal=[2.0, 0.0])
    assert out["success"].all() and (out["lengths"] == 10).all()
    away = rollout(lambda o: -towards(o), PointEnv, episodes=4, seed=0, max_steps=10,
                   aspace=aspace, goal=[2.0, 0.0])
    assert not away["success"].any()
    # the radius is 0.5: stopping 0.45 short of the goal succeeds, 0.7 short does not
    for short, want in ((0.45, True), (0.7, False)):
        stop = lambda o, s=short: np.clip(2.0 - s - o[:, :1], -1, 1)  # noqa: E731
        out = rollout(stop, PointEnv, episodes=4, seed=0, max_steps=20, aspace=aspace,
                      goal=[2.0, 0.0])
        assert (out["success"] == want).all(), (short, out["success"])
    # a task reward sums a function of the visited transitions instead of the env reward
    steps = rollout(towards, PointEnv, episodes=2, seed=0, max_steps=5, aspace=aspace,
                    reward_fn=lambda o, a, n, m: np.ones(len(o)))
    np.testing.assert_array_equal(steps["returns"], [5.0, 5.0])
    # deterministic under the seed, and episodes do not depend on how many run side by side
    one = rollout(towards, PointEnv, episodes=3, seed=5, max_steps=4, aspace=aspace, parallel=1)
    many = rollout(towards, PointEnv, episodes=3, seed=5, max_steps=4, aspace=aspace, parallel=3)
    np.testing.assert_array_equal(one["returns"], many["returns"])


def test_maze_d4rl_score_and_success_rate_through_the_cli(cli, tmp_path):
    """maze2d-umaze: `oprl eval` reports the D4RL-normalised score with umaze-dense's published
    references (68.54 / 193.66: oprl's maze reward is the dense one) and the success rate (the
    ball within 0.5 of the goal at some step, the start included), checked against a replay of
    the episodes written here."""
    from oprl_cli.envs.make import make_env
    from oprl_cli.rl.evaluate import episode_seed, flat_obs, load_policy

    ds = tmp_path / "umaze.h5"
    r = cli("collect", "maze2d-umaze", "--steps", "2000", "--seed", "0", "-o", ds)
    assert r.code == 0, r.err
    pol = tmp_path / "bc.h5"
    r = cli("train-policy", ds, "--algo", "bc", "--steps", "100", "--hidden", "32",
            "--threads", "1", "-o", pol)
    assert r.code == 0, r.err
    r = cli("eval", pol, "--episodes", "24", "--seeds", "3", "--max-steps", "300", "--json",
            "-o", tmp_path / "ev.h5")
    assert r.code == 0, r.err
    rep = read_eval_report(tmp_path / "ev.h5")
    summary = json.loads(r.out)["summary"]
    want = 100.0 * (rep.returns.mean(axis=1) - 68.54) / (193.66 - 68.54)
    np.testing.assert_allclose(summary["d4rl_score"]["units"], want)
    assert rep.success is not None and rep.success.shape == (1, 24)
    assert summary["success_rate"]["mean"] == pytest.approx(rep.success.mean())
    assert 0 < rep.success.mean() < 1  # some episodes reach the goal (5 of 24 measured)
    # the replay: same env, same per-episode seeds, the policy's actions clipped to [-1, 1]
    p = load_policy(pol)
    goal = np.asarray(read_policy(pol).dataset_meta["goal"], np.float64)[:2]
    got = []
    for i in range(24):
        env = make_env(p.env_spec)
        s = episode_seed(3, i)
        o, _ = env.reset(seed=s)
        env.action_space.seed(s)
        o = flat_obs(o)
        hit = np.linalg.norm(o[:2] - goal) <= 0.5
        for _ in range(300):
            a = np.clip(np.asarray(p.act_fn(o[None]), np.float64)[0], -1, 1).astype(np.float32)
            o, _, term, trunc, _ = env.step(a)
            o = flat_obs(o)
            hit |= bool(np.linalg.norm(o[:2] - goal) <= 0.5)
            if term or trunc:
                break
        env.close()
        got.append(hit)
    np.testing.assert_array_equal(rep.success[0], got)
