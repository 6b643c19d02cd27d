"""Entry-point plugins: an installed package adds a task reward, an acquisition function and an
offline RL algorithm that the CLI uses with no edit to oprl (tests/plugin_pkg)."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import write_dataset
from rl_fixtures import pendulum

PKG = Path(__file__).resolve().parent / "plugin_pkg"


def _install(target: Path) -> None:
    """pip-install the plugin package (a copy, so that no build files land in tests/) into
    ``target``: a folder that then goes on sys.path with the package's .dist-info, which is
    where importlib.metadata finds its entry points."""
    src = target.parent / "src"
    shutil.copytree(PKG, src)
    p = subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                        "--no-build-isolation", "--no-index", "--target", str(target), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr


def _broken_dist(target: Path) -> None:
    """A second 'installed' distribution whose entry points are broken."""
    di = target / "oprl_broken_plugin-0.1.dist-info"
    di.mkdir()
    (di / "METADATA").write_text("Metadata-Version: 2.1\nName: oprl-broken-plugin\n"
                                 "Version: 0.1\n")
    (di / "entry_points.txt").write_text(
        "[oprl.acquisitions]\nbroken-acq = oprl_no_such_module:ACQ\n"
        "[oprl.tasks]\nnot-a-reward = json:__doc__\n")


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory):
    base = tmp_path_factory.mktemp("plugin")
    target = base / "site"
    _install(target)
    _broken_dist(target)
    return target


@pytest.fixture
def installed(plugin_path, monkeypatch):
    from oprl_cli.registry import reset_plugins

    monkeypatch.syspath_prepend(str(plugin_path))
    importlib.invalidate_caches()
    reset_plugins()
    yield plugin_path
    monkeypatch.undo()
    for m in [m for m in sys.modules if m.startswith("oprl_example_plugin")]:
        del sys.modules[m]
    importlib.invalidate_caches()
    reset_plugins()


def test_plugin_extensions_work_through_the_cli(cli, installed, tmp_path):
    from oprl_cli.formats.eval_report import read_eval_report
    from oprl_cli.formats.labels import read_labels
    from oprl_cli.formats.policy import read_policy
    from oprl_cli.formats.queries import read_queries

    ds = pendulum(episodes=12, steps=50)
    d = write_dataset(ds, tmp_path / "pend.h5", Provenance.make(seed=0))
    r = cli("pool", d, "--length", "10", "--snippets", "40", "--pairs", "200", "--heldout", "20")
    assert r.code == 0, r.err
    pool = r.out.strip()
    # round 0 (no labels): random, by the one rule; the plugin's task reward teaches
    r = cli("query", pool, "--acq", "ensem-std", "-n", "6", "-o", tmp_path / "q0.h5")
    assert r.code == 0, r.err
    lab = tmp_path / "labels.h5"
    r = cli("label", "--oracle", "--task", "upper-half", tmp_path / "q0.h5", "-o", lab)
    assert r.code == 0, r.err
    labels = read_labels(lab)
    q0 = read_queries(tmp_path / "q0.h5")
    # the answers are the plugin reward's: A preferred iff its snippet spends more steps up
    up = (ds.next_observations[:, 0] > 0).astype(np.float64)
    ra = np.array([up[a:a + n].sum() for a, n in zip(q0.start_a, q0.length)])
    rb = np.array([up[b:b + n].sum() for b, n in zip(q0.start_b, q0.length)])
    want = np.where(ra > rb, 0, np.where(rb > ra, 1, 2))
    np.testing.assert_array_equal(labels.label, want)
    assert "upper-half" in labels.teacher[0]
    # with labels: the plugin acquisition scores with a model fitted from them
    r = cli("query", pool, "--acq", "ensem-std", "--labels", lab, "-n", "4", "--json",
            "-o", tmp_path / "q1.h5")
    assert r.code == 0, r.err
    q1 = read_queries(tmp_path / "q1.h5")
    assert q1.acquisition == "ensem-std" and q1.model.startswith("fitted from")
    assert np.all(q1.score >= 0) and np.all(np.diff(q1.score) <= 1e-6) and q1.score[0] > 0
    # the plugin algorithm trains (its own unit and default length) and its policy evaluates
    r = cli("train-policy", d, "--algo", "mean-action", "-o", tmp_path / "pol.h5")
    assert r.code == 0, r.err
    pf = read_policy(tmp_path / "pol.h5")
    assert pf.algo == "mean-action" and pf.training["units"] == 200
    assert pf.training["unit"] == "step"
    r = cli("train-policy", d, "--algo", "mean-action", "--iterations", "3")
    assert r.code == 2 and "--iterations is for" in r.err
    r = cli("eval", tmp_path / "pol.h5", "--task", "upper-half", "--episodes", "2",
            "-o", tmp_path / "ev.h5")
    assert r.code == 0, r.err
    rep = read_eval_report(tmp_path / "ev.h5")
    assert rep.returns.shape[-1] == 2
    assert np.all((rep.returns >= 0) & (rep.returns <= 50))  # steps with the pole up


def test_plugin_names_are_listed_without_importing_them(installed):
    from oprl_cli.envs.task_rewards import TASK_REGISTRY
    from oprl_cli.reward.acquisition import ACQUISITION_REGISTRY
    from oprl_cli.rl import algorithm_names

    assert "mean-action" in algorithm_names()
    assert "upper-half" in TASK_REGISTRY.names() and "ensem-std" in ACQUISITION_REGISTRY
    assert "oprl_example_plugin.algo" not in sys.modules
    from oprl_cli.errors import OprlError

    with pytest.raises(OprlError) as e:  # unknown names list the plugins' too
        ACQUISITION_REGISTRY.get("bald")
    assert "ensem-std" in str(e.value) and "ensem-dis" in str(e.value)


def test_a_broken_plugin_is_one_line_naming_it(cli, installed, tmp_path):
    ds = pendulum(episodes=4, steps=30)
    d = write_dataset(ds, tmp_path / "pend.h5", Provenance.make(seed=0))
    r = cli("pool", d, "--length", "10", "--snippets", "10", "--pairs", "20", "--heldout", "2")
    assert r.code == 0, r.err
    pool = r.out.strip()
    r = cli("query", pool, "--acq", "broken-acq", "-n", "1")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    assert "broken-acq" in r.err and "oprl-broken-plugin" in r.err and \
        "oprl_no_such_module" in r.err and "ModuleNotFoundError" in r.err
    r = cli("eval", "--uniform-random", d, "--task", "not-a-reward", "--episodes", "1")
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    assert "not-a-reward" in r.err and "oprl.tasks" in r.err
    # the rest still works
    r = cli("query", pool, "--acq", "random", "-n", "1", "-o", tmp_path / "q.h5")
    assert r.code == 0, r.err
