"""Damaged labels files given to every command that reads one: `label --interactive` (which
appends to it), `label --oracle`, `fit-reward` and `query --labels`. Each refuses with exit 2 and
one line naming the file, and leaves the file as it was."""

from __future__ import annotations

import h5py
import pytest

from reward_helpers import write_synthetic


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from conftest import run_cli

    d = tmp_path_factory.mktemp("damage")
    data = write_synthetic(d / "data.h5", n_episodes=20, mean_len=150)
    pool = d / "pool.h5"
    r = run_cli("pool", data, "--snippets", "30", "--pairs", "200", "--heldout", "20", "-o", pool)
    assert r.code == 0, r.err
    q = d / "q.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "4", "--seed", "1", "-o", q).code == 0
    lab = d / "labels.h5"
    r = run_cli("label", "--oracle", q, "-o", lab)
    assert r.code == 0, r.err
    q2 = d / "q2.h5"
    assert run_cli("query", pool, "--acq", "random", "-n", "2", "--seed", "2", "-o", q2).code == 0
    good = lab.read_bytes()
    damaged = {}
    damaged["truncated"] = good[: len(good) // 2]
    damaged["not-hdf5"] = b"start_a,start_b,label\n1,2,0\n"
    for name, edit in (("bad-value", lambda h5: h5["label"].__setitem__(0, 7)),
                       ("missing-field", lambda h5: h5.__delitem__("start_b"))):
        p = d / f"{name}.h5"
        p.write_bytes(good)
        with h5py.File(p, "a") as h5:
            edit(h5)
        damaged[name] = p.read_bytes()
    return {"dir": d, "pool": pool, "q": q2, "damaged": damaged}


KINDS = ["truncated", "not-hdf5", "bad-value", "missing-field"]


def _damaged(files, tmp_path, kind):
    p = tmp_path / f"{kind}.h5"
    p.write_bytes(files["damaged"][kind])
    return p


def _refused(r, path, before: bytes):
    lines = r.err.strip().splitlines()
    assert r.code == 2, r.err
    assert len(lines) == 1 and str(path) in lines[0], r.err
    assert "Traceback" not in r.err
    assert path.read_bytes() == before  # nothing written over the person's file


@pytest.mark.parametrize("kind", KINDS)
def test_fit_reward_refuses_damaged_labels(cli, files, tmp_path, kind):
    p = _damaged(files, tmp_path, kind)
    r = cli("fit-reward", p, "-o", tmp_path / "m.h5", "--members", "2", "--hidden", "8")
    _refused(r, p, files["damaged"][kind])
    assert not (tmp_path / "m.h5").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_query_refuses_damaged_labels(cli, files, tmp_path, kind):
    p = _damaged(files, tmp_path, kind)
    r = cli("query", files["pool"], "--labels", p, "--acq", "ensem-dis", "-n", "2",
            "-o", tmp_path / "q.h5")
    _refused(r, p, files["damaged"][kind])
    assert not (tmp_path / "q.h5").exists()


@pytest.mark.parametrize("kind", KINDS)
def test_label_refuses_to_append_to_damaged_labels(cli, files, tmp_path, kind, monkeypatch):
    monkeypatch.setenv("OPRL_TTY", "none")
    p = _damaged(files, tmp_path, kind)
    r = cli("label", "--interactive", "--oracle", files["q"], "-o", p)
    _refused(r, p, files["damaged"][kind])
    r = cli("label", "--oracle", files["q"], "-o", p)
    _refused(r, p, files["damaged"][kind])
