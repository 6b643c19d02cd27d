"""`--tensorboard DIR`: the four training commands write TensorBoard event files, read back
here with TensorBoard's own event reader, one run per subfolder named after the output."""

from __future__ import annotations

import json
import math

import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from reward_helpers import write_synthetic
from rl_fixtures import pendulum

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402

POOL = ("--snippets", "40", "--pairs", "300", "--heldout", "200")
SMALL = ("--members", "3", "--hidden", "32,32", "--lr", "1e-3")
AWR = ["--iterations", "3", "--set", "actor_steps=5", "--set", "critic_steps=3",
       "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]"]


def scalars(folder) -> dict[str, list[tuple[int, float]]]:
    """tag -> [(step, value)] of the run in ``folder``, read by TensorBoard's reader."""
    ea = EventAccumulator(str(folder))
    ea.Reload()
    return {t: [(e.step, e.value) for e in ea.Scalars(t)] for t in ea.Tags()["scalars"]}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("tb") / "data.h5", n_episodes=30,
                           mean_len=200, seed=3)


@pytest.fixture(scope="module")
def pend(tmp_path_factory):
    p = tmp_path_factory.mktemp("tbp") / "pend.h5"
    write_dataset(pendulum(episodes=4, steps=15), p, Provenance.make(seed=0))
    return p


@pytest.fixture(scope="module")
def learned(data, tmp_path_factory):
    """One learn-reward run with --tensorboard: (folder, summary, tensorboard dir)."""
    from conftest import run_cli

    tb = tmp_path_factory.mktemp("tb-logs")
    out = tmp_path_factory.mktemp("lr") / "run"
    r = run_cli("learn-reward", data, "--acq", "ensem-dis", "--initial", "4", "--rounds", "3",
                "--per-round", "3", "--epochs-round", "2", *POOL, *SMALL, "-o", out,
                "--tensorboard", tb, "--json")
    assert r.code == 0, r.err
    return out, json.loads(r.out), tb


def test_learn_reward_writes_heldout_accuracy_per_round(learned):
    out, summary, tb = learned
    assert [p.name for p in tb.iterdir()] == ["run"]  # one run, named after the folder
    s = scalars(tb / "run")
    hist = summary["history"]
    assert [st for st, _ in s["round/heldout_accuracy"]] == [0, 1, 2, 3]
    for (st, v), row in zip(s["round/heldout_accuracy"], hist):
        assert v == pytest.approx(row["heldout_accuracy"], abs=1e-6)
        assert 0.0 <= v <= 1.0
    assert [v for _, v in s["round/labels"]] == [4, 7, 10, 13]
    assert [v for _, v in s["round/train_loss"]] == pytest.approx(
        [row["train_loss"] for row in hist], rel=1e-5)
    assert all(v > 0 for _, v in s["speed/rounds_per_s"])
    assert {"time/select_s", "time/label_s", "time/fit_s"} <= set(s)


def test_fit_reward_writes_a_falling_loss_curve(cli, learned, tmp_path):
    out, _, _ = learned
    tb = tmp_path / "tb"
    model = tmp_path / "m.reward.h5"
    r = cli("fit-reward", out / "labels.h5", "--epochs", "8", *SMALL, "-o", model,
            "--tensorboard", tb, "--json")
    assert r.code == 0, r.err
    metrics = json.loads(r.out)
    assert [p.name for p in tb.iterdir()] == ["m.reward"]
    s = scalars(tb / "m.reward")
    loss = s["train/loss"]
    assert [st for st, _ in loss] == list(range(1, 9))
    assert loss[-1][1] < loss[0][1]  # the Bradley-Terry loss falls over the epochs
    assert s["fit/final_loss"] == [(8, pytest.approx(metrics["final_loss"], rel=1e-5))]
    assert 0.5 < s["fit/train_accuracy"][0][1] <= 1.0
    assert len(s["speed/epochs_per_s"]) == 7 and all(v > 0 for _, v in s["speed/epochs_per_s"])
    assert s["speed/steps_per_s"][0][1] > 0
    # fitted again with --force: the run is replaced, not appended to
    r = cli("fit-reward", out / "labels.h5", "--epochs", "3", *SMALL, "-o", model, "--force",
            "--tensorboard", tb)
    assert r.code == 0, r.err
    assert [st for st, _ in scalars(tb / "m.reward")["train/loss"]] == [1, 2, 3]


def test_train_policy_writes_losses_and_speed(cli, pend, tmp_path):
    tb = tmp_path / "tb"
    r = cli("train-policy", pend, "--algo", "awr", *AWR, "-o", tmp_path / "p.policy.h5",
            "--tensorboard", tb, "--json")
    assert r.code == 0, r.err
    metrics = json.loads(r.out)["metrics"]
    s = scalars(tb / "p.policy")
    # every metric the training reports, at the iteration it was reported (the last: 3)
    assert {f"train/{k}" for k in metrics} <= set(s)
    for k, v in metrics.items():
        assert s[f"train/{k}"][-1] == (3, pytest.approx(v, rel=1e-5))
    speed = s["speed/iterations_per_s"]
    assert speed and speed[-1][0] == 3 and all(v > 0 and math.isfinite(v) for _, v in speed)


def test_degradation_writes_a_run_per_training_and_the_table(cli, pend, tmp_path):
    tb = tmp_path / "tb"
    out = tmp_path / "deg.json"
    r = cli("degradation", pend, "--seeds", "1", "--workers", "1", *AWR, "--eval-episodes", "2",
            "-o", out, "--tensorboard", tb)
    assert r.code == 0, r.err
    res = json.loads(out.read_text())
    root = tb / "deg"
    assert sorted(p.name for p in root.iterdir()) == ["avg-s0", "gt-s0", "table", "zero-s0"]
    for job in res["jobs"]:
        s = scalars(root / job["key"])
        assert s["eval/return"] == [(3, pytest.approx(job["return"], rel=1e-5))]
        assert "train/critic_loss" in s and "train/actor_loss" in s
    t = scalars(root / "table")
    for c in ("gt", "avg", "zero"):
        assert t[f"return/{c}"] == [(3, pytest.approx(res["table"][c]["mean"], rel=1e-5))]
    assert t["return/random"][0][1] == pytest.approx(res["random"]["mean"], rel=1e-5)
    assert t["degradation_pct"][0][1] == pytest.approx(res["degradation_pct"], rel=1e-5)
    # the bar's lines off a terminal: each training's return, the count done, an ETA
    assert "3/3 trainings done" in r.err and "ETA" in r.err


def test_without_tensorboard_the_option_says_what_to_install(cli, pend, tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_tensorboard(name, *a, **k):
        if name == "tensorboard" or name.startswith("tensorboard."):
            raise ImportError("no tensorboard")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_tensorboard)
    for cmd in (["train-policy", pend], ["degradation", pend], ["fit-reward", "x.h5"],
                ["learn-reward", pend]):
        r = cli(*cmd, "--tensorboard", tmp_path / "tb", "-o", tmp_path / "never")
        assert r.code == 2, (cmd, r.err)
        assert r.err.strip().splitlines() == [
            "oprl: error: --tensorboard needs TensorBoard, which is not installed; "
            "pip install 'oprl[tensorboard]'"]
    assert not (tmp_path / "tb").exists() and not (tmp_path / "never").exists()


def test_a_command_that_fails_early_leaves_no_run(cli, pend, tmp_path):
    tb = tmp_path / "tb"
    r = cli("fit-reward", tmp_path / "missing.labels.h5", "--tensorboard", tb)
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    r = cli("train-policy", pend, "--algo", "awr", "--iterations", "0", "--tensorboard", tb)
    assert r.code == 2 and "--iterations" in r.err
    assert not tb.exists()


def test_a_run_is_flushed_when_interrupted(tmp_path):
    """Ctrl-C (KeyboardInterrupt) inside the run: what was added is on disk at once (the
    periodic flush would come only after runs.FLUSH_S seconds)."""
    from oprl_cli import runs

    with pytest.raises(KeyboardInterrupt):
        with runs.scalars(tmp_path, "x.policy.h5") as tb:
            for i in range(3):
                tb.add("train/loss", 1.0 / (i + 1), i)
            raise KeyboardInterrupt
    assert scalars(tmp_path / "x.policy")["train/loss"] == [
        (0, 1.0), (1, 0.5), (2, pytest.approx(1 / 3))]


def test_train_policy_interrupted_has_its_scalars_on_disk(cli, pend, tmp_path, monkeypatch):
    """Ctrl-C during train-policy (a KeyboardInterrupt raised in its progress callback right
    after its third report was written): exit 130, and every report is in the event file.
    (Whether the run was closed rather than flushed when garbage-collected is checked by
    test_a_run_is_flushed_when_interrupted, where the writer is still referenced.)"""
    from oprl_cli import runs
    from oprl_cli.cli import train_policy

    seen = []

    class Interrupting(runs.TrainingScalars):
        def __call__(self, done, total, metrics):
            super().__call__(done, total, metrics)
            if metrics:
                seen.append(done)
                if len(seen) == 3:  # 0.5 s after the first report: before a periodic flush
                    raise KeyboardInterrupt

    monkeypatch.setattr(train_policy, "TrainingScalars", Interrupting)
    tb = tmp_path / "tb"
    r = cli("train-policy", pend, "--algo", "awr", *AWR[:1], "100000", *AWR[2:],
            "-o", tmp_path / "p.h5", "--tensorboard", tb)
    assert r.code == 130, r.err
    s = scalars(tb / "p")
    assert [st for st, _ in s["train/actor_loss"]] == seen


def test_training_scalars_rate_and_a_resumed_run_appends(tmp_path):
    from oprl_cli import runs

    clock = iter([10.0, 12.0, 13.0])
    with runs.scalars(tmp_path, "r.policy.h5") as tb:
        cb = runs.TrainingScalars(tb, "step", clock=lambda: next(clock))
        cb(0, 30, {})
        cb(10, 30, {"loss": 2.0})
        cb(30, 30, {"loss": 1.0, "note": "text is left out"})
    with runs.scalars(tmp_path, "r.policy.h5", fresh=False) as tb:  # resumed: appended
        tb.add("train/loss", 0.5, 40)
    s = scalars(tmp_path / "r.policy")
    assert s["speed/steps_per_s"] == [(10, 5.0), (30, 20.0)]
    # two event files in one folder (TensorBoard reads them in file-name order, which in one
    # process and one second follows a counter as text): compare the points, not the order
    assert sorted(s["train/loss"]) == [(10, 2.0), (30, 1.0), (40, 0.5)]
    assert set(s) == {"speed/steps_per_s", "train/loss"}
