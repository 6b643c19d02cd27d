"""Batched AWR (oprl_cli.rl.awr_batched): K runs in one batch equal the same runs trained alone;
overlapped phases equal the sequential order; the same seed gives the same result. Every test
runs twice: with the compiled step loop (OPRL_ENGINE=compiled, which must build here) and with
the pure-torch fallback (OPRL_ENGINE=torch)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from oprl_cli.formats.dataset_type import Dataset
from oprl_cli.rl.awr_batched import td_lambda_returns, train_awr_batch
from oprl_cli.rl.data import td_lambda_reference
from oprl_cli.rl.train import train
from rl_fixtures import bandit, chain

# 4 iterations of 50 critic + 100 actor steps: 600 gradient steps per run
CFG = {"actor_hidden": [32, 16], "critic_hidden": [32, 16], "actor_steps": 100,
       "critic_steps": 50, "batch_size": 64}
TOTAL = 4


@pytest.fixture(autouse=True, params=["compiled", "torch"])
def step_loop(request, monkeypatch):
    monkeypatch.setenv("OPRL_ENGINE", request.param)
    return request.param


def relabelled(ds: Dataset, scale: float) -> Dataset:
    return Dataset(ds.observations, ds.actions, (ds.rewards * scale).astype(np.float32),
                   ds.terminals, ds.timeouts, ds.next_observations, ds.infos, dict(ds.meta))


def episodic(T: int = 1200, length: int = 40, seed: int = 0) -> Dataset:
    """Episodes of ``length`` steps whose next observation is the next row (the value pass's
    shift path), reward -(a - 0.3 x0)^2."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T + 1, 3)).astype(np.float32)
    a = rng.uniform(-1, 1, (T, 1)).astype(np.float32)
    r = (-(a[:, 0] - 0.3 * obs[:T, 0]) ** 2).astype(np.float32)
    timeouts = np.zeros(T, bool)
    timeouts[length - 1::length] = True
    nxt = obs[1:].copy()
    return Dataset(obs[:T].copy(), a, r, np.zeros(T, bool), timeouts, nxt, {},
                   {"name": "episodic", "action_space": {"type": "box", "shape": [1],
                                                         "low": [-1.0], "high": [1.0]}})


def params(algo) -> dict[str, np.ndarray]:
    out = {}
    for name, mod in (("actor", algo.actor), ("critic", algo.critic)):
        for k, v in mod.state_dict().items():
            out[f"{name}.{k}"] = v.detach().numpy().copy()
    return out


def assert_close(a: dict, b: dict, atol: float) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=atol, err_msg=k)


def alone(ds, seed, reference=False):
    def hook(algo):
        algo.use_engine = not reference

    return train(ds, "awr", config=CFG, total=TOTAL, seed=seed, threads=1, on_build=hook)


@pytest.fixture(scope="module")
def sets():
    base = episodic()
    other = episodic(seed=5)  # another dataset of the same size (own observations and actions)
    return [relabelled(base, 1.0), relabelled(base, 0.0), relabelled(base, 3.0), other]


def test_a_batched_run_equals_the_run_trained_alone(sets):
    seeds = [0, 1, 2, 3]
    batch = train_awr_batch(sets, seeds, config=CFG, total=TOTAL)
    for ds, seed, res in zip(sets, seeds, batch):
        solo = alone(ds, seed)
        # the same batches: each run's generators end in the same state
        for g in ("critic_gen", "actor_gen"):
            assert torch.equal(getattr(res.algo, g).get_state(), getattr(solo.algo, g).get_state())
        assert_close(params(res.algo), params(solo.algo), atol=1e-5)
        assert res.units == TOTAL and res.metrics.keys() == solo.metrics.keys()
        # and the autograd / torch.optim.SGD reference of the same run agrees within float noise
        ref = alone(ds, seed, reference=True)
        assert_close(params(res.algo), params(ref.algo), atol=1e-4)
    # the runs did learn different things (different rewards / data / seeds)
    a0, a1 = params(batch[0].algo), params(batch[1].algo)
    assert np.abs(a0["actor.net.0.weight"] - a1["actor.net.0.weight"]).max() > 1e-3


def test_the_same_seeds_give_the_same_batch_every_time(sets):
    a = train_awr_batch(sets[:2], [4, 5], config=CFG, total=3)
    b = train_awr_batch(sets[:2], [4, 5], config=CFG, total=3)
    for x, y in zip(a, b):
        pa, pb = params(x.algo), params(y.algo)
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    c = train_awr_batch(sets[:2], [4, 6], config=CFG, total=3)
    assert not np.array_equal(params(a[1].algo)["actor.net.0.weight"],
                              params(c[1].algo)["actor.net.0.weight"])


def test_overlapped_phases_give_the_sequential_result_bit_for_bit(sets):
    seq = train_awr_batch(sets[:3], [0, 1, 2], config=CFG, total=3, overlap=False)
    par = train_awr_batch(sets[:3], [0, 1, 2], config=CFG, total=3, overlap=True)
    for x, y in zip(seq, par):
        pa, pb = params(x.algo), params(y.algo)
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
        assert x.metrics == y.metrics


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_each_way_of_overlapping_gives_the_sequential_result_bit_for_bit(sets, mode):
    seq = train_awr_batch(sets[:2], [0, 1], config=CFG, total=3, overlap=False)
    par = train_awr_batch(sets[:2], [0, 1], config=CFG, total=3, overlap=mode)
    for x, y in zip(seq, par):
        pa, pb = params(x.algo), params(y.algo)
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
        assert x.metrics == y.metrics


def engine_of(sets, seeds, overlap, split=None):
    from oprl_cli.rl.awr_batched import AWREngine
    from oprl_cli.rl.data import ReplayBuffer
    from oprl_cli.rl.train import build, make_config

    cfg = make_config("awr", CFG)
    algos, bufs = [], []
    for ds, seed in zip(sets, seeds):
        torch.manual_seed(seed)
        algo, spaces, norm = build("awr", ds, cfg)
        algos.append(algo)
        bufs.append(ReplayBuffer(ds, norm, spaces))
    e = AWREngine(algos, bufs, overlap=overlap)
    if split is not None:
        e.split = split
    return e, algos


def test_runs_split_between_the_worker_and_this_process_give_the_sequential_result(sets):
    # the worker takes the actor phase of run 0, this process those of runs 1 and 2 after
    # every run's critic phase; then both compute the value pass
    out = {}
    for mode in ("off", "process"):
        e, algos = engine_of(sets[:3], [0, 1, 2], mode, split=1)
        try:
            ms = [e.train_unit(4) for _ in range(4)]
        finally:
            e.close()
        out[mode] = ([params(a) for a in algos], ms)
    for pa, pb in zip(out["off"][0], out["process"][0]):
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    assert out["off"][1] == out["process"][1]
    # and the split itself changes nothing but rounding
    e, algos = engine_of(sets[:3], [0, 1, 2], "off", split=3)
    for _ in range(4):
        e.train_unit(4)
    for pa, pb in zip(out["off"][0], [params(a) for a in algos]):
        assert_close(pa, pb, atol=1e-6)


def test_a_dead_actor_worker_is_a_clear_error_and_training_leaves_no_process(sets):
    import multiprocessing as mp

    from oprl_cli.errors import OprlError

    import signal

    e, _ = engine_of(sets[:2], [0, 1], "process")
    e.train_unit(10)
    proc = e._worker[0]
    assert proc.is_alive()
    proc.kill()
    proc.join()
    # as the CLI runs: a write to a dead pipe must not end this process
    old = signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    try:
        with pytest.raises(OprlError, match="actor worker"):
            e.train_unit(10)
        from oprl_cli.rl.awr_batched import _send
        import multiprocessing as mp2
        a, b = mp2.Pipe()
        b.close()
        with pytest.raises((BrokenPipeError, OSError)):
            for _ in range(100):  # a socket buffer may take a few messages
                _send(a, b"x" * 100000)
    finally:
        signal.signal(signal.SIGPIPE, old)
    e.close()
    # a whole training (train(), one run) stops its worker when it ends
    train(sets[0], "awr", config=CFG, total=2, seed=0, threads=1)
    assert not [p for p in mp.active_children() if p.name == "oprl-awr-actor"]


def test_a_batched_discrete_run_equals_the_run_trained_alone():
    ds = chain(episodes=100)
    batch = train_awr_batch([ds, ds], [0, 1], config=CFG, total=TOTAL)
    for seed, res in zip([0, 1], batch):
        assert_close(params(res.algo), params(alone(ds, seed).algo), atol=1e-5)


def test_an_interrupted_batch_resumes_to_the_same_policies(tmp_path, sets):
    class Stop(Exception):
        pass

    full = train_awr_batch(sets[:2], [0, 1], config=CFG, total=6)
    cks = [tmp_path / "a.ckpt.h5", tmp_path / "b.ckpt.h5"]

    def boom(done, ms):
        if done == 4:
            raise Stop

    with pytest.raises(Stop):
        train_awr_batch(sets[:2], [0, 1], config=CFG, total=6, checkpoints=cks,
                        checkpoint_every=3, on_unit=boom)
    assert all(p.exists() for p in cks)
    res = train_awr_batch(sets[:2], [0, 1], config=CFG, total=6, checkpoints=cks,
                          checkpoint_every=3)
    for x, y in zip(full, res):
        assert y.resumed_from == 3
        pa, pb = params(x.algo), params(y.algo)
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)
    # a checkpoint of the batch is a single run's checkpoint: train() resumes it alone
    solo = train(sets[0], "awr", config=CFG, total=6, seed=0, threads=1, checkpoint=cks[0])
    assert solo.resumed_from == 3
    assert_close(params(solo.algo), params(full[0].algo), atol=1e-6)


def test_a_batch_whose_checkpoints_disagree_starts_again_to_the_same_policies(tmp_path, sets):
    """A worker killed between writing two runs' checkpoints leaves them at different
    iterations: the retried batch trains from the start and ends where an uninterrupted one
    does (it used to stop with an error, which failed a Ray sweep's retry)."""
    class Stop(Exception):
        pass

    full = train_awr_batch(sets[:2], [0, 1], config=CFG, total=6)
    for folder, at in (("early", 3), ("late", 5)):  # checkpoints at iterations 2 and 4
        (tmp_path / folder).mkdir()

        def boom(done, ms, at=at):
            if done == at:
                raise Stop

        with pytest.raises(Stop):
            train_awr_batch(sets[:2], [0, 1], config=CFG, total=6, checkpoint_every=2,
                            checkpoints=[tmp_path / folder / "a.ckpt.h5",
                                         tmp_path / folder / "b.ckpt.h5"], on_unit=boom)
    mixed = [tmp_path / "early" / "a.ckpt.h5", tmp_path / "late" / "b.ckpt.h5"]
    with pytest.warns(UserWarning, match="from the start"):
        res = train_awr_batch(sets[:2], [0, 1], config=CFG, total=6, checkpoints=mixed,
                              checkpoint_every=2)
    for x, y in zip(full, res):
        assert y.resumed_from is None and y.units == 6
        pa, pb = params(x.algo), params(y.algo)
        for k in pa:
            np.testing.assert_array_equal(pa[k], pb[k], err_msg=k)


def test_a_batch_rejects_datasets_of_different_sizes():
    from oprl_cli.errors import OprlError

    with pytest.raises(OprlError, match="one size"):
        train_awr_batch([bandit(T=300), bandit(T=400)], [0, 1], config=CFG, total=1)


@pytest.mark.parametrize("breaks", [None, [99, 399]])
def test_td_lambda_by_episode_columns_matches_the_backward_loop(breaks):
    rng = np.random.default_rng(1)
    T = 700
    r, v = rng.normal(size=T), rng.normal(size=T)
    ends = rng.random(T) < 0.05
    term = rng.random(T) < 0.3
    got = td_lambda_returns(r, v, ends, term, 0.99, 0.95, breaks=breaks)
    cuts = [0] + [b + 1 for b in (breaks or [])] + [T]
    want = np.concatenate([td_lambda_reference(r[i:j], v[i:j], ends[i:j], term[i:j], 0.99, 0.95)
                           for i, j in zip(cuts[:-1], cuts[1:])])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # one very long episode among short ones takes the scan, with the same answer
    ends2 = np.zeros(T, bool)
    ends2[:100] = True  # 100 one-step episodes, then one of 600 steps
    np.testing.assert_allclose(td_lambda_returns(r, v, ends2, term, 0.99, 0.95),
                               td_lambda_reference(r, v, ends2, term, 0.99, 0.95),
                               rtol=1e-12, atol=1e-12)
