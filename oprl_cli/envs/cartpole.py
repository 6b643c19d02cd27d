"""CartPole without termination (the paper's open-ended CartPole) and its random dataset.

Physics are Gymnasium's CartPole-v1 (gravity 9.8, cart 1.0, pole 0.1, half-length 0.5, force
10, tau 0.02, explicit Euler) with the x and theta thresholds at infinity: an episode never
terminates, the pole may swing below the track and round and round, the cart may leave the
track. Episodes are cut at 200 steps by the TimeLimit of the registered env
``oprl/CartPoleFree-v0`` (entry point ``oprl_cli.envs.cartpole:CartPoleFreeEnv``, so
Minari's ``recover_environment`` can rebuild it from the spec alone).

:func:`cartpole_step` advances any number of states at once (numpy); the env uses the same
function on one state, and a test checks both against Gymnasium's own ``CartPoleEnv``.
The env's reward is a task reward (``task`` kwarg, a
:data:`~oprl_cli.envs.task_rewards.TASK_REWARDS` name, default ``cartpole-balance``) of the observation after the step, so evaluation can count
any behaviour.

The observation is the state ``(x, x_dot, theta, theta_dot)``. With ``angle="raw"`` (the
default, and ``oprl collect cartpole-free``) ``theta`` is the integrated angle, which grows by
2 pi with every revolution (in the random data it spans about +-24 rad); with
``angle="wrapped"`` (``oprl collect cartpole-free-wrapped``: the same trajectories) it is
wrapped to [-pi, pi), so a pole that has swung round is upright again in what a reward network
or a policy sees. The simulation itself always integrates the raw angle. The wrapped angle is
what the balance task needs: half of the random data's balanced steps come after a full
revolution, where a network fed the raw angle sees |theta| of 2 pi or more, and with it a
reward learnt from 30 preferences was found to ignore the angle and rank by time-in-episode
proxies (|x|, |theta_dot|), and its policy spun the pole (RESULTS.md).
"""

from __future__ import annotations

from typing import Callable

from gymnasium import spaces
import gymnasium as gym
import numpy as np

from oprl_cli.envs import register_oprl_envs
from oprl_cli.envs.task_rewards import get_task_reward
from oprl_cli.envs.tasks import (CARTPOLE_ANGLES, CARTPOLE_STEPS, CARTPOLE_TRAJECTORIES,
                                 cartpole_env_spec)
from oprl_cli.errors import OprlError
from oprl_cli.formats.dataset_type import Dataset

GRAVITY = 9.8
MASSCART = 1.0
MASSPOLE = 0.1
TOTAL_MASS = MASSPOLE + MASSCART
LENGTH = 0.5  # half the pole's length
POLEMASS_LENGTH = MASSPOLE * LENGTH
FORCE_MAG = 10.0
TAU = 0.02
RESET_BOUND = 0.05


def cartpole_step(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """Next states (N, 4) float64 from states (N, 4) and discrete actions (N,) in {0, 1}.

    The same operations, in the same order, as Gymnasium's ``CartPoleEnv.step`` (Euler).
    """
    x, x_dot, theta, theta_dot = state[:, 0], state[:, 1], state[:, 2], state[:, 3]
    force = np.where(np.asarray(action) == 1, FORCE_MAG, -FORCE_MAG)
    costheta = np.cos(theta)
    sintheta = np.sin(theta)
    temp = (force + POLEMASS_LENGTH * np.square(theta_dot) * sintheta) / TOTAL_MASS
    thetaacc = (GRAVITY * sintheta - costheta * temp) / (
        LENGTH * (4.0 / 3.0 - MASSPOLE * np.square(costheta) / TOTAL_MASS))
    xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
    out = np.empty(state.shape, np.float64)
    out[:, 0] = x + TAU * x_dot
    out[:, 1] = x_dot + TAU * xacc
    out[:, 2] = theta + TAU * theta_dot
    out[:, 3] = theta_dot + TAU * thetaacc
    return out


def observe(state: np.ndarray, angle: str = "raw") -> np.ndarray:
    """Observations (float32) of states (..., 4): theta wrapped to [-pi, pi) when ``angle`` is
    ``"wrapped"``, else the state itself."""
    o = np.array(state, dtype=np.float64)
    if angle == "wrapped":
        o[..., 2] = (o[..., 2] + np.pi) % (2 * np.pi) - np.pi
    return o.astype(np.float32)


class CartPoleFreeEnv(gym.Env):
    """CartPole that never terminates; reward = the chosen task reward after each step."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, task: str = "cartpole-balance", render_mode: str | None = None,
                 angle: str = "raw"):
        if angle not in CARTPOLE_ANGLES:
            raise OprlError(f"CartPoleFree angle must be one of {', '.join(CARTPOLE_ANGLES)}, "
                            f"not {angle!r}")
        self.angle = str(angle)
        self.task = str(task)
        self._reward = get_task_reward(self.task)
        self.action_space = spaces.Discrete(2)
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise OprlError(f"CartPoleFree renders only rgb_array, not {render_mode!r}")
        self.render_mode = render_mode
        self.state: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(low=-RESET_BOUND, high=RESET_BOUND, size=(4,))
        return observe(self.state, self.angle), {}

    def step(self, action):
        if self.state is None:
            raise RuntimeError("call reset() before step()")
        a = int(action)
        if a not in (0, 1):
            raise ValueError(f"action must be 0 or 1, got {action!r}")
        obs = observe(self.state, self.angle)
        self.state = cartpole_step(self.state[None, :], np.array([a]))[0]
        nxt = observe(self.state, self.angle)
        r = float(self._reward(obs[None], np.array([a]), nxt[None])[0])
        return nxt, r, False, False, {}

    def render(self):
        if self.render_mode != "rgb_array" or self.state is None:
            return None
        return render_frame(self.state)


def render_frame(state, size: tuple[int, int] = (300, 200)) -> np.ndarray:
    """An RGB frame (H, W, 3) uint8 of one state, drawn with Pillow (no pygame needed).

    The view follows Gymnasium's (track 4.8 wide); a cart off the track is drawn at the edge
    with an arrow.
    """
    from PIL import Image, ImageDraw

    W, H = size
    img = Image.new("RGB", (W, H), (255, 255, 255))
    dr = ImageDraw.Draw(img)
    world = 2 * 2.4
    scale = W / world
    track_y = int(H * 0.7)
    dr.line([(0, track_y), (W, track_y)], fill=(0, 0, 0), width=1)
    x, theta = float(state[0]), float(state[2])
    cx = x * scale + W / 2.0
    off = cx < 0 or cx > W
    cx = min(max(cx, 10), W - 10)
    cw, ch = 0.2 * W / 2.4 * 0.5, 0.12 * W / 2.4 * 0.5
    dr.rectangle([cx - cw, track_y - ch, cx + cw, track_y + ch], fill=(0, 0, 0))
    pole = 2 * LENGTH * scale
    tip = (cx + pole * np.sin(theta), track_y - pole * np.cos(theta))
    dr.line([(cx, track_y), tip], fill=(202, 152, 101), width=max(2, int(0.04 * scale)))
    dr.ellipse([cx - 3, track_y - 3, cx + 3, track_y + 3], fill=(129, 132, 203))
    if off:
        s = 1 if x > 0 else -1
        ax = W - 4 if s > 0 else 4
        dr.polygon([(ax, track_y - 12), (ax, track_y - 24), (ax + 6 * s, track_y - 18)],
                   fill=(200, 0, 0))
    return np.asarray(img)


def collect_cartpole(steps: int | None = None, seed: int = 0,
                     progress: Callable[[int, int], None] | None = None, angle: str = "raw"):
    """Random trajectories of exactly 200 steps (``steps`` in all, a multiple of 200); the
    observations' theta raw or wrapped (``angle``, see the module doc; the same trajectories
    either way). ``infos["state"]`` keeps the raw state."""
    T = CARTPOLE_STEPS
    steps = CARTPOLE_TRAJECTORIES * T if steps is None else int(steps)
    if steps <= 0 or steps % T:
        raise OprlError(f"--steps for cartpole-free must be a positive multiple of {T} (every "
                        f"trajectory has exactly {T} steps), got {steps}")
    N = steps // T
    rng = np.random.default_rng(seed)
    s = rng.uniform(-RESET_BOUND, RESET_BOUND, size=(N, 4))
    acts = rng.integers(0, 2, size=(N, T)).astype(np.int64)
    states = np.empty((N, T + 1, 4), np.float64)
    states[:, 0] = s
    for t in range(T):
        states[:, t + 1] = cartpole_step(states[:, t], acts[:, t])
        if progress is not None and (t + 1) % 20 == 0:
            progress((t + 1) * N, steps)
    obs = observe(states[:, :-1].reshape(-1, 4), angle)
    nxt = observe(states[:, 1:].reshape(-1, 4), angle)
    actions = acts.reshape(-1)
    timeouts = np.zeros((N, T), bool)
    timeouts[:, -1] = True
    meta = cartpole_meta(angle)
    meta["collection"] = {"steps": steps, "trajectories": N, "seed": int(seed),
                          "policy": "uniform random"}
    rewards = get_task_reward("cartpole-balance")(obs, actions, nxt, meta)
    infos = {"state": states[:, :-1].reshape(-1, 4).copy()}
    return Dataset(obs, actions, rewards, np.zeros(steps, bool), timeouts.reshape(-1), nxt,
                   infos, meta)


def cartpole_meta(angle: str = "raw") -> dict:
    inf = float("inf")
    spec = cartpole_env_spec("cartpole-balance", angle)
    name = "cartpole-free" if angle == "raw" else "cartpole-free-wrapped"
    theta = "theta" if angle == "raw" else "theta (wrapped to [-pi, pi))"
    return {
        "name": name,
        "task": name,
        "gt_reward": "cartpole-balance",
        "reward": {"source": "ground-truth", "name": "cartpole-balance",
                   "description": "1 when balanced (|theta| <= 24 deg wrapped) and in view"},
        "env_spec": spec,
        "eval_env_spec": spec,
        "eval_episode_steps": CARTPOLE_STEPS,
        "ref_min_score": None,
        "ref_max_score": None,
        "task_rewards": ["cartpole-balance", "cartpole-alive", "cartpole-windmill-cw",
                         "cartpole-windmill-ccw"],
        "observation_space": {"type": "box", "shape": [4], "low": [-inf] * 4, "high": [inf] * 4,
                              "names": ["x", "x_dot", theta, "theta_dot"]},
        "action_space": {"type": "discrete", "n": 2},
        "algorithm_name": "uniform-random",
        "description": (f"{name}: uniform random trajectories of exactly "
                        f"{CARTPOLE_STEPS} steps of CartPole without termination (the pole may "
                        "fall below the track, the cart may leave it); rewards: "
                        "cartpole-balance"),
    }


def _register() -> None:
    register_oprl_envs()


_register()
