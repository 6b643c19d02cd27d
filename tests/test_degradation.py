"""`oprl degradation`: GT / Avg / Zero / Random table from parallel trainings."""

from __future__ import annotations

import json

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
