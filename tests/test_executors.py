"""Executors: a sweep's independent trainings locally or as Ray tasks, with the same results."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from oprl_cli.errors import OprlError
from oprl_cli.executors import LocalExecutor, make_executor

BUDGET = ["--iterations", "2", "--set", "actor_steps=5", "--set", "critic_steps=3",
          "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]", "--eval-episodes", "2",
          "--max-steps", "40"]


def square(x):
    return x * x


def fail_on_three(x):
    if x == 3:
        raise OprlError("three is bad")
    return x


def test_local_executor_in_process():
    """(Worker processes: tests/test_degradation.py runs a sweep with --workers 2.)"""
    assert list(LocalExecutor(1).map(square, [1, 2, 3])) == [1, 4, 9]
    done = []
    with pytest.raises(OprlError, match="three"):
        for r in LocalExecutor(1).map(fail_on_three, range(5)):
            done.append(r)
    assert done == [0, 1, 2]  # each result came out as its job finished
    with pytest.raises(OprlError, match="--executor"):
        make_executor("dask")
    with pytest.raises(OprlError, match="--ray-address needs"):
        make_executor("local", ray_address="auto")


def test_ray_executor_needs_ray_or_says_how(monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **k):
        if name == "ray":
            raise ImportError("no ray")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(OprlError, match=r"pip install 'oprl\[ray\]'"):
        list(make_executor("ray", workers=1).map(square, [1]))


@pytest.fixture(scope="module")
def maze(tmp_path_factory):
    from conftest import run_cli

    p = tmp_path_factory.mktemp("ray") / "maze.h5"
    r = run_cli("collect", "maze2d-umaze", "--steps", "600", "-o", p)
    assert r.code == 0, r.err
    return p


def _table(path):
    res = json.loads(Path(path).read_text())
    return res["table"], res["random"], res["degradation_pct"], \
        {j["key"]: j["return"] for j in res["jobs"]}


def test_ray_address_where_nothing_listens_fails_fast(cli, tmp_path, maze):
    pytest.importorskip("ray")
    r = cli("degradation", maze, "--executor", "ray", "--ray-address", "127.0.0.1:1",
            "--seeds", "1", *BUDGET, "-o", tmp_path / "x.json")
    assert r.code == 2 and "--ray-address" in r.err  # before any Ray starts
    assert len(r.err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def ray_here():
    """One local Ray (2 CPUs), started as ``--executor ray`` starts it, for this module's
    sweeps (an executor uses a Ray already started in its process, and leaves it running):
    Ray's start-up and its workers' imports are paid once."""
    pytest.importorskip("ray")
    from oprl_cli.executors import RayExecutor

    ray, started = RayExecutor(workers=2)._init()
    yield ray
    if started:
        ray.shutdown()


def test_ray_sweep_gives_the_local_table(cli, tmp_path, maze, ray_here):
    """The suite installs ray (the test extra), so CI runs one small sweep through Ray: 3
    trainings as Ray tasks on 2 CPUs give the table of the same trainings in this process
    (batches of 2 AWR runs and 1 on both sides: a batched run and a single one differ by
    float rounding)."""
    loc, ray_out = tmp_path / "local.json", tmp_path / "ray.json"
    r = cli("degradation", maze, "--seeds", "1", "--workers", "1", "--batch-runs", "2",
            *BUDGET, "-o", loc)
    assert r.code == 0, r.err
    tb = tmp_path / "tb"  # tensorboard: in the test extra, as ray is
    r = cli("degradation", maze, "--seeds", "1", "--workers", "2", "--batch-runs", "2",
            "--executor", "ray", *BUDGET, "-o", ray_out, "--tensorboard", tb)
    assert r.code == 0, r.err
    assert "ray (local)" in r.err
    a, b = _table(loc), _table(ray_out)
    assert sorted(a[3]) == ["avg-s0", "gt-s0", "zero-s0"]
    assert a == b
    # every result was written by its task into the work folder
    wd = Path(json.loads(ray_out.read_text())["work_dir"])
    assert sorted(p.name for p in wd.glob("*-s0.json")) == sorted(f"{k}.json" for k in a[3])
    assert all((wd / f"{k}.policy.h5").exists() for k in a[3])
    # Ray reports finished jobs only: each training's run holds its return
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    for k, ret in b[3].items():
        ea = EventAccumulator(str(tb / "ray" / k))
        ea.Reload()
        assert [e.value for e in ea.Scalars("eval/return")] == [pytest.approx(ret, rel=1e-5)]


def _ray_task_pids() -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                cmd = Path(f"/proc/{d}/cmdline").read_bytes()
            except OSError:
                continue
            if cmd.startswith(b"ray::_ray_task"):
                out.append(int(d))
    return out


@pytest.mark.slow
def test_killing_a_ray_worker_mid_sweep_still_completes_the_table(tmp_path, maze, ray_here):
    """One worker is SIGKILLed while it trains; Ray retries its task, the table completes.
    (CI: 1 seed, 3 tasks; OPRL_SLOW=1: 3 seeds and a local run beside it.)"""
    pytest.importorskip("ray")
    from conftest import slow_scale
    from oprl_cli.executors import RayExecutor
    from oprl_cli.rl.degradation import run_degradation

    iters, seeds = slow_scale(15, 60), slow_scale(1, 3)
    cfg = {"actor_steps": 20, "critic_steps": 10, "actor_hidden": [16], "critic_hidden": [16]}
    killed: list[int] = []

    def killer():
        t0 = time.time()
        while time.time() - t0 < 300 and not killed:
            pids = _ray_task_pids()
            if pids:
                time.sleep(0.2)  # let it get into its work (warm workers start at once)
                pids = _ray_task_pids()
                if pids:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
            time.sleep(0.2)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    res = run_degradation(str(maze), algo="awr", seeds=seeds, config=cfg, total=iters,
                          eval_episodes=2, max_steps=40, work_dir=tmp_path / "ray",
                          executor=RayExecutor(workers=2, max_retries=3))
    th.join(timeout=5)
    assert killed, "no Ray task process was found to kill"
    keys = sorted(f"{c}-s{s}" for c in ("gt", "avg", "zero") for s in range(seeds))
    assert sorted(j["key"] for j in res.jobs) == keys
    assert all(len(res.table[c]["returns"]) == seeds for c in res.table)
    if os.environ.get("OPRL_SLOW") == "1":
        local = run_degradation(str(maze), algo="awr", seeds=seeds, config=cfg, total=iters,
                                eval_episodes=2, max_steps=40, work_dir=tmp_path / "local",
                                executor=LocalExecutor(2))
        print(f"killed pid {killed[0]}; ray table == local table: {res.table == local.table}")
        assert {j["key"] for j in res.jobs} == {j["key"] for j in local.jobs}
