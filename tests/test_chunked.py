"""Datasets larger than memory: pool and relabel read in chunks and never load a dataset whole.

Every format is read through :class:`DatasetReader` in small chunks (so chunks cross episode
ends) and compared with the whole read; `oprl pool` and `oprl relabel` run with
``read_dataset`` made to fail, so they cannot have loaded the dataset whole, and give what the
in-memory path gives.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

import oprl_cli.formats.dataset as fd
from oprl_cli.formats.common import Provenance
from oprl_cli.formats.dataset import open_dataset, read_dataset, write_dataset, write_hdf5_chunks
from oprl_cli.formats.dataset_type import FIELDS
from oprl_cli.relabelling import relabel
from rl_fixtures import chain, pendulum


def _d4rl(ds, path, next_obs: bool):
    with h5py.File(path, "w") as f:
        f["observations"] = ds.observations
        f["actions"] = ds.actions
        f["rewards"] = ds.rewards[:, None]  # some D4RL files store (T, 1)
        f["terminals"] = ds.terminals.astype(np.float32)  # and floats
        f["timeouts"] = ds.timeouts
        f["infos/step"] = ds.infos["step"]
        if next_obs:
            f["next_observations"] = ds.next_observations
    return path


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    d = tmp_path_factory.mktemp("chunked")
    ds = pendulum(episodes=4, steps=13)
    ds.terminals[12] = True  # one episode ends in a terminal state
    ds.timeouts[12] = False
    ds.meta["gt_reward"] = None
    disc = chain(episodes=5, length=9)
    prov = Provenance.make(seed=0)
    return {
        "hdf5": write_dataset(ds, d / "p.h5", prov),
        "minari": write_dataset(ds, d / "p-minari", prov),
        "d4rl": _d4rl(ds, d / "p-d4rl.h5", next_obs=False),
        "d4rl-next": _d4rl(ds, d / "p-d4rl-next.h5", next_obs=True),
        "discrete-hdf5": write_dataset(disc, d / "c.h5", prov),
        "discrete-minari": write_dataset(disc, d / "c-minari", prov),
    }


@pytest.mark.parametrize("name", ["hdf5", "minari", "d4rl", "d4rl-next", "discrete-hdf5",
                                  "discrete-minari"])
def test_reader_chunks_equal_the_whole_read(sources, name):
    ds = read_dataset(sources[name])
    with open_dataset(sources[name]) as rd:
        assert rd.source_format == ds.source_format
        assert (len(rd), rd.obs_dim, rd.act_dim, rd.discrete) == \
            (len(ds), ds.obs_dim, ds.act_dim, ds.discrete)
        np.testing.assert_array_equal(rd.episode_starts, ds.episode_starts)
        assert sorted(rd.infos_keys) == sorted(ds.infos)
        assert rd.meta == ds.meta
        fields = FIELDS + tuple(f"infos/{k}" for k in rd.infos_keys)
        for chunk in (1, 5, 7, len(ds) + 3):
            parts = [b for _, _, b in rd.chunks(fields, chunk)]
            for f in fields:
                want = ds.infos[f[6:]] if f.startswith("infos/") else getattr(ds, f)
                got = np.concatenate([p[f] for p in parts])
                assert got.dtype == want.dtype and got.shape == want.shape, (f, chunk)
                np.testing.assert_array_equal(got, want, err_msg=f"{f} chunk {chunk}")
        # an arbitrary window, and the same call on the in-memory dataset; an empty one
        for f, v in rd.read(11, 30).items():
            np.testing.assert_array_equal(v, ds.read(11, 30)[f], err_msg=f)
        for f, v in rd.read(len(ds), len(ds)).items():
            assert v.shape[0] == 0 and v.shape[1:] == getattr(ds, f).shape[1:], f


def test_reader_rejects_nan_and_other_kinds(tmp_path, sources):
    ds = pendulum(episodes=2, steps=5)
    p = _d4rl(ds, tmp_path / "nan.h5", next_obs=False)
    with h5py.File(p, "a") as f:
        f["observations"][7] = np.nan
    with open_dataset(p) as rd:
        rd.read(0, 5)  # clean rows read fine
        with pytest.raises(fd.FormatError, match="NaN or infinite"):
            rd.read(5, 10)
    from oprl_cli.formats.labels import Labels, write_labels

    lab = tmp_path / "l.h5"
    write_labels(Labels.empty("x", "0" * 64), lab, Provenance.make(seed=0))
    with pytest.raises(fd.FormatError, match="not a dataset"):
        open_dataset(lab)


def _refuse(*a, **k):
    raise AssertionError("a whole dataset was loaded (read_dataset or a Dataset was built)")


#: modules that bind ``read_dataset`` at import: imported before the patch (a module first
#: imported inside it would keep the refusal for the rest of the session) and patched too
_BINDERS = ("oprl_cli.api", "oprl_cli.inspect", "oprl_cli.cli.labels", "oprl_cli.reward.pool",
            "oprl_cli.rl.degradation")


def _forbid_whole_datasets(m):
    """Make loading a dataset whole fail, however it is reached: ``read_dataset`` and building
    any in-memory :class:`Dataset` raise. What runs must stream."""
    import importlib

    for name in _BINDERS:
        mod = importlib.import_module(name)
        if hasattr(mod, "read_dataset"):
            m.setattr(mod, "read_dataset", _refuse)
    m.setattr(fd, "read_dataset", _refuse)
    m.setattr(fd.Dataset, "__post_init__", _refuse)
    m.setattr(fd, "CHUNK_ROWS", 8)  # many chunks even on a tiny dataset


@pytest.fixture
def no_whole_reads(monkeypatch):
    _forbid_whole_datasets(monkeypatch)


@pytest.mark.parametrize("name,reward", [("hdf5", "random"), ("minari", "random"),
                                         ("d4rl", "random"), ("discrete-minari", "zero"),
                                         ("hdf5", "gt"), ("minari", "avg")])
def test_relabel_streams_and_equals_the_in_memory_relabel(cli, tmp_path, sources, name, reward,
                                                          monkeypatch):
    src = sources[name]
    want = relabel(read_dataset(src), reward, normalize="standard", seed=3)
    monkeypatch.setattr("oprl_cli.relabelling.CHUNK", 6)
    out = tmp_path / ("out.h5" if "d4rl" in name else "out")
    with pytest.MonkeyPatch.context() as m:
        _forbid_whole_datasets(m)
        r = cli("relabel", str(src), "--reward", reward, "--normalize", "standard", "--seed",
                "3", "-o", str(out), "--json")
    assert r.code == 0, r.err
    got = read_dataset(out)
    assert got.source_format == ("minari" if "minari" in name else "hdf5")
    np.testing.assert_allclose(got.rewards, want.rewards, rtol=1e-5, atol=1e-6)
    for f in ("observations", "next_observations", "actions", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(got, f), getattr(want, f), err_msg=f)
    assert got.meta["reward"]["source"] == reward
    assert got.meta["reward"]["normalize"] == "standard"
    assert json.loads(r.out)["steps"] == len(want)
    assert list(got.provenance["inputs"].values()) == [fd.dataset_sha256(src)]


def test_pool_reads_only_the_episode_index(cli, tmp_path, sources, no_whole_reads):
    out = tmp_path / "p.pool.h5"
    r = cli("pool", str(sources["minari"]), "--length", "4", "--snippets", "6", "--pairs", "5",
            "--heldout", "2", "-o", str(out))
    assert r.code == 0, r.err
    from oprl_cli.formats.pool import read_pool

    pool = read_pool(out)
    assert pool.dataset_steps == 52 and pool.num_pairs == 5


def test_write_hdf5_chunks_round_trips_and_checks_episodes(tmp_path):
    ds = pendulum(episodes=3, steps=10)
    prov = Provenance.make(seed=0)

    def chunks(n=4):
        for i in range(0, len(ds), n):
            b = ds.read(i, i + n, FIELDS + ("infos/step",))
            yield b

    p = write_hdf5_chunks(tmp_path / "s.h5", chunks(), steps=len(ds), obs_dim=ds.obs_dim,
                          actions=((1,), np.float32), episode_starts=ds.episode_starts,
                          meta=ds.meta, prov=prov, infos={"step": ((), np.int64)})
    back = read_dataset(p)
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(back, f), getattr(ds, f), err_msg=f)
    np.testing.assert_array_equal(back.infos["step"], ds.infos["step"])
    with pytest.raises(ValueError, match="episode_starts"):
        write_hdf5_chunks(tmp_path / "bad.h5", chunks(), steps=len(ds), obs_dim=ds.obs_dim,
                          actions=((1,), np.float32), episode_starts=np.array([0, 5]),
                          meta=ds.meta, prov=prov, infos={"step": ((), np.int64)})
    assert not (tmp_path / "bad.h5").exists()  # nothing partial left behind
