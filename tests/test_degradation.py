"""`oprl degradation`: GT / Avg / Zero / Random table from parallel trainings."""

from __future__ import annotations

import json

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from oprl_cli.formats.policy import read_policy
from oprl_cli.rl.degradation import degradation_pct
from rl_fixtures import chain, pendulum

BUDGET = ["--iterations", "2", "--set", "actor_steps=5", "--set", "critic_steps=3",
          "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]", "--eval-episodes", "2"]


@pytest.fixture(scope="module")
def pend(tmp_path_factory):
    p = tmp_path_factory.mktemp("deg") / "pend.h5"
    write_dataset(pendulum(episodes=4, steps=15), p, Provenance.make(seed=0))
    return p


def test_degradation_in_worker_processes(cli, tmp_path, pend):
    out = tmp_path / "deg.json"
    r = cli("degradation", str(pend), "--algo", "awr", "--seeds", "2", "--workers", "2",
            *BUDGET, "-o", str(out), "--json")
    assert r.code == 0, r.err
    res = json.loads(out.read_text())
    assert json.loads(r.out)["output"] == str(out)
    t = res["table"]
    assert set(t) == {"gt", "avg", "zero"} and all(len(t[c]["returns"]) == 2 for c in t)
    assert len(res["random"]["units"]) == 2
    want = degradation_pct(t["gt"]["mean"], t["avg"]["mean"], t["zero"]["mean"],
                           res["random"]["mean"])
    assert res["degradation_pct"] == pytest.approx(want)
    assert "Degr. %" in r.err and "Random" in r.err  # the table on stderr
    jobs = {j["key"]: j for j in res["jobs"]}
    assert sorted(jobs) == ["avg-s0", "avg-s1", "gt-s0", "gt-s1", "zero-s0", "zero-s1"]
    pf = read_policy(jobs["zero-s1"]["policy"])
    assert pf.dataset_meta["reward"]["source"] == "zero" and pf.training["seed"] == 1
    # avg rewards are constant, zero rewards are zero: the two trainings saw different data
    assert read_policy(jobs["avg-s0"]["policy"]).dataset_meta["reward"]["source"] == "avg"
    # started again: finished jobs are reused, the numbers are the same
    r2 = cli("degradation", str(pend), "--algo", "awr", "--seeds", "2", "--workers", "1",
             *BUDGET, "-o", str(tmp_path / "again.json"), "--work-dir", res["work_dir"])
    assert r2.code == 0, r2.err
    res2 = json.loads((tmp_path / "again.json").read_text())
    assert all(j.get("reused") for j in res2["jobs"])
    assert res2["table"] == res["table"]


def test_degradation_bad_input_exits_2(cli, tmp_path, pend):
    p = tmp_path / "noenv.h5"
    write_dataset(pendulum(episodes=2, steps=5, with_env=False), p, Provenance.make())
    r = cli("degradation", str(p), "-o", str(tmp_path / "x.json"))
    assert r.code == 2 and "evaluation environment" in r.err and len(r.err.strip().splitlines()) == 1
    c = tmp_path / "chain.h5"
    write_dataset(chain(episodes=3), c, Provenance.make())
    r = cli("degradation", str(c), "--algo", "cql", "-o", str(tmp_path / "y.json"))
    assert r.code == 2
    r = cli("degradation", str(pend), "--seeds", "0", "-o", str(tmp_path / "z.json"))
    assert r.code == 2 and "--seeds" in r.err


KILL_BUDGET = ["--iterations", "30", "--set", "actor_steps=5", "--set", "critic_steps=3",
               "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]", "--eval-episodes", "1",
               "--seeds", "1", "--workers", "1", "--algo", "awr", "--batch-runs", "1"]


def _kill_at_first_checkpoint(pend, work, out, budget=None):
    """Start `oprl degradation` as a process and SIGKILL it as soon as a job has written a
    checkpoint (mid-training: its policy is not written yet)."""
    import os
    import subprocess
    import sys
    import time

    cmd = [sys.executable, "-m", "oprl_cli", "degradation", str(pend), *(budget or KILL_BUDGET),
           "--work-dir", str(work), "-o", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        t0 = time.time()
        while p.poll() is None and time.time() - t0 < 180:
            if _checkpoints(work):
                p.kill()
                break
            time.sleep(0.005)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -9, f"finished before a checkpoint was seen: {p.stderr.read()}"
    assert not out.exists()
    return _checkpoints(work)


def _checkpoints(work):
    """Finished checkpoint files (not the temporary files they are written through)."""
    return sorted(p for p in work.rglob("*.ckpt.h5") if not p.name.startswith(".")) \
        if work.exists() else []


def _jobs(path):
    return {j["key"]: j for j in json.loads(path.read_text())["jobs"]}


def test_killed_job_resumes_from_its_checkpoint_and_a_changed_config_retrains(cli, tmp_path,
                                                                              pend):
    import shutil

    from oprl_cli.paths import checkpoint_path_for

    work = tmp_path / "work"
    ckpts = _kill_at_first_checkpoint(pend, work, tmp_path / "killed.json")
    assert len(ckpts) == 1
    done = read_policy(ckpts[0], with_train_state=True).checkpoint["units"]
    assert 0 < done < 30
    stale = tmp_path / "stale"
    shutil.copytree(work, stale)
    # the same command again: the killed job resumes from its checkpoint
    out = tmp_path / "resumed.json"
    r = cli("degradation", str(pend), *KILL_BUDGET, "--work-dir", str(work), "-o", str(out))
    assert r.code == 0, r.err
    jobs = _jobs(out)
    resumed = [k for k, j in jobs.items() if j.get("resumed_from")]
    assert len(resumed) == 1 and jobs[resumed[0]]["resumed_from"] == done, jobs
    assert all(j["units"] == 30 for j in jobs.values())
    # ... to the same policies and numbers as an uninterrupted experiment
    ref = tmp_path / "ref.json"
    r = cli("degradation", str(pend), *KILL_BUDGET, "--work-dir", str(tmp_path / "fresh"),
            "-o", str(ref))
    assert r.code == 0, r.err
    assert json.loads(out.read_text())["table"] == json.loads(ref.read_text())["table"]
    refs = _jobs(ref)
    for k, j in jobs.items():
        a, b = read_policy(j["policy"]), read_policy(refs[k]["policy"])
        for name in a.actor_state:
            np.testing.assert_array_equal(a.actor_state[name], b.actor_state[name])
    # a changed config on the killed work folder: every job trains afresh (the stale
    # checkpoint of the other config is not resumed, and is no error)
    out2 = tmp_path / "changed.json"
    r = cli("degradation", str(pend), *KILL_BUDGET, "--set", "actor_steps=6",
            "--work-dir", str(stale), "-o", str(out2))
    assert r.code == 0, r.err
    for j in _jobs(out2).values():
        assert not j.get("reused") and not j.get("resumed_from"), j
        assert read_policy(j["policy"]).config["actor_steps"] == 6
        assert not checkpoint_path_for(j["policy"]).exists()
    # and a changed config on a finished folder retrains instead of reusing
    out3 = tmp_path / "changed-again.json"
    r = cli("degradation", str(pend), *KILL_BUDGET, "--set", "critic_steps=4",
            "--work-dir", str(work), "-o", str(out3))
    assert r.code == 0, r.err
    assert not any(j.get("reused") for j in _jobs(out3).values())
    assert all(read_policy(j["policy"]).config["critic_steps"] == 4
               for j in _jobs(out3).values())


def test_batched_degradation_equals_separate_runs(cli, tmp_path, pend):
    """The default (AWR's jobs as one batched model) gives each job the policy and return that
    it gets trained alone (--batch-runs 1)."""
    outs = {}
    for name, extra in (("batched", []), ("separate", ["--batch-runs", "1", "--workers", "1"])):
        out = tmp_path / f"{name}.json"
        r = cli("degradation", str(pend), "--algo", "awr", "--seeds", "2", *BUDGET, *extra,
                "-o", str(out))
        assert r.code == 0, r.err
        outs[name] = json.loads(out.read_text())
    b, s = outs["batched"], outs["separate"]
    assert {j["batch_runs"] for j in b["jobs"]} == {6} and b["workers"] == 1
    assert {j["batch_runs"] for j in s["jobs"]} == {1}
    for jb, js in zip(b["jobs"], s["jobs"]):
        assert jb["key"] == js["key"]
        wb, ws = read_policy(jb["policy"]).actor_state, read_policy(js["policy"]).actor_state
        for k in ws:
            np.testing.assert_allclose(wb[k], ws[k], rtol=0, atol=1e-5, err_msg=k)
        assert jb["return"] == pytest.approx(js["return"], rel=1e-3, abs=1e-3)
    assert b["degradation_pct"] == pytest.approx(s["degradation_pct"], abs=0.5)
    # batches of 4: two batches (4 + 2), the same policies again
    out = tmp_path / "by4.json"
    r = cli("degradation", str(pend), "--algo", "awr", "--seeds", "2", *BUDGET,
            "--batch-runs", "4", "-o", str(out))
    assert r.code == 0, r.err
    j4 = json.loads(out.read_text())["jobs"]
    assert sorted(j["batch_runs"] for j in j4) == [2, 2, 4, 4, 4, 4]
    for ja, js in zip(j4, s["jobs"]):
        wa, ws = read_policy(ja["policy"]).actor_state, read_policy(js["policy"]).actor_state
        for k in ws:
            np.testing.assert_allclose(wa[k], ws[k], rtol=0, atol=1e-5, err_msg=k)
    r = cli("degradation", str(pend), "--batch-runs", "-1", "-o", str(tmp_path / "bad.json"))
    assert r.code == 2 and "--batch-runs" in r.err and len(r.err.strip().splitlines()) == 1


def test_killed_batch_resumes_from_its_checkpoints(cli, tmp_path, pend):
    """A batched degradation killed mid-training resumes its jobs from their checkpoints and
    ends where an uninterrupted batched run ends."""
    budget = [*KILL_BUDGET[:-2], "--batch-runs", "0"]
    work = tmp_path / "work"
    ckpts = _kill_at_first_checkpoint(pend, work, tmp_path / "killed.json", budget)
    assert ckpts
    out = tmp_path / "resumed.json"
    r = cli("degradation", str(pend), *budget, "--work-dir", str(work), "-o", str(out))
    assert r.code == 0, r.err
    jobs = _jobs(out)
    assert sum(1 for j in jobs.values() if j.get("resumed_from")) == len(ckpts)
    assert all(j["units"] == 30 for j in jobs.values())
    ref = tmp_path / "ref.json"
    r = cli("degradation", str(pend), *budget, "--work-dir", str(tmp_path / "fresh"),
            "-o", str(ref))
    assert r.code == 0, r.err
    refs = _jobs(ref)
    for k, j in jobs.items():
        a, b = read_policy(j["policy"]), read_policy(refs[k]["policy"])
        for name in a.actor_state:
            np.testing.assert_allclose(a.actor_state[name], b.actor_state[name], rtol=0,
                                       atol=1e-5, err_msg=f"{k} {name}")
