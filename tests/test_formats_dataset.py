"""Dataset sources round-trip, and every kind of bad dataset input is rejected with exit 2."""

from __future__ import annotations

import json
import os
import shutil

import h5py
import numpy as np
import pytest

from oprl_cli.errors import FormatError
from oprl_cli.formats.common import Provenance, sha256_file
from oprl_cli.formats.dataset import read_dataset, write_dataset
from oprl_cli.formats.dataset_type import Dataset


def make_ds(T=30, discrete=False, seed=0) -> Dataset:
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T + 1, 3)).astype(np.float32)
    term = np.zeros(T, bool)
    tout = np.zeros(T, bool)
    tout[9] = True
    term[19] = True
    tout[T - 1] = True
    nxt = obs[1:].copy()
    acts = rng.integers(0, 2, T).astype(np.int64) if discrete else \
        rng.uniform(-1, 1, (T, 2)).astype(np.float32)
    return Dataset(obs[:-1], acts, rng.normal(size=T).astype(np.float32), term, tout, nxt,
                   {"qpos": rng.normal(size=(T, 2))},
                   {"name": "toy", "observation_space": {"type": "box", "shape": [3]}})


def same(a: Dataset, b: Dataset):
    for k in ("observations", "next_observations", "actions", "rewards", "terminals",
              "timeouts"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    assert set(a.infos) == set(b.infos)
    for k in a.infos:
        np.testing.assert_array_equal(a.infos[k], b.infos[k])


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("fmt", ["hdf5", "minari"])
def test_round_trip(tmp_path, fmt, discrete):
    ds = make_ds(discrete=discrete)
    out = tmp_path / ("d.h5" if fmt == "hdf5" else "d")
    write_dataset(ds, out, Provenance.make(seed=7, command="test"), fmt=fmt)
    back = read_dataset(out)
    same(ds, back)
    assert back.source_format == fmt
    assert back.episodes() == [(0, 10), (10, 20), (20, 30)]
    assert back.provenance["seed"] == 7 and back.provenance["kind"] == "dataset"
    assert back.meta["name"] == "toy"
    assert back.discrete == discrete


def test_minari_folder_loads_with_minari(tmp_path, monkeypatch):
    import minari

    ds = make_ds()
    write_dataset(ds, tmp_path / "toy-v0", Provenance.make(command="t"))
    m = minari.MinariDataset(str(tmp_path / "toy-v0" / "data"))
    assert m.total_steps == 30 and m.total_episodes == 3
    ep = next(iter(m.iterate_episodes()))
    np.testing.assert_array_equal(ep.observations[:-1], ds.observations[:10])
    # and by id under the Minari root
    root = tmp_path / "root"
    (root / "oprl").mkdir(parents=True)
    shutil.copytree(tmp_path / "toy-v0", root / "oprl" / "toy-v0")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    same(ds, read_dataset("oprl/toy-v0"))
    # the data folder itself also works
    same(ds, read_dataset(tmp_path / "toy-v0" / "data"))


def test_d4rl_flat(tmp_path):
    ds = make_ds()
    p = tmp_path / "d4rl.h5"
    with h5py.File(p, "w") as f:
        f["observations"] = ds.observations
        f["actions"] = ds.actions
        f["rewards"] = ds.rewards
        f["terminals"] = ds.terminals
        f["timeouts"] = ds.timeouts
        f["infos/qpos"] = ds.infos["qpos"]
    back = read_dataset(p)
    assert back.source_format == "d4rl"
    assert back.episodes() == [(0, 10), (10, 20), (20, 30)]
    np.testing.assert_array_equal(back.observations, ds.observations)
    # next observation inside an episode is the next row
    np.testing.assert_array_equal(back.next_observations[:9], ds.observations[1:10])
    np.testing.assert_array_equal(back.infos["qpos"], ds.infos["qpos"])
    with h5py.File(p, "a") as f:
        f["next_observations"] = ds.next_observations
    same(ds, read_dataset(p))


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    ds = make_ds()
    prov = Provenance.make(command="t")

    class Boom(Exception):
        pass

    import oprl_cli.formats.dataset as dmod

    orig = dmod.write_attrs
    calls = {"n": 0}

    def failing(h5, attrs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise Boom()
        return orig(h5, attrs)

    dmod.write_attrs = failing
    try:
        with pytest.raises(Boom):
            write_dataset(ds, tmp_path / "x.h5", prov)
    finally:
        dmod.write_attrs = orig
    assert os.listdir(tmp_path) == []


def test_inputs_hashes_recorded(tmp_path):
    ds = make_ds()
    src = tmp_path / "a.h5"
    write_dataset(ds, src, Provenance.make(command="t"))
    write_dataset(ds, tmp_path / "b", Provenance.make(inputs=[src], command="t"))
    back = read_dataset(tmp_path / "b")
    assert back.provenance["inputs"] == {str(src): sha256_file(src)}


# ---- bad input: exit 2, one line on stderr naming the file ------------------------------------

def _bad(cli, path, needle):
    r = cli("info", str(path))
    assert r.code == 2, r
    lines = r.err.strip().splitlines()
    assert len(lines) == 1, r.err
    assert str(path) in lines[0] and needle in lines[0], lines[0]
    assert "Traceback" not in r.err
    assert r.out == ""


def test_missing_file(cli, tmp_path):
    _bad(cli, tmp_path / "nope.h5", "no such file")


def test_missing_minari_id(cli, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    _bad(cli, "oprl/absent-v0", "no Minari dataset")


def test_not_hdf5(cli, tmp_path):
    p = tmp_path / "x.h5"
    p.write_text("hello")
    _bad(cli, p, "not an HDF5 file")


def test_truncated(cli, tmp_path):
    p = tmp_path / "t.h5"
    write_dataset(make_ds(T=3000), p, Provenance.make(command="t"))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    r = cli("info", str(p))
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and str(p) in r.err


def test_wrong_kind(cli, tmp_path):
    p = tmp_path / "k.h5"
    with h5py.File(p, "w") as f:
        f.attrs["kind"] = "policy-of-another-tool"
    _bad(cli, p, "unknown oprl kind")


def test_missing_field(cli, tmp_path):
    p = tmp_path / "m.h5"
    write_dataset(make_ds(), p, Provenance.make(command="t"))
    with h5py.File(p, "a") as f:
        del f["rewards"]
    _bad(cli, p, "missing dataset 'rewards'")


def test_misshaped_field(cli, tmp_path):
    p = tmp_path / "s.h5"
    write_dataset(make_ds(), p, Provenance.make(command="t"))
    with h5py.File(p, "a") as f:
        del f["rewards"]
        f["rewards"] = np.zeros(7, np.float32)
    _bad(cli, p, "rewards")


def test_nan_rewards(cli, tmp_path):
    p = tmp_path / "n.h5"
    ds = make_ds()
    ds.rewards[3] = np.nan
    with h5py.File(p, "w") as f:  # D4RL style
        f["observations"] = ds.observations
        f["actions"] = ds.actions
        f["rewards"] = ds.rewards
        f["terminals"] = ds.terminals
        f["timeouts"] = ds.timeouts
    _bad(cli, p, "NaN")


def test_d4rl_missing_observations(cli, tmp_path):
    p = tmp_path / "o.h5"
    with h5py.File(p, "w") as f:
        f["rewards"] = np.zeros(3, np.float32)
    _bad(cli, p, "observations")


def test_damaged_minari_metadata(cli, tmp_path):
    write_dataset(make_ds(), tmp_path / "d", Provenance.make(command="t"))
    (tmp_path / "d" / "data" / "metadata.json").write_text("{not json")
    r = cli("info", str(tmp_path / "d"))
    assert r.code == 2 and "metadata.json" in r.err and len(r.err.strip().splitlines()) == 1


def test_verbose_shows_traceback(cli, tmp_path):
    r = cli("info", str(tmp_path / "nope.h5"), "--verbose")
    assert r.code == 2 and "Traceback" in r.err


def test_info_json_and_table(cli, tmp_path):
    p = tmp_path / "d"
    write_dataset(make_ds(), p, Provenance.make(seed=5, command="oprl collect toy"))
    r = cli("info", str(p), "--json")
    assert r.code == 0
    d = json.loads(r.out)
    assert d["kind"] == "dataset" and d["episodes"] == 3 and d["steps"] == 30
    assert d["provenance"]["command"] == "oprl collect toy" and d["provenance"]["seed"] == 5
    assert d["observation_space"]["shape"] == [3]
    r = cli("info", str(p))
    assert r.code == 0 and r.out.strip() == str(p)
    assert "episodes" in r.err and "oprl collect toy" in r.err


def test_info_reads_path_from_stdin(cli, tmp_path):
    p = tmp_path / "d.h5"
    write_dataset(make_ds(), p, Provenance.make(command="t"))
    r = cli("info", "--json", input=f"{p}\n")
    assert r.code == 0 and json.loads(r.out)["path"] == str(p)


def test_dataset_check_rejects_inconsistent_lengths():
    ds = make_ds()
    with pytest.raises(FormatError):
        Dataset(ds.observations, ds.actions[:-1], ds.rewards, ds.terminals, ds.timeouts,
                ds.next_observations)
