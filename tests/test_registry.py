"""Self-describing registries (algorithms, acquisitions, task rewards, environment families)
and the one rule for an acquisition that needs a model when none exists."""

from __future__ import annotations


import numpy as np
import pytest

from oprl_cli.errors import OprlError
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.labels import LABEL_A, LABEL_SKIP, Labels
from reward_helpers import synthetic_dataset


# ---- algorithms ---------------------------------------------------------------------------------

def test_builtin_algorithms_describe_themselves():
    from oprl_cli.rl import (ALGORITHM_REGISTRY, algorithm_class, algorithm_names,
                             check_algorithm_class, get_algorithm)
    from oprl_cli.rl.train import make_config

    builtins = ALGORITHM_REGISTRY.builtin_names()
    assert builtins == ["awr", "iql", "cql", "bc", "bcq", "bear"]
    assert algorithm_names()[:len(builtins)] == builtins
    for name in builtins:
        cls = get_algorithm(name)
        check_algorithm_class(name, cls)
        assert cls.name == name and cls.__module__ == f"oprl_cli.rl.{name}"
        assert algorithm_class(name) is cls and algorithm_class(cls) is cls
        assert type(make_config(name)) is type(make_config(cls)) is cls.config_class
    assert get_algorithm("awr").unit == "iteration" and get_algorithm("iql").unit == "step"
    assert get_algorithm("bcq").policy_class.__name__ == "BCQPolicy"
    with pytest.raises(OprlError, match="unknown --algo 'sac'"):
        get_algorithm("sac")
    with pytest.raises(TypeError, match="lacks"):
        check_algorithm_class("x", type("X", (), {"name": "x"}))


def test_train_policy_help_states_the_classes_defaults(cli):
    from oprl_cli.rl import get_algorithm

    from oprl_cli.rl import ALGORITHM_REGISTRY

    for command in ("train-policy", "degradation"):
        text = " ".join(cli(command, "--help").out.split())
        for name in ALGORITHM_REGISTRY.builtin_names():
            cls = get_algorithm(name)
            assert f"{name} {cls.default_length:,}" in text, (command, name)
            if command == "train-policy":
                assert f"{name} {cls.checkpoint_every:,} {cls.unit}s" in text, name


@pytest.fixture
def iteration_algo():
    """An in-process registered algorithm that trains in iterations (BC, 3 per default run)."""
    from oprl_cli.rl import ALGORITHM_REGISTRY, register_algorithm
    from oprl_cli.rl.bc import BC

    class TinyIterations(BC):
        name = "tiny-iter"
        unit = "iteration"
        default_length = 3
        checkpoint_every = 2

    register_algorithm(TinyIterations)
    yield TinyIterations
    ALGORITHM_REGISTRY.unregister("tiny-iter")


def test_a_registered_algorithm_drives_train_policy_and_eval(cli, tmp_path, iteration_algo):
    from oprl_cli.formats.dataset import write_dataset
    from oprl_cli.formats.policy import read_policy
    from rl_fixtures import pendulum

    d = write_dataset(pendulum(episodes=2, steps=10), tmp_path / "p.h5", Provenance.make())
    r = cli("train-policy", d, "--algo", "tiny-iter", "--steps", "5")
    assert r.code == 2 and "--steps is for" in r.err and "tiny-iter trains in --iterations" in r.err
    r = cli("train-policy", d, "--algo", "tiny-iter", "--hidden", "8", "-o", tmp_path / "a.h5")
    assert r.code == 0, r.err
    pf = read_policy(tmp_path / "a.h5")
    assert pf.training["units"] == 3 and pf.training["unit"] == "iteration"
    assert pf.config["hidden"] == [8]  # --hidden set the config's `hidden` field
    r = cli("train-policy", d, "--algo", "tiny-iter", "--iterations", "5", "-o", tmp_path / "b.h5")
    assert r.code == 0 and read_policy(tmp_path / "b.h5").training["units"] == 5
    r = cli("eval", tmp_path / "b.h5", "--episodes", "1", "-o", tmp_path / "e.h5")
    assert r.code == 0, r.err


# ---- acquisitions -------------------------------------------------------------------------------

def test_acquisition_table_and_the_generic_score_path():
    from oprl_cli.reward.acquisition import (Acquisition, disagreement, get_acquisition,
                                             info_gain, score_pairs)
    from oprl_cli.reward.select import parse_acquisition

    assert parse_acquisition("drop-info") == ("dropout", "info")
    assert parse_acquisition("random") == (None, None)
    assert not get_acquisition("random").needs_model
    rng = np.random.default_rng(0)
    returns = rng.normal(size=(5, 30)).astype(np.float32)
    pairs = rng.integers(0, 30, (100, 2))
    for measure, fn in (("dis", lambda a, b, beta: disagreement(a, b)),
                        ("info", lambda a, b, beta: info_gain(a, b, beta))):
        generic = Acquisition("g", "ensemble", fn)
        np.testing.assert_allclose(generic.score_pairs(returns, pairs, 2.0, chunk=7),
                                   score_pairs(returns, pairs, measure, 2.0), rtol=1e-5,
                                   atol=1e-6)
    with pytest.raises(ValueError, match="posterior"):
        Acquisition("bad", "gp", lambda a, b, beta: a)
    bad = Acquisition("short", "ensemble", lambda a, b, beta: np.zeros(1))
    with pytest.raises(OprlError, match="gave 1 values"):
        bad.score_pairs(returns, pairs, 1.0)


# ---- task rewards and environment families ------------------------------------------------------

def test_task_registry_accepts_functions_and_rejects_other_things():
    from oprl_cli.envs.task_rewards import TASK_REGISTRY, TASK_REWARDS, _adapt, get_task_reward

    assert TASK_REGISTRY.builtin_names() == list(TASK_REWARDS)

    def lefty(obs, actions, next_obs, meta):
        """1 left of zero."""
        return (next_obs[:, 0] < 0).astype(np.float32)

    tr = _adapt("lefty", lefty)
    assert tr.description == "1 left of zero."
    assert tr(np.zeros((2, 2)), np.zeros((2, 1)), np.array([[-1.0, 0], [1, 0]])).tolist() == [1, 0]
    with pytest.raises(TypeError):
        _adapt("x", 3)
    TASK_REGISTRY.register("lefty", tr)
    try:
        assert get_task_reward("lefty") is tr
    finally:
        TASK_REGISTRY.unregister("lefty")
    with pytest.raises(OprlError, match="unknown task reward 'lefty'"):
        get_task_reward("lefty")


def test_collect_records_the_family_and_render_eval_dispatch_on_it():
    from oprl_cli.collectors import collect
    from oprl_cli.envs.families import family_of, guess_family
    from oprl_cli.render import renderer_kind
    from oprl_cli.rl.evaluate import _reports_success

    ds = collect("cartpole-free", steps=400, seed=0)
    assert ds.meta["family"] == "cartpole" and renderer_kind(ds) == "cartpole"
    # the recorded family wins over the names...
    ds.meta["name"] = ds.meta["task"] = "maze-lookalike"
    assert renderer_kind(ds) == "cartpole"
    assert not _reports_success({"family": "cartpole", "goal": [0, 0]})
    assert _reports_success({"family": "maze", "goal": [0, 0]})
    # ...and a dataset without one (written before families) is guessed as before
    del ds.meta["family"]
    assert renderer_kind(ds) == "maze" and guess_family(ds.meta) == "maze"
    assert _reports_success({"goal": [0, 0]})
    assert family_of({"name": "hopper-medium"}).renderer == "mujoco"
    assert family_of({"family": "no-such-family", "name": "x"}).name == "generic"
    with pytest.raises(OprlError, match="--noise applies only"):
        collect("cartpole-free", steps=10, noise=0.1)


# ---- the one rule: an acquisition that needs a model, when none exists ------------------------

@pytest.fixture(scope="module")
def small():
    from oprl_cli.reward.pool import PoolSpec, pool_for_dataset

    ds = synthetic_dataset(n_episodes=12, mean_len=120, seed=1)
    pool = pool_for_dataset(ds, PoolSpec(length=20, snippets=30, pairs=120, heldout=0).validate(),
                            "mem", "0" * 64)
    return ds, pool


def _labels(pool, idx, labs):
    sa, sb, ln = pool.pair_rows(np.asarray(idx))
    n = len(idx)
    return Labels("mem", "0" * 64, pool.sha256 or None, sa, sb, ln, np.asarray(idx), labs,
                  ["test"] * n, np.zeros(n))


def test_scorer_for_is_the_one_rule(small):
    from oprl_cli.reward.loop import scorer_for
    from oprl_cli.reward.model import RewardConfig

    ds, pool = small
    tiny = RewardConfig(members=2, hidden=(8,), epochs=1)
    # 3. no model, no labels: a random round that records what was asked for
    sc = scorer_for("ensem-info", ds)
    assert sc.model is None and sc.used == "random" and sc.requested == "ensem-info"
    assert "no labels yet" in sc.note
    # ... also when every label is a skip
    skipped = _labels(pool, [0, 1], [LABEL_SKIP, LABEL_SKIP])
    sc = scorer_for("ensem-info", ds, labels=skipped)
    assert sc.model is None and sc.used == "random" and "all skipped" in sc.note
    # 2. usable labels: a model of the acquisition's kind, fitted from them
    lab = _labels(pool, [0, 1, 2], [LABEL_A, LABEL_SKIP, LABEL_A])
    sc = scorer_for("drop-dis", ds, labels=lab, labels_ref="l.h5", config=tiny)
    assert sc.used == "drop-dis" and sc.source == "fitted" and sc.model.config.kind == "dropout"
    assert sc.description == "fitted from l.h5"
    # 1. a model given is used as it is (and must be of the acquisition's kind)
    given = scorer_for("drop-info", ds, model=sc.model, model_ref="m.h5")
    assert given.model is sc.model and given.source == "given"
    with pytest.raises(OprlError, match="needs a ensemble reward model"):
        scorer_for("ensem-dis", ds, model=sc.model, model_ref="m.h5")
    # random never needs one
    assert scorer_for("random", ds, labels=lab).model is None


def test_live_learning_without_a_model_follows_the_rule(small):
    """Live labelling with --acq ensem-dis and no --model: random pairs until a usable answer,
    then a fitted model picks; the live transitions equal a sequential replay."""
    from oprl_cli.interactive.live import LiveLearner

    ds, pool = small
    empty = Labels.empty("mem", "0" * 64)
    learner = LiveLearner(ds, pool, "ensem-dis", None, seed=3)
    s0 = learner.initial(empty)
    assert s0.model is None and s0.pair is not None
    s1 = learner.transition(s0, LABEL_SKIP)  # a skip: still no model, still random
    assert s1.model is None and learner.refits == 0
    s2 = learner.transition(s1, LABEL_A)  # a usable answer: a model is fitted from scratch
    assert s2.model is not None and s2.model.config.kind == "ensemble" and learner.refits == 1
    s3 = learner.transition(s2, LABEL_A)  # then refitted warm
    answers = _labels(pool, [s0.pair, s1.pair, s2.pair], [LABEL_SKIP, LABEL_A, LABEL_A])
    ref = LiveLearner(ds, pool, "ensem-dis", None, seed=3).replay(empty, answers)
    assert ref.pair == s3.pair
    np.testing.assert_array_equal(ref.model.state_rewards(ds.observations[:50], None, seed=0),
                                  s3.model.state_rewards(ds.observations[:50], None, seed=0))
