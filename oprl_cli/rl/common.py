"""Pieces shared by oprl's offline RL algorithms.

* :class:`Spaces` and :class:`Normalization` -- sizes, bounds and the affine maps every algorithm
  uses: observations are standardised with the dataset's mean and standard deviation; continuous
  actions are mapped to ``[-1, 1]`` with the action space's bounds (or the data's range where a
  bound is infinite or unknown). Networks only ever see normalised values; the exported policy
  carries the maps and returns actions in the environment's units.
* :class:`ReplayBuffer` -- the whole dataset as preloaded tensors; batches are drawn by index
  with torch's global generator (seeded by the driver, saved in checkpoints).
* :func:`mlp`, :class:`EnsembleMLP` -- plain MLPs and a fused ensemble (one batched matmul per
  layer for all members: the twin critics of IQL and CQL).
* :func:`mixed_precision` -- inside it, those networks run their hidden layers in bfloat16
  (the ``precision`` option of BC, IQL and CQL); weights, outputs and losses stay float32.
* :func:`tune_allocator` -- keeps glibc from returning large freed blocks to the kernel after
  every step (CQL's big critic batches otherwise page-fault on every allocation).
* :class:`Actor` -- the policy network every algorithm trains and the `policy` file stores.
* :func:`td_lambda_returns` -- TD(lambda) returns of every transition, vectorised over the whole
  dataset with an associative scan (no Python loop over time steps).
* :class:`Algorithm` -- the small interface the training driver relies on.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import math
import os
import platform
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from oprl_cli.errors import OprlError

LOG_2PI = math.log(2 * math.pi)


def set_threads(n: int | None = None) -> int:
    """Set torch's intra-op threads: ``n``, or min(cores, 4) when ``n`` is None or <= 0.

    (The training driver picks per algorithm, see :func:`oprl_cli.rl.train.default_threads`.)
    Returns the number set.
    """
    if n is None or n <= 0:
        n = max(1, min(os.cpu_count() or 1, 4))
    torch.set_num_threads(int(n))
    return int(n)


_ALLOCATOR_TUNED = False


def tune_allocator() -> bool:
    """Let glibc's malloc keep freed memory for reuse instead of handing it back to the kernel.

    By default blocks above a (dynamic) threshold are mmap-ed and unmapped again on free, and
    free memory at the top of the heap is trimmed; a training step that allocates and frees
    tens of MB of activations then pays for page faults on fresh zeroed pages every step
    (measured: CQL at batch 256, about 12,000 minor faults per step). Raising the mmap threshold
    to 32 MB and the trim threshold to 512 MB removes them; the process keeps its peak heap.
    Process-wide, idempotent; a no-op (False) off glibc.
    """
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED:
        return True
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        m_trim_threshold, m_mmap_threshold = -1, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20) == 1
        ok = libc.mallopt(m_trim_threshold, 512 << 20) == 1 and ok
    except (OSError, AttributeError):
        return False
    _ALLOCATOR_TUNED = ok
    return ok


def config_from_dict(cls, d: dict | None):
    """Build a config dataclass from a (JSON) dict; unknown keys are an error, tuples restored."""
    d = dict(d or {})
    names = {f.name: f for f in fields(cls)}
    bad = sorted(set(d) - set(names))
    if bad:
        raise OprlError(f"unknown {cls.__name__} option(s): {', '.join(bad)}; known: "
                        f"{', '.join(sorted(names))}")
    out = {}
    for k, v in d.items():
        default = names[k].default
        if isinstance(default, tuple) and isinstance(v, (list, tuple)):
            v = tuple(int(x) for x in v)
        elif isinstance(default, bool):
            v = bool(v)
        elif isinstance(default, int) and not isinstance(default, bool) and v is not None:
            v = int(v)
        elif isinstance(default, float) and v is not None:
            v = float(v)
        out[k] = v
    return cls(**out)


def config_to_dict(cfg) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}


# ---- spaces and normalisation ----------------------------------------------------------------

def _bounds(space: dict | None, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Finite-or-inf (low, high) arrays of a box-space description from dataset metadata."""
    low = np.full(size, -np.inf)
    high = np.full(size, np.inf)
    if not space or str(space.get("type", "")).lower() != "box":
        return low, high
    for name, arr in (("low", low), ("high", high)):
        v = space.get(name)
        if v is None:
            continue
        flat = np.ravel(np.asarray(v, dtype=object))
        if flat.size == 1:
            flat = np.repeat(flat, size)
        if flat.size != size:
            continue
        arr[:] = [(np.nan if x is None else float(x)) for x in flat]
    low[np.isnan(low)] = -np.inf
    high[np.isnan(high)] = np.inf
    return low, high


@dataclass
class Spaces:
    """Observation and action sizes of a dataset (and so of every network trained on it)."""

    obs_dim: int
    act_dim: int  # vector size, or the number of choices when discrete
    discrete: bool
    low: list[float] | None = None  # finite action bounds (continuous); None where unknown
    high: list[float] | None = None

    @classmethod
    def from_dataset(cls, ds) -> "Spaces":
        if ds.discrete:
            return cls(ds.obs_dim, ds.act_dim, True)
        low, high = _bounds(ds.meta.get("action_space"), ds.act_dim)
        return cls(ds.obs_dim, ds.act_dim, False,
                   [float(x) for x in low], [float(x) for x in high])

    def to_json(self) -> dict:
        d = asdict(self)
        for k in ("low", "high"):
            if d[k] is not None:
                d[k] = [None if not math.isfinite(x) else x for x in d[k]]
        return d

    @classmethod
    def from_json(cls, d: dict) -> "Spaces":
        d = dict(d)
        for k, fill in (("low", -math.inf), ("high", math.inf)):
            if d.get(k) is not None:
                d[k] = [fill if x is None else float(x) for x in d[k]]
        return cls(**d)


@dataclass
class Normalization:
    """Affine maps between environment units and what networks see."""

    obs_shift: np.ndarray  # (obs_dim,) subtract, then divide by obs_scale
    obs_scale: np.ndarray
    act_shift: np.ndarray  # (act_dim,) env action = act_shift + act_scale * normalised
    #                        ((0,) for discrete actions)
    act_scale: np.ndarray

    @classmethod
    def from_dataset(cls, ds, spaces: Spaces, normalize_obs: bool = True) -> "Normalization":
        obs = ds.observations
        if normalize_obs and len(obs):
            mean = obs.mean(axis=0, dtype=np.float64)
            std = obs.std(axis=0, dtype=np.float64)
            std = np.where(std < 1e-6, 1.0, std)
        else:
            mean = np.zeros(spaces.obs_dim)
            std = np.ones(spaces.obs_dim)
        if spaces.discrete:
            a_shift = np.zeros(0)
            a_scale = np.zeros(0)
        else:
            low = np.asarray(spaces.low, np.float64)
            high = np.asarray(spaces.high, np.float64)
            acts = ds.actions
            dmin = acts.min(axis=0).astype(np.float64) if len(acts) else -np.ones(spaces.act_dim)
            dmax = acts.max(axis=0).astype(np.float64) if len(acts) else np.ones(spaces.act_dim)
            low = np.where(np.isfinite(low), low, dmin)
            high = np.where(np.isfinite(high), high, dmax)
            a_shift = 0.5 * (high + low)
            a_scale = 0.5 * (high - low)
            a_scale = np.where(a_scale < 1e-6, 1.0, a_scale)
        return cls(mean.astype(np.float32), std.astype(np.float32),
                   a_shift.astype(np.float32), a_scale.astype(np.float32))


# ---- replay ----------------------------------------------------------------------------------

@dataclass
class Batch:
    """A minibatch of transitions; continuous actions normalised to [-1, 1]."""

    obs: torch.Tensor  # (B, obs_dim) normalised
    act: torch.Tensor  # (B, act_dim) float, or (B,) int64 when discrete
    rew: torch.Tensor  # (B,)
    next_obs: torch.Tensor  # (B, obs_dim) normalised
    done: torch.Tensor  # (B,) 1.0 at terminal transitions (no bootstrap), else 0.0
    target: torch.Tensor | None = None  # AWR: TD(lambda) return of the transition
    weight: torch.Tensor | None = None  # AWR: clipped exp(advantage / temperature)


def recent_start(ds, window: int) -> int:
    """First row of the most recent ``window`` transitions, moved forward to an episode start so
    that only whole episodes are kept (unless the last episode alone is longer). 0 = all."""
    T = len(ds)
    if window is None or window <= 0 or window >= T:
        return 0
    lo = T - int(window)
    starts = ds.episode_starts
    later = starts[starts >= lo]
    return int(later[0]) if len(later) else lo


class ReplayBuffer:
    """The dataset (or its most recent ``window`` transitions) as preloaded, normalised tensors;
    batches are gathered by index."""

    def __init__(self, ds, norm: Normalization, spaces: Spaces, window: int = 0):
        T = len(ds)
        if T == 0:
            raise OprlError(f"{ds.source or 'dataset'}: holds no transitions; nothing to train on")
        self.start = recent_start(ds, window)
        rows = slice(self.start, T)
        T -= self.start
        shift = norm.obs_shift
        scale = norm.obs_scale
        self.obs = torch.from_numpy(((ds.observations[rows] - shift) / scale).astype(np.float32))
        self.next_obs = torch.from_numpy(((ds.next_observations[rows] - shift) / scale)
                                         .astype(np.float32))
        if spaces.discrete:
            a = ds.actions[rows].astype(np.int64)
            if a.min() < 0 or a.max() >= spaces.act_dim:
                raise OprlError(f"{ds.source or 'dataset'}: discrete actions outside "
                                f"0..{spaces.act_dim - 1}")
            self.act = torch.from_numpy(a)
        else:
            a = (ds.actions[rows].astype(np.float32) - norm.act_shift) / norm.act_scale
            self.act = torch.from_numpy(np.clip(a, -1.0, 1.0).astype(np.float32))
        self.rew = torch.from_numpy(ds.rewards[rows].astype(np.float32))
        self.done = torch.from_numpy(ds.terminals[rows].astype(np.float32))
        ends = np.zeros(T, bool)
        e = ds.episode_ends - 1 - self.start
        ends[e[e >= 0]] = True
        self.ends = torch.from_numpy(ends)  # last transition of each episode
        # within an episode next_obs[t] == obs[t+1]: lets AWR evaluate V once per state
        nonend = np.flatnonzero(~ends[:-1]) + self.start
        self.next_is_shift = bool(np.array_equal(ds.next_observations[nonend],
                                                 ds.observations[nonend + 1]))
        self.size = T

    def __len__(self) -> int:
        return self.size

    def batch(self, idx: torch.Tensor, **extra) -> Batch:
        return Batch(self.obs.index_select(0, idx), self.act.index_select(0, idx),
                     self.rew.index_select(0, idx), self.next_obs.index_select(0, idx),
                     self.done.index_select(0, idx), **extra)

    def sample_indices(self, batch_size: int) -> torch.Tensor:
        return torch.randint(0, self.size, (batch_size,))

    def sample(self, batch_size: int) -> Batch:
        return self.batch(self.sample_indices(batch_size))


# ---- networks --------------------------------------------------------------------------------

PRECISIONS = {"float32": None, "bfloat16": torch.bfloat16}


class _Compute:
    dtype: torch.dtype | None = None  # hidden-layer dtype inside mixed_precision(); None: float32


def check_precision(precision: str) -> str:
    """Validate a ``precision`` config value ("float32" or "bfloat16")."""
    if precision not in PRECISIONS:
        raise OprlError(f"unknown precision '{precision}'; choose one of "
                        f"{', '.join(PRECISIONS)}")
    return precision


@contextlib.contextmanager
def mixed_precision(precision: str):
    """Inside, :class:`MLP` and :class:`EnsembleMLP` run their hidden layers in ``precision``.

    "bfloat16": inputs, weights and biases of the hidden layers are cast to bfloat16 for each
    matmul (oneDNN's AMX / AVX512-BF16 kernels: about 3x float32 at 256x256, more on big
    batches; slow on CPUs without them); the output layer's values, the parameters, their
    gradients, the optimizer and every loss stay float32 (an ensemble's output layer
    back-propagates with bfloat16 products, see :class:`_Float32Output`). "float32": no change.
    """
    prev = _Compute.dtype
    _Compute.dtype = PRECISIONS[check_precision(precision)]
    try:
        yield
    finally:
        _Compute.dtype = prev


class MLP(nn.Sequential):
    """A ReLU MLP (a ``Sequential`` of Linear and ReLU layers), bfloat16-capable."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dt = _Compute.dtype
        if dt is None or len(self) == 1:
            for m in self:
                x = m(x)
            return x
        x = x.to(dt)
        last = len(self) - 1
        for i, m in enumerate(self):
            if i == last:
                return m(x.float())  # float32 output layer: full-precision values
            if isinstance(m, nn.Linear):
                x = F.linear(x, m.weight.to(dt), m.bias.to(dt))
            else:
                x = m(x)
        return x


def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int,
        out_init_scale: float | None = None) -> MLP:
    """ReLU MLP; ``out_init_scale`` draws the last layer's weights from U(-s, s), bias 0."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU(inplace=True)]  # in place: on a fresh matmul output
        d = h
    last = nn.Linear(d, out_dim)
    if out_init_scale is not None:
        nn.init.uniform_(last.weight, -out_init_scale, out_init_scale)
        nn.init.zeros_(last.bias)
    layers.append(last)
    return MLP(*layers)


class EnsembleLinear(nn.Module):
    """``members`` independent linear layers evaluated in one batched matmul."""

    def __init__(self, members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(members, in_features, out_features))
        self.bias = nn.Parameter(torch.empty(members, 1, out_features))
        bound = 1.0 / math.sqrt(in_features)  # nn.Linear's default initialisation
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor, dtype: torch.dtype | None = None) -> torch.Tensor:
        """``dtype``: compute in it (x must have it already; weights are cast)."""
        w, b = self.weight, self.bias
        if dtype is not None:
            w, b = w.to(dtype), b.to(dtype)
        if x.dim() == 2:  # the same input for every member (a stride-0 batch: no copy)
            x = x.expand(w.shape[0], *x.shape)
        return torch.baddbmm(b, x, w)


class _Float32Output(torch.autograd.Function):
    """``b + h @ w`` for bfloat16 ``h`` (E, B, in) and float32 ``w`` (E, in, out), ``b``:
    the output layer under :func:`mixed_precision`. The forward pass is float32 (full-precision
    values); the backward pass computes the gradients of ``h`` and ``w`` with bfloat16 products
    like every hidden layer -- avoiding float32 batched matmuls with a size-1 dimension, which
    took about 40% of a CQL critic chunk's forward and backward time (profiled, 2 x 2046 rows)."""

    @staticmethod
    def forward(ctx, h, w, b):
        ctx.save_for_backward(h, w)
        return torch.baddbmm(b, h.float(), w)

    @staticmethod
    def backward(ctx, g):
        h, w = ctx.saved_tensors
        gl = g.to(h.dtype)
        gh = torch.bmm(gl, w.to(h.dtype).transpose(1, 2)) if ctx.needs_input_grad[0] else None
        gw = torch.bmm(h.transpose(1, 2), gl).float() if ctx.needs_input_grad[1] else None
        gb = g.sum(1, keepdim=True) if ctx.needs_input_grad[2] else None
        return gh, gw, gb


class EnsembleMLP(nn.Module):
    """An ensemble of ReLU MLPs: input (B, in) or (E, B, in) -> (E, B, out)."""

    def __init__(self, members: int, in_dim: int, hidden: tuple[int, ...], out_dim: int):
        super().__init__()
        dims = [in_dim, *hidden, out_dim]
        self.layers = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(dims, dims[1:]))
        self.members = members

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dt = _Compute.dtype
        last = len(self.layers) - 1
        if dt is not None and last > 0:
            x = x.to(dt)
            for i, layer in enumerate(self.layers):
                if i == last:  # float32 output values
                    return _Float32Output.apply(x, layer.weight, layer.bias)
                x = torch.relu_(layer(x, dt))
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < last:
                x = torch.relu_(x)  # in place: on a fresh matmul output
        return x


@dataclass
class ActorConfig:
    """What the `policy` file needs to rebuild a policy network (stored as JSON)."""

    kind: str  # "gaussian" (AWR, IQL, BC), "tanh-gaussian" (CQL) or "categorical" (discrete)
    obs_dim: int
    act_dim: int  # action size, or number of choices for "categorical"
    hidden: tuple[int, ...] = (256, 256)
    std: float | None = None  # "gaussian": fixed std in normalised units; None = learned
    tanh_mean: bool = False  # "gaussian": squash the mean into [-1, 1] (IQL, as in CORL)
    init_scale: float | None = None  # U(-s, s) initialisation of the output layer
    log_std_min: float = -5.0
    log_std_max: float = 2.0


class Actor(nn.Module):
    """The policy: raw observation -> action distribution over normalised actions.

    ``act`` returns deterministic actions in the environment's units (the Gaussian mean, the
    tanh of the mean, or the most likely choice).
    """

    def __init__(self, cfg: ActorConfig, norm: Normalization | None = None):
        super().__init__()
        if cfg.kind not in ("gaussian", "tanh-gaussian", "categorical"):
            raise OprlError(f"unknown policy kind '{cfg.kind}'")
        self.cfg = cfg
        out = cfg.act_dim * (2 if cfg.kind == "tanh-gaussian" else 1)
        self.net = mlp(cfg.obs_dim, tuple(cfg.hidden), out, cfg.init_scale)
        if cfg.kind == "gaussian" and cfg.std is None:
            self.log_std = nn.Parameter(torch.zeros(cfg.act_dim))
        a = 0 if cfg.kind == "categorical" else cfg.act_dim
        self.register_buffer("obs_shift", torch.zeros(cfg.obs_dim))
        self.register_buffer("obs_scale", torch.ones(cfg.obs_dim))
        self.register_buffer("act_shift", torch.zeros(a))
        self.register_buffer("act_scale", torch.ones(a))
        if norm is not None:
            self.set_normalization(norm)

    NORM_KEYS = ("obs_shift", "obs_scale", "act_shift", "act_scale")

    def set_normalization(self, norm: Normalization) -> None:
        with torch.no_grad():
            for k in self.NORM_KEYS:
                getattr(self, k).copy_(torch.from_numpy(np.asarray(getattr(norm, k), np.float32)))

    # --- on normalised inputs (training) ---
    def _gaussian(self, obs_n):
        mu = self.net(obs_n)
        if self.cfg.tanh_mean:
            mu = torch.tanh(mu)
        if self.cfg.std is not None:
            log_std = math.log(self.cfg.std)  # a float: cheaper than a tensor of constants
        else:
            log_std = self.log_std.clamp(self.cfg.log_std_min, self.cfg.log_std_max).expand_as(mu)
        return mu, log_std

    def log_prob(self, obs_n: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """log pi(act | obs) for normalised obs and actions (int64 choices when categorical)."""
        if self.cfg.kind == "categorical":
            logp = torch.log_softmax(self.net(obs_n), dim=-1)
            return logp.gather(1, act.view(-1, 1)).squeeze(1)
        if self.cfg.kind == "tanh-gaussian":
            mu, log_std = self._tanh_params(obs_n)
            a = act.clamp(-0.999999, 0.999999)
            u = torch.atanh(a)
            z = (u - mu) * torch.exp(-log_std)
            return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI - _log1m_tanh2(u)).sum(-1)
        mu, log_std = self._gaussian(obs_n)
        return gaussian_log_prob(mu, log_std, act)

    def gaussian_params(self, obs_n: torch.Tensor):
        """(mean, log_std) of a "gaussian" policy in normalised action units."""
        return self._gaussian(obs_n)

    def _tanh_params(self, obs_n):
        out = self.net(obs_n)
        mu, log_std = out.chunk(2, dim=-1)
        return mu, log_std.clamp(self.cfg.log_std_min, self.cfg.log_std_max)

    def rsample(self, obs_n: torch.Tensor, n: int | None = None):
        """Reparameterised samples of the tanh-Gaussian policy and their log-probs.

        Returns ``(actions, logp, mean_action)``; with ``n``, actions are (n, B, A) and logp
        (n, B): ``n`` samples per state from one network evaluation.
        """
        mu, log_std = self._tanh_params(obs_n)
        std = torch.exp(log_std)
        shape = mu.shape if n is None else (n, *mu.shape)
        eps = torch.randn(shape, dtype=mu.dtype)
        u = mu + std * eps
        a = torch.tanh(u)
        logp = (-0.5 * eps.pow(2) - log_std - 0.5 * LOG_2PI - _log1m_tanh2(u)).sum(-1)
        return a, logp, torch.tanh(mu)

    def mean_action(self, obs_n: torch.Tensor) -> torch.Tensor:
        """Deterministic normalised action (or logits' argmax for categorical)."""
        if self.cfg.kind == "categorical":
            return self.net(obs_n).argmax(-1)
        if self.cfg.kind == "tanh-gaussian":
            return torch.tanh(self._tanh_params(obs_n)[0])
        return self._gaussian(obs_n)[0]

    # --- on raw inputs (evaluation) ---
    def normalize_obs(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_shift) / self.obs_scale

    @torch.inference_mode()
    def act(self, obs) -> np.ndarray:
        """Deterministic actions in env units for raw observations (N, obs_dim) or (obs_dim,)."""
        x = torch.as_tensor(np.asarray(obs, np.float32))
        single = x.dim() == 1
        if single:
            x = x[None]
        a = self.mean_action(self.normalize_obs(x))
        if self.cfg.kind != "categorical":
            a = self.act_shift + self.act_scale * a
        out = a.numpy()
        return out[0] if single else out

    # --- serialisation ---
    def config_json(self) -> dict:
        d = asdict(self.cfg)
        d["hidden"] = list(d["hidden"])
        return d

    @classmethod
    def from_config(cls, d: dict) -> "Actor":
        d = dict(d)
        d["hidden"] = tuple(d.get("hidden", ()))
        known = {f.name for f in fields(ActorConfig)}
        return cls(ActorConfig(**{k: v for k, v in d.items() if k in known}))


def gaussian_log_prob(mu: torch.Tensor, log_std, act: torch.Tensor) -> torch.Tensor:
    """Log-density of ``act`` under a diagonal Gaussian, summed over action dimensions."""
    if isinstance(log_std, float):  # fixed std
        z = (act - mu) * math.exp(-log_std)
        return -0.5 * z.pow(2).sum(-1) - mu.shape[-1] * (log_std + 0.5 * LOG_2PI)
    z = (act - mu) * torch.exp(-log_std)
    return (-0.5 * z.pow(2) - log_std - 0.5 * LOG_2PI).sum(-1)


def policy_from_config(d: dict) -> nn.Module:
    """Rebuild an exported policy network from its JSON description (the `policy` file)."""
    if d.get("kind") == "bcq":
        from oprl_cli.rl.bcq import BCQPolicy

        return BCQPolicy.from_config(d)
    if d.get("kind") == "bear":
        from oprl_cli.rl.bear import BEARPolicy

        return BEARPolicy.from_config(d)
    return Actor.from_config(d)


def _log1m_tanh2(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2), numerically stable."""
    return 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging target <- (1 - tau) target + tau source, in one fused call."""
    tp = list(target.parameters())
    sp = list(source.parameters())
    torch._foreach_lerp_(tp, sp, tau)


class FusedAdam(torch.optim.Adam):
    """``torch.optim.Adam(fused=True)`` with a lean ``step`` and ``zero_grad``.

    ``step`` makes the same ``torch._fused_adam_`` call per parameter group on the same state
    (so results, ``state_dict`` and checkpoints are identical) but skips torch's per-call
    bookkeeping -- re-collecting the state, grouping tensors by device, profiler hooks --
    which costs about as much as the kernel itself for networks this small. Steps that need the
    general path (first step: lazy state; amsgrad, closures, ...) take torch's.
    """

    def step(self, closure=None):
        if closure is not None:
            return super().step(closure)
        work = []
        for g in self.param_groups:
            if not g["fused"] or g["amsgrad"] or g["capturable"] or g["differentiable"] or \
                    g.get("decoupled_weight_decay", False) or torch.is_tensor(g["lr"]):
                return super().step()
            ps = [p for p in g["params"] if p.grad is not None]
            if not ps:
                continue
            sts = [self.state.get(p) for p in ps]
            if any(not st for st in sts):
                return super().step()
            work.append((g, ps, sts))
        with torch.no_grad():
            for g, ps, sts in work:
                steps = [st["step"] for st in sts]
                torch._foreach_add_(steps, 1)
                beta1, beta2 = g["betas"]
                torch._fused_adam_(ps, [p.grad for p in ps], [st["exp_avg"] for st in sts],
                                   [st["exp_avg_sq"] for st in sts], [], steps, amsgrad=False,
                                   lr=g["lr"], beta1=float(beta1), beta2=float(beta2),
                                   weight_decay=g["weight_decay"], eps=g["eps"],
                                   maximize=g["maximize"], grad_scale=None, found_inf=None)
        return None

    def zero_grad(self, set_to_none: bool = True) -> None:
        if not set_to_none:
            return super().zero_grad(False)
        for g in self.param_groups:
            for p in g["params"]:
                p.grad = None


def adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam with the fused CPU kernel where available (much less per-step overhead)."""
    params = list(params)
    try:
        return FusedAdam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


# ---- TD(lambda) ------------------------------------------------------------------------------

def td_lambda_returns(rewards: np.ndarray, next_values: np.ndarray, ends: np.ndarray,
                      terminals: np.ndarray, discount: float, lam: float) -> np.ndarray:
    """TD(lambda) return of every transition of a flat dataset.

    ``G_t = r_t + discount * ((1 - lam) V(s'_t) + lam G_{t+1})`` inside an episode, and at its
    last transition ``G_t = r_t + discount * V(s'_t)`` (0 instead of V when the transition is
    terminal): the recursion of the AWR paper's code, applied to each episode. Evaluated as a
    linear recurrence with a log-depth associative scan over the whole array (float64).

    rewards, next_values: (T,) float; ends, terminals: (T,) bool (last transition of an episode;
    terminal transition).
    """
    r = np.asarray(rewards, np.float64)
    v = np.asarray(next_values, np.float64)
    ends = np.asarray(ends, bool)
    term = np.asarray(terminals, bool)
    boot = np.where(term, 0.0, v)
    # G_t = b_t + a_t G_{t+1}
    b = np.where(ends, r + discount * boot, r + discount * (1.0 - lam) * v)
    a = np.where(ends, 0.0, discount * lam)
    # reverse time: y_i = b_i + a_i y_{i-1}; Hillis-Steele scan
    b = b[::-1].copy()
    a = a[::-1].copy()
    k = 1
    n = b.shape[0]
    while k < n:
        b[k:] = b[k:] + a[k:] * b[:-k]
        a[k:] = a[k:] * a[:-k]
        if not a.any():
            break
        k *= 2
    return b[::-1].copy()


def td_lambda_reference(rewards, next_values, ends, terminals, discount, lam) -> np.ndarray:
    """Plain backward loop computing the same as :func:`td_lambda_returns` (for tests)."""
    T = len(rewards)
    out = np.zeros(T)
    nxt = 0.0
    for t in reversed(range(T)):
        if ends[t]:
            nxt = rewards[t] + discount * (0.0 if terminals[t] else next_values[t])
        else:
            nxt = rewards[t] + discount * ((1 - lam) * next_values[t] + lam * nxt)
        out[t] = nxt
    return out


# ---- algorithm interface ---------------------------------------------------------------------

class Algorithm:
    """What the training driver needs from an algorithm module's class.

    Subclasses set ``name``, ``unit`` ("step": one gradient update per unit; AWR: "iteration"),
    build ``self.actor`` and their other networks in ``__init__(config, spaces, norm)``, and
    implement ``update(batch) -> dict[str, float]``.
    """

    name = "base"
    unit = "step"
    discrete_ok = False

    config: Any
    actor: Actor

    def __init__(self, config, spaces: Spaces, norm: Normalization):
        self.config = config
        self.spaces = spaces
        self.norm = norm
        self.counters: dict[str, int] = {"updates": 0}

    # the driver calls these
    def prepare(self, buffer: ReplayBuffer) -> None:
        """Called once before training (and again after a resume)."""

    def train_unit(self, buffer: ReplayBuffer) -> dict[str, float]:
        return self.update(buffer.sample(self.config.batch_size))

    def update(self, batch: Batch) -> dict[str, float]:  # pragma: no cover - abstract
        raise NotImplementedError

    def modules(self) -> dict[str, nn.Module]:  # pragma: no cover - abstract
        raise NotImplementedError

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:  # pragma: no cover - abstract
        raise NotImplementedError

    # state
    def state_dict(self) -> dict:
        """Everything needed to resume: module weights, optimizer states, counters."""
        return {"modules": {k: m.state_dict() for k, m in self.modules().items()},
                "optimizers": {k: o.state_dict() for k, o in self.optimizers().items()},
                "counters": dict(self.counters)}

    def load_state_dict(self, sd: dict) -> None:
        for k, m in self.modules().items():
            m.load_state_dict(sd["modules"][k])
        for k, o in self.optimizers().items():
            o.load_state_dict(sd["optimizers"][k])
        self.counters.update(sd.get("counters", {}))


# ---- flattening state for HDF5 (no pickle) ---------------------------------------------------

def flatten_state(sd: dict) -> tuple[dict[str, np.ndarray], dict]:
    """An algorithm state dict as flat arrays (HDF5 datasets) plus a JSON-able description."""
    arrays: dict[str, np.ndarray] = {}
    meta: dict = {"modules": {}, "optimizers": {}, "counters": sd.get("counters", {})}
    for name, msd in sd["modules"].items():
        keys = []
        for k, v in msd.items():
            arrays[f"m/{name}/{k}"] = v.detach().cpu().numpy()
            keys.append(k)
        meta["modules"][name] = keys
    for name, osd in sd["optimizers"].items():
        state_keys = {}
        for pid, st in osd["state"].items():
            ks = []
            for k, v in st.items():
                if torch.is_tensor(v):
                    arrays[f"o/{name}/{pid}/{k}"] = v.detach().cpu().numpy()
                    ks.append([k, "tensor"])
                else:
                    ks.append([k, json.dumps(v)])
            state_keys[str(pid)] = ks
        meta["optimizers"][name] = {"state": state_keys, "param_groups": osd["param_groups"]}
    return arrays, meta


def unflatten_state(arrays: dict[str, np.ndarray], meta: dict) -> dict:
    sd: dict = {"modules": {}, "optimizers": {}, "counters": meta.get("counters", {})}
    for name, keys in meta["modules"].items():
        sd["modules"][name] = {k: torch.from_numpy(np.array(arrays[f"m/{name}/{k}"], order="C"))
                               for k in keys}
    for name, od in meta["optimizers"].items():
        state = {}
        for pid, ks in od["state"].items():
            st = {}
            for k, how in ks:
                if how == "tensor":
                    a = np.array(arrays[f"o/{name}/{pid}/{k}"], order="C")  # keeps 0-d
                    st[k] = torch.from_numpy(a)
                else:
                    st[k] = json.loads(how)
            state[int(pid)] = st
        sd["optimizers"][name] = {"state": state, "param_groups": od["param_groups"]}
    return sd
