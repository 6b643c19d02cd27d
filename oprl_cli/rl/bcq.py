"""Batch-Constrained deep Q-learning (Fujimoto et al. 2019), continuous actions.

Following the authors' reference implementation:

* a conditional VAE ``G(a | s)`` models the behaviour policy (loss: reconstruction MSE +
  0.5 KL); decoding clips the latent to [-0.5, 0.5] so that it stays in the data's support;
* a perturbation network ``xi(s, a)`` shifts a decoded action by at most ``phi`` (in normalised
  action units) towards higher value: loss ``-Q_1(s, clip(a + xi(s, a)))``;
* twin critics regress on ``r + discount (1 - done) max_k [lmbda min_i Q'_i + (1 - lmbda)
  max_i Q'_i](s', a'_k)`` over ``n_samples`` perturbed decoded actions ``a'_k`` at ``s'``
  (soft clipped double Q-learning); targets of the critics and of ``xi`` track by Polyak
  averaging.

The policy (:class:`BCQPolicy`, stored in the policy file) takes the action with the highest
``Q_1`` among ``xi``-perturbed decodings of a fixed set of ``eval_samples`` latent vectors
(the reference code draws 100 fresh ones per call; a fixed, stored set makes evaluation
deterministic). All losses come from the current parameters and are minimised with one
backward pass and one fused Adam step (the parameter sets are disjoint). On the CPU every step
after the first runs through the compiled step loop (:class:`oprl_cli.fused.BCQStep`: the same
losses, draws and Adam step in C) unless ``OPRL_ENGINE=torch``; the torch step below is the
reference it is tested against.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from oprl_cli import fused
from oprl_cli.device import cpu_draw
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, Spaces
from oprl_cli.rl.nets import EnsembleMLP, act_on_raw, mlp
from oprl_cli.rl.optim import adam, soft_update


@dataclass
class BCQConfig:
    """BCQ hyperparameters (the reference implementation's, batch size 256 instead of 100)."""

    actor_hidden: tuple[int, ...] = (400, 300)  # perturbation network
    critic_hidden: tuple[int, ...] = (400, 300)
    vae_hidden: tuple[int, ...] = (750, 750)
    latent_dim: int = 0  # 0: twice the action size
    lr: float = 1e-3  # Adam, all networks
    batch_size: int = 256
    discount: float = 0.99
    tau: float = 0.005
    lmbda: float = 0.75  # weight of the min in the soft clipped double-Q target
    phi: float = 0.05  # max perturbation, normalised action units
    n_samples: int = 10  # decoded actions per next state in the critic target
    eval_samples: int = 100  # fixed latent samples the policy chooses among
    kl_weight: float = 0.5
    normalize_obs: bool = True


@dataclass
class BCQPolicyConfig:
    kind: str
    obs_dim: int
    act_dim: int
    actor_hidden: tuple[int, ...]
    critic_hidden: tuple[int, ...]
    vae_hidden: tuple[int, ...]
    latent_dim: int
    phi: float
    eval_samples: int


class Perturbation(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden, phi: float):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, tuple(hidden), act_dim)
        self.phi = phi

    def forward(self, obs_n, a):
        return (a + self.phi * torch.tanh(self.net(torch.cat([obs_n, a], -1)))).clamp(-1.0, 1.0)


class Decoder(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden, latent: int):
        super().__init__()
        self.net = mlp(obs_dim + latent, tuple(hidden), act_dim)
        self.latent = latent

    def forward(self, obs_n, z=None):
        if z is None:
            z = cpu_draw(torch.randn, obs_n.shape[0], self.latent,
                         device=obs_n.device).clamp(-0.5, 0.5)
        return torch.tanh(self.net(torch.cat([obs_n, z], -1)))


class BCQPolicy(nn.Module):
    """The exported BCQ policy: decoder, perturbation network, critics, fixed latents."""

    NORM_KEYS = ("obs_shift", "obs_scale", "act_shift", "act_scale")

    def __init__(self, cfg: BCQPolicyConfig, norm: Normalization | None = None):
        super().__init__()
        self.cfg = cfg
        self.decoder = Decoder(cfg.obs_dim, cfg.act_dim, cfg.vae_hidden, cfg.latent_dim)
        self.perturb = Perturbation(cfg.obs_dim, cfg.act_dim, cfg.actor_hidden, cfg.phi)
        self.q = EnsembleMLP(2, cfg.obs_dim + cfg.act_dim, tuple(cfg.critic_hidden), 1)
        g = torch.Generator().manual_seed(0)
        self.register_buffer("latents", cpu_draw(torch.randn, cfg.eval_samples, cfg.latent_dim,
                                                 generator=g).clamp(-0.5, 0.5))
        self.register_buffer("obs_shift", torch.zeros(cfg.obs_dim))
        self.register_buffer("obs_scale", torch.ones(cfg.obs_dim))
        self.register_buffer("act_shift", torch.zeros(cfg.act_dim))
        self.register_buffer("act_scale", torch.ones(cfg.act_dim))
        if norm is not None:
            with torch.no_grad():
                for k in self.NORM_KEYS:
                    getattr(self, k).copy_(torch.from_numpy(np.asarray(getattr(norm, k),
                                                                       np.float32)))

    def normalize_obs(self, obs):
        return (obs - self.obs_shift) / self.obs_scale

    def mean_action(self, obs_n: torch.Tensor) -> torch.Tensor:
        """argmax_k Q_1(s, xi(s, G(s, z_k))) over the fixed latents, normalised units."""
        B, K = obs_n.shape[0], self.latents.shape[0]
        o = obs_n.repeat_interleave(K, 0)
        z = self.latents.repeat(B, 1)
        a = self.perturb(o, self.decoder(o, z))
        q1 = self.q(torch.cat([o, a], -1))[0].view(B, K)
        best = q1.argmax(1)
        return a.view(B, K, -1)[torch.arange(B), best]

    @torch.inference_mode()
    def act(self, obs) -> np.ndarray:
        return act_on_raw(lambda x: self.act_shift + self.act_scale *
                          self.mean_action(self.normalize_obs(x)), obs)

    def config_json(self) -> dict:
        d = asdict(self.cfg)
        for k in ("actor_hidden", "critic_hidden", "vae_hidden"):
            d[k] = list(d[k])
        return d

    @classmethod
    def from_config(cls, d: dict) -> "BCQPolicy":
        d = dict(d)
        for k in ("actor_hidden", "critic_hidden", "vae_hidden"):
            d[k] = tuple(d[k])
        return cls(BCQPolicyConfig(**{k: d[k] for k in BCQPolicyConfig.__dataclass_fields__}))


# ---- pure losses -----------------------------------------------------------------------------

def vae_loss(recon, act, mean, log_std, kl_weight: float) -> torch.Tensor:
    rec = (recon - act).pow(2).mean()
    kl = -0.5 * (1 + 2 * log_std - mean.pow(2) - torch.exp(2 * log_std)).mean()
    return rec + kl_weight * kl


def soft_clipped_target(q_next: torch.Tensor, lmbda: float) -> torch.Tensor:
    """``lmbda min_i + (1 - lmbda) max_i`` over the critics (dim 0)."""
    return lmbda * q_next.min(0).values + (1.0 - lmbda) * q_next.max(0).values


class BCQ(Algorithm):
    name = "bcq"
    discrete_ok = False
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = BCQConfig
    unit = "step"  # what one train_unit() is
    default_length = 100_000
    checkpoint_every = 2_000
    policy_class = BCQPolicy

    def __init__(self, config: BCQConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
        D, A = spaces.obs_dim, spaces.act_dim
        latent = c.latent_dim or 2 * A
        self.actor = BCQPolicy(BCQPolicyConfig("bcq", D, A, tuple(c.actor_hidden),
                                               tuple(c.critic_hidden), tuple(c.vae_hidden),
                                               latent, c.phi, c.eval_samples), norm)
        self.encoder = mlp(D + A, tuple(c.vae_hidden), 2 * latent)
        self.perturb_target = copy.deepcopy(self.actor.perturb).requires_grad_(False)
        self.q_target = copy.deepcopy(self.actor.q).requires_grad_(False)
        self.latent = latent
        self.opt = adam([{"params": list(self.actor.parameters())},
                         {"params": list(self.encoder.parameters())}], c.lr)

    def _compiled_step(self, lib):
        """BCQ's compiled step (oprl_cli.fused.BCQStep): CPU (BCQ is float32 only)."""
        return fused.BCQStep(lib, self)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "encoder": self.encoder,
                "perturb_target": self.perturb_target, "q_target": self.q_target}

    def optimizers(self):
        return {"all": self.opt}

    def update(self, batch: Batch) -> dict[str, float]:
        c = self.config
        out = self.compiled_update(batch)
        if out is not None:
            return out
        pol = self.actor
        B = batch.obs.shape[0]
        # VAE
        h = self.encoder(torch.cat([batch.obs, batch.act], -1))
        mean, log_std = h.chunk(2, -1)
        log_std = log_std.clamp(-4.0, 15.0)
        z = mean + torch.exp(log_std) * cpu_draw(torch.randn, mean.shape, dtype=mean.dtype,
                                                 device=mean.device)
        v_loss = vae_loss(pol.decoder(batch.obs, z), batch.act, mean, log_std, c.kl_weight)
        # critics
        with torch.no_grad():
            nxt = batch.next_obs.repeat_interleave(c.n_samples, 0)
            a_next = self.perturb_target(nxt, pol.decoder(nxt))
            tq = soft_clipped_target(self.q_target(torch.cat([nxt, a_next], -1)).squeeze(-1),
                                     c.lmbda)
            tq = tq.view(B, c.n_samples).max(1).values
            target = batch.rew + c.discount * (1.0 - batch.done) * tq
        qs = pol.q(torch.cat([batch.obs, batch.act], -1)).squeeze(-1)
        q_loss = (qs - target.unsqueeze(0)).pow(2).mean(-1).sum()
        # perturbation network: decoder and critics frozen for this pass
        with torch.no_grad():
            sampled = pol.decoder(batch.obs)
        pol.q.requires_grad_(False)
        a_loss = -pol.q(torch.cat([batch.obs, pol.perturb(batch.obs, sampled)], -1))[0].mean()
        pol.q.requires_grad_(True)
        self.opt.zero_grad(set_to_none=True)
        (v_loss + q_loss + a_loss).backward()
        self.opt.step()
        soft_update(self.q_target, pol.q, c.tau)
        soft_update(self.perturb_target, pol.perturb, c.tau)
        self.counters["updates"] += 1
        return {"vae_loss": v_loss.item(), "q_loss": q_loss.item(), "actor_loss": a_loss.item(),
                "q": qs.mean().item()}
