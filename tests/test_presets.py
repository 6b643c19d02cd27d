"""`--preset paper`: the paper's code's choices where oprl's defaults differ; options given on
the command line (and --set fields) win over the preset."""

from __future__ import annotations

import json

import pytest

from oprl_cli import presets
from oprl_cli.formats.policy import read_policy
from oprl_cli.formats.queries import read_queries
from oprl_cli.reward.model import load_reward_model
from oprl_cli.rl.degradation import degradation_pct, resolve_denominator
from reward_helpers import write_synthetic

SMALL = ("--snippets", "40", "--pairs", "300", "--heldout", "100", "--members", "2",
         "--hidden", "8,8", "--initial", "2", "--rounds", "1")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    return write_synthetic(tmp_path_factory.mktemp("preset") / "data.h5", n_episodes=12,
                           mean_len=120, seed=4)


def _summary(cli, data, out, *extra):
    r = cli("learn-reward", data, "--acq", "ensem-info", *SMALL, *extra, "-o", out, "--json")
    assert r.code == 0, r.err
    return json.loads((out / "summary.json").read_text())


def test_learn_reward_and_query_take_the_papers_choices_unless_given(cli, data, tmp_path):
    plain = _summary(cli, data, tmp_path / "plain")
    paper = _summary(cli, data, tmp_path / "paper", "--preset", "paper")
    assert plain["acq_beta"] is None and plain["reward_config"]["normalize"] is True
    assert paper["acq_beta"] == 10.0 and paper["reward_config"]["normalize"] is False
    assert plain["mc_masks"] == "fixed" and paper["mc_masks"] == "per-pair"
    m = load_reward_model(paper["reward"])
    assert m.config.normalize is False
    # what the command line says wins over the preset
    mine = _summary(cli, data, tmp_path / "mine", "--preset", "paper", "--acq-beta", "3",
                    "--normalize-inputs")
    assert mine["acq_beta"] == 3.0 and mine["reward_config"]["normalize"] is True
    given = _summary(cli, data, tmp_path / "given", "--preset", "paper", "--mc-masks", "fixed")
    assert given["mc_masks"] == "fixed"
    bad = cli("learn-reward", data, "--acq", "drop-dis", *SMALL, "--mc-masks", "fresh", "-o",
              tmp_path / "bad")
    assert bad.code == 2 and len(bad.err.strip().splitlines()) == 1 and "--mc-masks" in bad.err
    # query: the preset's information-gain temperature goes into the queries' record
    run = tmp_path / "plain"
    qs = {}
    for name, extra in (("default", []), ("paper", ["--preset", "paper"]),
                        ("given", ["--preset", "paper", "--acq-beta", "2"])):
        r = cli("query", run / "pool.h5", "--model", run / "reward.h5", "--acq", "ensem-info",
                "-n", "1", *extra, "-o", tmp_path / f"q-{name}.h5")
        assert r.code == 0, r.err
        qs[name] = read_queries(r.out.strip()).search.get("beta")
    assert qs["paper"] == 10.0 and qs["given"] == 2.0 and qs["default"] != 10.0


def test_query_fits_its_scoring_model_with_the_presets_raw_inputs(cli, data, tmp_path):
    run = tmp_path / "run"
    s = _summary(cli, data, run)
    scores = {}
    for name, extra in (("standard", ["--normalize-inputs"]), ("raw", ["--raw-inputs"]),
                        ("paper", ["--preset", "paper", "--acq-beta", "1"]), ("default", [])):
        # no --model: the scoring model is fitted from --labels (the preset's temperature is
        # overridden to the default's, so only the inputs differ)
        r = cli("query", run / "pool.h5", "--labels", s["labels_file"], "--acq", "ensem-info",
                "-n", "3", *extra, "-o", tmp_path / f"q-{name}.h5")
        assert r.code == 0, r.err
        scores[name] = read_queries(r.out.strip()).score
    assert list(scores["paper"]) == list(scores["raw"])
    assert list(scores["default"]) == list(scores["standard"])
    assert list(scores["raw"]) != list(scores["standard"])


def test_fit_reward_raw_inputs_and_a_warm_start_keeps_its_models(cli, data, tmp_path):
    run = tmp_path / "run"
    s = _summary(cli, data, run)  # standardised inputs
    raw = cli("fit-reward", s["labels_file"], "--preset", "paper", "--members", "2",
              "--hidden", "8,8", "-o", tmp_path / "raw.h5")
    assert raw.code == 0, raw.err
    assert load_reward_model(raw.out.strip()).config.normalize is False
    # warm-started from a standardised model: the preset does not contradict it
    warm = cli("fit-reward", s["labels_file"], "--preset", "paper", "--init", s["reward"],
               "-o", tmp_path / "warm.h5")
    assert warm.code == 0, warm.err
    assert load_reward_model(warm.out.strip()).config.normalize is True
    # ... but the flag given on the command line does, and says so in one line
    bad = cli("fit-reward", s["labels_file"], "--raw-inputs", "--init", s["reward"],
              "-o", tmp_path / "bad.h5")
    assert bad.code == 2 and "--normalize" in bad.err and len(bad.err.strip().splitlines()) == 1


def test_train_policy_preset_scales_awr_steps_by_task(cli, tmp_path):
    ds = tmp_path / "umaze.h5"
    assert cli("collect", "maze2d-umaze", "--steps", "1200", "-o", ds).code == 0
    r = cli("train-policy", ds, "--preset", "paper", "--iterations", "1",
            "--set", "actor_hidden=[8]", "--set", "critic_hidden=[8]", "-o", tmp_path / "p.h5")
    assert r.code == 0, r.err
    cfg = read_policy(r.out.strip()).config
    assert (cfg["critic_steps"], cfg["actor_steps"], cfg["recent_transitions"]) == \
        (513, 1026, 50_000)
    # a --set field wins over the preset
    r = cli("train-policy", ds, "--preset", "paper", "--iterations", "1", "--set",
            "actor_steps=7", "--set", "critic_steps=5", "--set", "actor_hidden=[8]",
            "--set", "critic_hidden=[8]", "-o", tmp_path / "q.h5")
    assert r.code == 0, r.err
    cfg = read_policy(r.out.strip()).config
    assert (cfg["critic_steps"], cfg["actor_steps"], cfg["recent_transitions"]) == (5, 7, 50_000)


def test_preset_training_table():
    assert presets.training("paper", "awr", {"name": "maze2d-medium"}) == (
        {"recent_transitions": 50_000, "critic_steps": 586, "actor_steps": 1172}, None)
    assert presets.training("paper", "awr", {"name": "halfcheetah-random"}) == (
        {"recent_transitions": 50_000, "critic_steps": 733, "actor_steps": 1465}, 1000)
    assert presets.training("paper", "awr", {"name": "hopper-random"}) == (
        {"recent_transitions": 50_000}, None)
    assert presets.training("paper", "iql", {"name": "maze2d-umaze"}) == ({}, None)
    assert presets.training(None, "awr", {"name": "maze2d-umaze"}) == ({}, None)


def test_degradation_denominators_match_the_papers_tables():
    # the paper's BCQ table (|GT| denominator): maze2d-umaze 104.2 / 36.5 / 41.8 / 49.5 -> 52.5,
    # maze2d-medium 106.6 / 23.3 / 28.5 / 44.8 -> 58.0, hopper-random 199.8 / 186.0 / 199.4 /
    # 18.3 -> 0.2
    assert degradation_pct(104.2, 36.5, 41.8, 49.5, "abs-gt") == pytest.approx(52.5, abs=0.05)
    assert degradation_pct(106.6, 23.3, 28.5, 44.8, "abs-gt") == pytest.approx(58.0, abs=0.05)
    assert degradation_pct(199.8, 186.0, 199.4, 18.3, "abs-gt") == pytest.approx(0.2, abs=0.05)
    # the same numbers with the AWR table's range denominator differ
    assert degradation_pct(104.2, 36.5, 41.8, 49.5) == pytest.approx(54.7 / 67.7 * 100, abs=0.1)
    assert resolve_denominator("paper", "awr") == "range"
    assert resolve_denominator("paper", "bcq") == "abs-gt"


def test_unknown_preset_is_one_line_exit_2(cli, data, tmp_path):
    r = cli("learn-reward", data, "--preset", "nope", "-o", tmp_path / "x")
    assert r.code == 2 and "unknown preset 'nope'" in r.err and "paper" in r.err
    assert len(r.err.strip().splitlines()) == 1


def test_paper_differences_document_covers_every_preset_entry():
    """PAPER_DIFFERENCES.md names every option and config field the paper preset sets."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "PAPER_DIFFERENCES.md").read_text()
    p = presets.get("paper")
    for command, opts in p.options.items():
        assert f"`{command}`" in doc or command in doc, command
        for k, v in opts.items():
            assert presets._flag(k, v).split()[0] in doc, (command, k)
    for algo, cfg in p.training_all.items():
        for k, v in cfg.items():
            assert f"{k}={v}" in doc, k
    for algo, tasks in p.training_by_task.items():
        for t in tasks:
            for k, v in t.config.items():
                assert k in doc and f"{v:,}" in doc, (t.prefix, k, v)
            if t.length:
                assert f"{t.length:,} iterations" in doc, t.prefix


def test_tie_break_is_recorded_and_the_paper_preset_takes_the_first(cli, data, tmp_path):
    """learn-reward records each round's ties (summary.json and the queries files) and its
    --tie-break; --preset paper breaks ties by the first candidate, as the paper's argmax."""
    plain = _summary(cli, data, tmp_path / "plain", "--acq", "ensem-dis", "--tie-break", "soft")
    paper = _summary(cli, data, tmp_path / "paper", "--acq", "ensem-dis", "--preset", "paper")
    assert plain["tie_break"] == "soft" and paper["tie_break"] == "first"
    for s, tb in ((plain, "soft"), (paper, "first")):
        r0, r1 = s["history"]
        assert r0["search"]["top_ties"] is None  # round 0 is random: nothing scored
        srch = r1["search"]
        assert srch["tie_break"] == tb and srch["top_ties"] >= 1
        assert 1 <= srch["top_ties_after"] <= srch["top_ties"]
        q = read_queries(tmp_path / ("plain" if tb == "soft" else "paper") / "queries-01.h5")
        assert q.search["top_ties"] == srch["top_ties"] and q.search["tie_break"] == tb
    given = _summary(cli, data, tmp_path / "given", "--acq", "ensem-dis", "--preset", "paper",
                     "--tie-break", "random")
    assert given["tie_break"] == "random"
    r = cli("info", tmp_path / "plain" / "queries-01.h5", "--json")
    assert r.code == 0, r.err
    assert "share the top score" in json.loads(r.out)["ties"]
    bad = cli("learn-reward", data, *SMALL, "--tie-break", "best", "-o", tmp_path / "bad")
    assert bad.code == 2 and len(bad.err.strip().splitlines()) == 1 and "--tie-break" in bad.err
