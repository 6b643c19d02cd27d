"""Training driver and `oprl train-policy`: checkpoints, resume, policy files, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import dataset_sha256, write_dataset
from oprl_cli.formats.policy import read_policy
from oprl_cli.rl.train import make_config, train
from oprl_cli.paths import checkpoint_path_for
from rl_fixtures import bandit, chain, pendulum

TINY = {
    "awr": ({"actor_hidden": [8], "critic_hidden": [8], "actor_steps": 5, "critic_steps": 3}, 6),
    "iql": ({"hidden": [8]}, 12),
    "cql": ({"hidden": [8], "n_actions": 2, "batch_size": 32}, 12),
    "bc": ({"hidden": [8]}, 12),
    "bcq": ({"actor_hidden": [8], "critic_hidden": [8], "vae_hidden": [8], "n_samples": 2,
             "eval_samples": 4, "batch_size": 32}, 12),
    "bear": ({"actor_hidden": [8], "critic_hidden": [8], "vae_hidden": [8], "n_mmd_samples": 2,
              "n_target_samples": 2, "batch_size": 32, "warmup_steps": 8}, 12),
}


class Interrupt(Exception):
    pass


def interrupt_then_resume(ds, algo, cfg, total, ck):
    """Train to half-way plus one unit, interrupted (checkpoint at half-way), then resume."""
    def boom(done, m):
        if done == total // 2 + 1:
            raise Interrupt

    with pytest.raises(Interrupt):
        train(ds, algo, config=cfg, total=total, seed=7, threads=1, checkpoint=ck,
              checkpoint_every=total // 2, on_unit=boom)
    assert ck.exists() and read_policy(ck, with_train_state=True).checkpoint["units"] == total // 2
    res = train(ds, algo, config=cfg, total=total, seed=7, threads=1, checkpoint=ck,
                checkpoint_every=total // 2)
    assert res.resumed_from == total // 2 and res.units == total
    return res


def assert_same_modules(x, y):
    a, b = x.algo.state_dict()["modules"], y.algo.state_dict()["modules"]
    for name in a:
        for k in a[name]:
            np.testing.assert_array_equal(a[name][k].numpy(), b[name][k].numpy(),
                                          err_msg=f"{name}.{k}")


@pytest.mark.parametrize("algo", sorted(TINY))
def test_interrupted_run_resumes_to_the_same_policy(tmp_path, algo):
    ds = bandit(T=400)
    cfg, total = TINY[algo]
    full = train(ds, algo, config=cfg, total=total, seed=7, threads=1)
    assert_same_modules(full, interrupt_then_resume(ds, algo, cfg, total, tmp_path / "p.ckpt.h5"))


def test_same_seed_same_policy_other_seed_differs():
    ds = bandit(T=300)
    runs = [train(ds, "bc", config={"hidden": [8]}, total=10, seed=s, threads=1).algo.actor
            for s in (1, 1, 2)]
    w = [r.net[0].weight.detach().numpy() for r in runs]
    np.testing.assert_array_equal(w[0], w[1])
    assert not np.array_equal(w[0], w[2])


def test_checkpoint_of_another_run_is_refused(tmp_path):
    from oprl_cli.errors import OprlError

    ds = bandit(T=200)
    ck = tmp_path / "x.ckpt.h5"
    with pytest.raises(Interrupt):
        train(ds, "bc", config={"hidden": [8]}, total=10, seed=0, threads=1, checkpoint=ck,
              checkpoint_every=2, on_unit=lambda d, m: (_ for _ in ()).throw(Interrupt) if d == 3 else None)
    with pytest.raises(OprlError, match="different run.*config lr"):
        train(ds, "bc", config={"hidden": [8], "lr": 0.1}, total=10, seed=0, threads=1,
              checkpoint=ck)


@pytest.fixture(scope="module")
def pend_h5(tmp_path_factory):
    p = tmp_path_factory.mktemp("pend") / "pend.h5"
    write_dataset(pendulum(episodes=4, steps=20), p, Provenance.make(seed=0))
    return p


def test_cli_train_policy_writes_a_policy_and_resumes(cli, tmp_path, pend_h5):
    out = tmp_path / "p.h5"
    sets = ["--set", "actor_steps=5", "--set", "critic_steps=3", "--hidden", "16"]
    # a checkpoint as an interrupted CLI run leaves it (same config, dataset, seed)
    cfg = make_config("awr", {"actor_steps": 5, "critic_steps": 3, "actor_hidden": [16],
                              "critic_hidden": [16]})
    from oprl_cli.formats.dataset import read_dataset

    ds = read_dataset(str(pend_h5))
    ck = checkpoint_path_for(out)
    with pytest.raises(Interrupt):
        train(ds, "awr", config=cfg, total=4, seed=1, threads=1, checkpoint=ck,
              checkpoint_every=2, dataset_ref=str(pend_h5), dataset_sha256=dataset_sha256(pend_h5),
              on_unit=lambda d, m: (_ for _ in ()).throw(Interrupt) if d == 3 else None)
    r = cli("train-policy", str(pend_h5), "--algo", "awr", "--iterations", "4", *sets,
            "--seed", "1", "--threads", "1", "-o", str(out), "--json")
    assert r.code == 0, r.err
    info = json.loads(r.out)
    assert info["output"] == str(out) and info["resumed_from"] == 2 and info["units"] == 4
    assert not ck.exists()  # removed after a finished run
    pf = read_policy(out)
    assert pf.algo == "awr" and pf.dataset_sha256 == dataset_sha256(pend_h5)
    assert pf.config["actor_steps"] == 5 and pf.policy["hidden"] == [16]
    # the same command from scratch gives the same weights
    out2 = tmp_path / "q.h5"
    r2 = cli("train-policy", str(pend_h5), "--algo", "awr", "--iterations", "4", *sets,
             "--seed", "1", "--threads", "1", "-o", str(out2))
    assert r2.code == 0 and r2.out.strip() == str(out2)
    pf2 = read_policy(out2)
    for k in pf.actor_state:
        np.testing.assert_array_equal(pf.actor_state[k], pf2.actor_state[k])
    # an existing output is not overwritten
    r3 = cli("train-policy", str(pend_h5), "--algo", "bc", "--steps", "2", "-o", str(out))
    assert r3.code == 2 and "already exists" in r3.err


@pytest.mark.parametrize("args, msg", [
    (["--algo", "cql"], "discrete actions"),
    (["--algo", "awr", "--steps", "5"], "--steps is for"),
    (["--algo", "bc", "--iterations", "5"], "--iterations is for awr"),
    (["--algo", "sac"], "unknown --algo"),
    (["--algo", "bc", "--set", "nonsense=1"], "unknown BCConfig option"),
    (["--algo", "bc", "--steps", "0"], "must be positive"),
])
def test_cli_bad_input_one_line_exit_2(cli, tmp_path, args, msg):
    p = tmp_path / "chain.h5"
    write_dataset(chain(episodes=5), p, Provenance.make())
    r = cli("train-policy", str(p), *args, "-o", str(tmp_path / "x.h5"))
    assert r.code == 2, r.err
    assert msg in r.err and len(r.err.strip().splitlines()) == 1, r.err


def test_cli_missing_dataset_exit_2(cli, tmp_path):
    r = cli("train-policy", str(tmp_path / "nope.h5"), "-o", str(tmp_path / "x.h5"))
    assert r.code == 2 and "no such file" in r.err and len(r.err.strip().splitlines()) == 1


def test_ctrl_c_keeps_the_checkpoint_and_a_rerun_resumes(tmp_path, pend_h5):
    """A real interruption: SIGINT to a running `oprl train-policy`, then the same command."""
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "p.h5"
    ck = checkpoint_path_for(out)
    cmd = [sys.executable, "-m", "oprl_cli", "train-policy", str(pend_h5), "--algo", "bc",
           "--steps", "100000000", "--hidden", "8", "--checkpoint-every", "200", "--threads", "1",
           "-o", str(out)]
    # default SIGINT disposition in the child, so that Python turns it into KeyboardInterrupt
    # even when this test runs in a background job (where the shell ignores SIGINT)
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, OMP_NUM_THREADS="1"),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        t0 = time.time()
        while not ck.exists() and time.time() - t0 < 120 and p.poll() is None:
            time.sleep(0.2)
        assert ck.exists(), p.stderr.read() if p.poll() is not None else "no checkpoint in 120 s"
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err  # typer 0.29 turns Ctrl-C into exit code 130
    assert err.strip().splitlines()[-1] == "oprl: interrupted"
    assert ck.exists() and not out.exists()
    done = read_policy(ck, with_train_state=True).checkpoint["units"]
    assert done >= 200 and done % 200 == 0
    # the same command with a reachable length resumes from the checkpoint
    cmd[cmd.index("100000000")] = str(done + 20)
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["resumed_from"] == done and info["units"] == done + 20
    assert out.exists() and not ck.exists()


@pytest.mark.parametrize("algo", ["bc", "iql", "cql"])
def test_bfloat16_run_is_repeatable_and_resumes_to_the_same_policy(tmp_path, algo):
    ds = bandit(T=400)
    cfg, total = TINY[algo]
    cfg = {**cfg, "precision": "bfloat16"}
    full = train(ds, algo, config=cfg, total=total, seed=7, threads=1)
    again = train(ds, algo, config=cfg, total=total, seed=7, threads=1)
    assert_same_modules(full, again)
    assert_same_modules(full, interrupt_then_resume(ds, algo, cfg, total, tmp_path / "p.ckpt.h5"))


DISCRETE = sorted(a for a in TINY if a in ("awr", "bc", "iql"))


@pytest.mark.parametrize("algo, space", [(a, "box") for a in sorted(TINY)]
                         + [(a, "discrete") for a in DISCRETE])
def test_saved_policy_reloads_to_the_same_actions(tmp_path, algo, space):
    """Every algorithm, continuous and discrete: the policy file rebuilt by `oprl eval`'s loader
    acts exactly as the trained actor, on states inside and outside the data's range."""
    from oprl_cli.rl.evaluate import load_policy
    from oprl_cli.rl.train import save_policy

    cfg, total = TINY[algo]
    ds = bandit(T=200) if space == "box" else chain(episodes=20)
    res = train(ds, algo, config=cfg, total=total, seed=3, threads=1)
    p = save_policy(res, tmp_path / f"{algo}.h5", Provenance.make(seed=3))
    rng = np.random.default_rng(0)
    obs = np.concatenate([ds.observations[:16],
                          5.0 * rng.normal(size=(8, ds.observations.shape[1]))]).astype(np.float32)
    want = res.algo.actor.act(obs)
    got = load_policy(p).act_fn(obs)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    if space == "box":  # a trained policy is not constant: the comparison has teeth
        assert np.ptp(np.asarray(want)) > 0
    pf = read_policy(p)
    assert pf.algo == algo
