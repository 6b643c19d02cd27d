"""Networks shared by oprl's offline RL algorithms.

* :func:`mlp`, :class:`EnsembleMLP` -- plain MLPs and a fused ensemble (one batched matmul per
  layer for all members: the twin critics of IQL and CQL).
* :func:`mixed_precision` -- inside it, those networks run their hidden layers in bfloat16
  (the ``precision`` option of BC, IQL and CQL); weights, outputs and losses stay float32.
* :class:`Actor` -- the policy network every algorithm trains and the `policy` file stores.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import asdict, dataclass, fields

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from oprl_cli.device import cpu_draw
from oprl_cli.errors import OprlError
from oprl_cli.rl.data import Normalization

LOG_2PI = math.log(2 * math.pi)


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
        eps = cpu_draw(torch.randn, shape, dtype=mu.dtype, device=mu.device)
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
        return act_on_raw(self._env_action, obs)

    def _env_action(self, x: torch.Tensor) -> torch.Tensor:
        a = self.mean_action(self.normalize_obs(x))
        if self.cfg.kind != "categorical":
            a = self.act_shift + self.act_scale * a
        return a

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


def _log1m_tanh2(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2), numerically stable."""
    return 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))


def act_on_raw(env_action, obs) -> np.ndarray:
    """``env_action(x)`` (a ``(N, obs_dim)`` float32 tensor -> actions in env units) on raw
    observations ``(N, obs_dim)`` or a single ``(obs_dim,)`` one, as numpy: what every exported
    policy's ``act`` does around its own action."""
    x = torch.as_tensor(np.asarray(obs, np.float32))
    single = x.dim() == 1
    out = env_action(x[None] if single else x).numpy()
    return out[0] if single else out
