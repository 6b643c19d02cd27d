"""Named preference tasks: their rewards, behaviour metrics, and `oprl eval --task` reporting them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from oprl_cli.envs import behaviours as b
from oprl_cli.envs.task_rewards import get_task_reward, task_reward_names
from oprl_cli.formats.eval_report import read_eval_report


def _ellipse(turns: float, n: int = 401, sign: float = 1.0) -> np.ndarray:
    t = np.linspace(0.0, sign * 2 * math.pi * turns, n)
    dt = t[1] - t[0]
    x, y = 1.5 * np.cos(t), 1.0 * np.sin(t)
    return np.stack([x, y, np.gradient(x, dt) * abs(dt) / dt, np.gradient(y, dt) * abs(dt) / dt], 1)


def test_every_named_task_is_registered_with_a_metric():
    names = set(task_reward_names())
    want = {"medium-constrained", "orbit-ccw", "orbit-cw", "stay-top", "z-shape", "digit-2",
            "maze-dense", "maze-sparse", "cartpole-balance", "cartpole-alive",
            "cartpole-windmill-cw", "cartpole-windmill-ccw"}
    assert want <= names
    for n in want:
        assert get_task_reward(n).metric is not None, n


def test_orbit_revolutions_and_rewards_have_the_right_sign():
    ccw, cw = _ellipse(2.0), _ellipse(1.5, sign=-1.0)
    m = b.orbit_metrics(ccw, {})
    assert m["revolutions"] == pytest.approx(2.0, abs=1e-6)
    assert 0 < m["revolutions_last100"] < 1
    assert b.orbit_metrics(cw, {})["revolutions"] == pytest.approx(-1.5, abs=1e-6)
    assert b.orbit_ccw(ccw, None, ccw, {}).mean() > 0.5
    assert b.orbit_cw(ccw, None, ccw, {}).mean() < -0.5
    # standing still, or circling on the spot near the centre, earns nothing
    still = np.zeros((50, 4))
    assert b.orbit_ccw(still, None, still, {}).sum() == 0
    tiny = _ellipse(3.0) * np.array([0.2, 0.2, 0.2, 0.2])
    assert b.orbit_ccw(tiny, None, tiny, {}).sum() == 0
    assert b.orbit_metrics(tiny, {})["revolutions"] == pytest.approx(3.0, abs=1e-6)


def test_constrained_reward_and_region_share():
    meta = {"goal": [2.5, -2.5]}
    inside = np.array([[0.0, 0.5, 0, 0], [-0.5, 0.2, 0, 0]])
    outside = np.array([[0.0, -0.5, 0, 0], [-1.5, 0.5, 0, 0]])
    r_in = b.medium_constrained(inside, None, inside, meta)
    r_out = b.medium_constrained(outside, None, outside, meta)
    assert (r_in < 0).all() and (r_out > 0).all()
    traj = np.concatenate([inside, outside, [[2.5, -2.4, 0, 0]]])
    m = b.constrained_metrics(traj, meta)
    assert m["region_share"] == pytest.approx(2 / 5)
    assert m["final_distance"] == pytest.approx(0.1)
    assert b.constrained_metrics(outside, meta)["region_share"] == 0.0


@pytest.mark.parametrize("name", ["z-shape", "digit-2", "stay-top"])
def test_shape_coverage_and_share(name):
    pts = b.path_points(b.SHAPE_PATHS[name])
    on = np.concatenate([pts, np.zeros_like(pts)], 1)
    m = b.shape_metrics(name)(on, {})
    assert m["near_share"] == 1.0 and m["coverage"] == 1.0
    half = on[: len(on) // 2]
    m2 = b.shape_metrics(name)(half, {})
    assert 0.3 < m2["coverage"] < 0.7
    far = on + np.array([0.0, -5.0, 0.0, 0.0])
    assert b.shape_metrics(name)(far, {})["near_share"] == 0.0
    fn = get_task_reward(name).fn
    # on the path beats off it; moving along the path beats moving against it
    assert fn(on, None, on, {}).mean() > fn(far, None, far, {}).mean()
    if name != "stay-top":
        t = np.diff(pts, axis=0)
        fwd = np.concatenate([pts[:-1], t * 10], 1)
        back = np.concatenate([pts[:-1], -t * 10], 1)
        assert fn(fwd, None, fwd, {}).mean() > fn(back, None, back, {}).mean()


def test_cartpole_steps_metric_counts_the_indicator_after_each_step():
    s = np.zeros((201, 4))
    s[1::2, 3] = 1.0  # turning clockwise at every other step
    m = get_task_reward("cartpole-windmill-cw").metric(s, {})
    assert m["steps"] == 100.0


def test_eval_reports_the_orbit_metric_and_its_sign(cli, tmp_path):
    ds = tmp_path / "open.h5"
    r = cli("collect", "maze2d-open", "--steps", "1500", "--seed", "0", "-o", ds)
    assert r.code == 0, r.err
    out = {}
    for task in ("orbit-ccw", "orbit-cw"):
        r = cli("eval", ds, "--uniform-random", "--task", task, "--episodes", "3",
                "--max-steps", "120", "--json", "-o", tmp_path / f"{task}.h5")
        assert r.code == 0, r.err
        out[task] = json.loads(r.out)["summary"]
        rep = read_eval_report(tmp_path / f"{task}.h5")
        assert rep.summary["behaviour"]["revolutions"]["units"] == \
            out[task]["behaviour"]["revolutions"]["units"]
    # the same episodes (same seeds): the same revolutions, opposite task returns
    assert out["orbit-ccw"]["behaviour"]["revolutions"]["units"] == pytest.approx(
        out["orbit-cw"]["behaviour"]["revolutions"]["units"])
    assert out["orbit-ccw"]["return"]["units"] == pytest.approx(
        [-x for x in out["orbit-cw"]["return"]["units"]])
    assert "revolutions_last100" in out["orbit-ccw"]["behaviour"]


def test_eval_max_steps_beyond_the_envs_time_limit_runs_the_whole_episode(cli, tmp_path):
    """maze2d-open's eval env is registered with 150 steps; --max-steps 300 must not stop at
    150 (the orbit must-show is measured over 300 steps)."""
    ds = tmp_path / "open.h5"
    assert cli("collect", "maze2d-open", "--steps", "1500", "--seed", "0", "-o", ds).code == 0
    for n in (300, 100):
        r = cli("eval", ds, "--uniform-random", "--task", "orbit-ccw", "--episodes", "2",
                "--max-steps", str(n), "-o", tmp_path / f"e{n}.h5")
        assert r.code == 0, r.err
        rep = read_eval_report(tmp_path / f"e{n}.h5")
        assert rep.episode_steps == n and (rep.lengths == n).all(), rep.lengths


def test_eval_cartpole_steps_equal_the_indicator_return(cli, tmp_path):
    ds = tmp_path / "cp.h5"
    r = cli("collect", "cartpole-free", "--steps", "2000", "--seed", "0", "-o", ds)
    assert r.code == 0, r.err
    r = cli("eval", ds, "--uniform-random", "--task", "cartpole-windmill-ccw", "--episodes", "4",
            "--json", "-o", tmp_path / "ev.h5")
    assert r.code == 0, r.err
    s = json.loads(r.out)["summary"]
    assert s["behaviour"]["steps"]["units"] == pytest.approx(s["return"]["units"])
    assert 0 < s["behaviour"]["steps"]["mean"] < 200
