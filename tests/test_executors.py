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


def test_ray_sweep_gives_the_local_table(cli, tmp_path, maze):
    pytest.importorskip("ray")
    loc, ray_out = tmp_path / "local.json", tmp_path / "ray.json"
    r = cli("degradation", maze, "--seeds", "3", "--workers", "2", *BUDGET, "-o", loc)
    assert r.code == 0, r.err
    r = cli("degradation", maze, "--seeds", "3", "--workers", "2", "--executor", "ray",
            *BUDGET, "-o", ray_out)
    assert r.code == 0, r.err
    assert "ray (local)" in r.err
    a, b = _table(loc), _table(ray_out)
    assert len(a[3]) == 9  # 3 seeds x (GT, Avg, Zero)
    assert a == b
    # every result was written by its task into the work folder
    wd = Path(json.loads(ray_out.read_text())["work_dir"])
    assert sorted(p.name for p in wd.glob("*.json")) == sorted(f"{k}.json" for k in a[3])
    r = cli("degradation", maze, "--executor", "ray", "--ray-address", "127.0.0.1:1",
            "--seeds", "1", *BUDGET, "-o", tmp_path / "x.json")
    assert r.code == 2 and "--ray-address" in r.err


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
def test_killing_a_ray_worker_mid_sweep_still_completes_the_table(tmp_path, maze):
    """One worker is SIGKILLed while it trains; Ray retries its task, the table completes."""
    pytest.importorskip("ray")
    from conftest import slow_scale
    from oprl_cli.executors import RayExecutor
    from oprl_cli.rl.degradation import run_degradation

    iters = slow_scale(15, 60)
    cfg = {"actor_steps": 20, "critic_steps": 10, "actor_hidden": [16], "critic_hidden": [16]}
    killed: list[int] = []

    def killer():
        t0 = time.time()
        while time.time() - t0 < 300 and not killed:
            pids = _ray_task_pids()
            if pids:
                time.sleep(1.0)  # let it get into training
                pids = _ray_task_pids()
                if pids:
                    os.kill(pids[0], signal.SIGKILL)
                    killed.append(pids[0])
            time.sleep(0.2)

    th = threading.Thread(target=killer, daemon=True)
    th.start()
    res = run_degradation(str(maze), algo="awr", seeds=3, config=cfg, total=iters,
                          eval_episodes=2, max_steps=40, work_dir=tmp_path / "ray",
                          executor=RayExecutor(workers=2, max_retries=3))
    th.join(timeout=5)
    assert killed, "no Ray task process was found to kill"
    assert len(res.jobs) == 9 and all(len(res.table[c]["returns"]) == 3 for c in res.table)
    local = run_degradation(str(maze), algo="awr", seeds=3, config=cfg, total=iters,
                            eval_episodes=2, max_steps=40, work_dir=tmp_path / "local",
                            executor=LocalExecutor(2))
    print(f"killed pid {killed[0]}; ray table == local table: {res.table == local.table}")
    assert {j["key"] for j in res.jobs} == {j["key"] for j in local.jobs}
