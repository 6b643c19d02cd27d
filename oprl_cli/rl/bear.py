"""Bootstrapping Error Accumulation Reduction (Kumar et al. 2019), continuous actions.

Per gradient step, on one batch (the paper's Algorithm 1, with the settings of its code):

* a conditional VAE ``G(a | s)`` models the behaviour policy (as in :mod:`oprl_cli.rl.bcq`:
  reconstruction MSE + 0.5 KL, latent clipped to [-0.5, 0.5] when decoding);
* twin critics regress on ``r + discount (1 - done) max_k [lmbda min_i Q'_i + (1 - lmbda)
  max_i Q'_i](s', a'_k)`` over ``n_target_samples`` actions ``a'_k ~ pi(.|s')`` (soft clipped
  double Q-learning, the target critics tracking by Polyak averaging);
* a tanh-Gaussian actor minimises ``-min_i Q_i(s, a~) + alpha (MMD(pi(.|s), G(.|s)) - epsilon)``
  with ``a~ ~ pi(.|s)``: the support constraint ``MMD <= epsilon`` of the paper, with a Lagrange
  multiplier ``alpha`` learnt by dual gradient ascent (``log alpha`` clipped to
  [``log_alpha_min``, ``log_alpha_max``]); MMD is estimated per state from ``n_mmd_samples``
  actor and VAE samples with a Laplacian or Gaussian kernel (:func:`mmd`);
* for the first ``warmup_steps`` steps the actor minimises the MMD alone (and ``alpha`` stays
  put) while the VAE and critics train, so that the Q term starts from a policy already inside
  the data's support.

MMD is measured between actions in normalised units ([-1, 1] per dimension, after the tanh):
the authors' code and d3rlpy compare the pre-tanh values instead, which grow without bound
for actions at the action space's limits.

The exported policy (:class:`BEARPolicy`, kind "bear": the actor plus the twin critics) acts as
the paper's code does: the best under ``Q_1`` of ``eval_samples`` actor samples per state, drawn
with a fixed, stored set of noise vectors so that evaluation is deterministic. This matters: the
MMD constraint keeps the actor as wide as the data, so its tanh mean can be far from its best
samples (measured in PERFORMANCE.md, "Measurements behind defaults").
``eval_samples = 0`` exports the tanh mean as a plain "tanh-gaussian"
:class:`~oprl_cli.rl.nets.Actor` instead.

All losses come from the current parameters and are minimised with one backward pass and one
fused Adam step (their parameter sets are disjoint: the actor loss sees the critics frozen, the
critic loss detached actions, the alpha loss a detached MMD).
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from oprl_cli.device import cpu_draw
from oprl_cli.errors import OprlError
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.bcq import Decoder, soft_clipped_target, vae_loss
from oprl_cli.rl.data import Batch, Normalization, Spaces
from oprl_cli.rl.nets import Actor, ActorConfig, EnsembleMLP, mlp
from oprl_cli.rl.optim import adam, soft_update


@dataclass
class BEARConfig:
    """BEAR hyperparameters (the paper's MuJoCo settings; learning rates as in d3rlpy)."""

    actor_hidden: tuple[int, ...] = (400, 300)  # tanh-Gaussian policy MLP (the authors' sizes)
    critic_hidden: tuple[int, ...] = (400, 300)  # each of the twin Q MLPs
    vae_hidden: tuple[int, ...] = (750, 750)  # encoder and decoder of the behaviour VAE
    latent_dim: int = 0  # VAE latent size; 0: twice the action size
    actor_lr: float = 1e-4  # Adam learning rates, one parameter group per network
    critic_lr: float = 3e-4
    vae_lr: float = 3e-4
    alpha_lr: float = 1e-3  # the Lagrange multiplier's (dual ascent on log alpha)
    batch_size: int = 256
    discount: float = 0.99
    tau: float = 0.005  # target critic Polyak rate
    lmbda: float = 0.75  # weight of the min in the soft clipped double-Q target
    n_target_samples: int = 10  # actor samples per next state in the critic target (max over)
    n_mmd_samples: int = 5  # actor and VAE samples per state in the MMD estimate
    kernel: str = "laplacian"  # MMD kernel: "laplacian" exp(-|x-y|_1 / (2 sigma)) or
    #                            "gaussian" exp(-|x-y|^2 / (2 sigma)), on normalised actions
    sigma: float = 20.0  # kernel width (the paper's MuJoCo setting)
    epsilon: float = 0.05  # MMD threshold of the support constraint. The estimator is biased
    #   upwards (a policy equal to the behaviour scores about sqrt(2 / n_mmd_samples *
    #   (1 - E k(a, a'))) > 0): below that floor alpha climbs to its clip and the actor mostly
    #   matches the behaviour, as in the authors' code on widely spread (e.g. random) data
    alpha: float = 1.0  # initial Lagrange multiplier
    log_alpha_min: float = -5.0  # log alpha is clipped to [min, max] after every step
    log_alpha_max: float = 10.0
    warmup_steps: int = 5_000  # first steps: the actor minimises only the MMD (d3rlpy: 40,000
    #                            of 1M steps; 5% of the default 100,000 here)
    kl_weight: float = 0.5  # KL weight of the VAE loss
    eval_samples: int = 10  # the policy's action: best under Q_1 of this many actor samples
    #                         (the paper's code: 10); 0: the actor's tanh mean
    normalize_obs: bool = True  # standardise states with the dataset's mean and std


@dataclass
class BEARPolicyConfig:
    """What the `policy` file needs to rebuild a :class:`BEARPolicy` (stored as JSON)."""

    kind: str  # "bear"
    obs_dim: int
    act_dim: int
    hidden: tuple[int, ...]  # actor MLP
    critic_hidden: tuple[int, ...]
    eval_samples: int


class BEARPolicy(Actor):
    """The tanh-Gaussian actor plus the twin critics; acts with the best of ``eval_samples``
    samples under ``Q_1`` (fixed noise: deterministic). Training uses it as a plain actor."""

    def __init__(self, cfg: BEARPolicyConfig, norm: Normalization | None = None):
        super().__init__(ActorConfig("tanh-gaussian", cfg.obs_dim, cfg.act_dim,
                                     tuple(cfg.hidden)), norm)
        self.bear_cfg = cfg
        self.q = EnsembleMLP(2, cfg.obs_dim + cfg.act_dim, tuple(cfg.critic_hidden), 1)
        g = torch.Generator().manual_seed(0)
        self.register_buffer("noise", cpu_draw(torch.randn, cfg.eval_samples, cfg.act_dim,
                                               generator=g))

    def mean_action(self, obs_n: torch.Tensor) -> torch.Tensor:
        """argmax_k Q_1(s, tanh(mu + std * noise_k)), normalised units."""
        mu, log_std = self._tanh_params(obs_n)
        K, (B, A) = self.noise.shape[0], mu.shape
        a = torch.tanh(mu.unsqueeze(0) + torch.exp(log_std).unsqueeze(0) * self.noise[:, None])
        q1 = self.q(torch.cat([obs_n.unsqueeze(0).expand(K, B, -1), a], -1)
                    .reshape(K * B, -1))[0].view(K, B)
        return a[q1.argmax(0), torch.arange(B)]

    def config_json(self) -> dict:
        d = asdict(self.bear_cfg)
        d["hidden"] = list(d["hidden"])
        d["critic_hidden"] = list(d["critic_hidden"])
        return d

    @classmethod
    def from_config(cls, d: dict) -> "BEARPolicy":
        d = dict(d)
        for k in ("hidden", "critic_hidden"):
            d[k] = tuple(d[k])
        return cls(BEARPolicyConfig(**{k: d[k] for k in BEARPolicyConfig.__dataclass_fields__}))


# ---- pure losses -----------------------------------------------------------------------------

KERNELS = ("laplacian", "gaussian")


def mmd(x: torch.Tensor, y: torch.Tensor, kernel: str, sigma: float) -> torch.Tensor:
    """Per-state MMD between sample sets x (n, B, A) and y (m, B, A); returns (B,).

    The paper's estimator: the square root of the biased (V-statistic) estimate of MMD^2,
    ``mean k(x, x') + mean k(y, y') - 2 mean k(x, y)`` over all pairs, plus 1e-6 inside the root.
    """
    x = x.transpose(0, 1)  # (B, n, A)
    y = y.transpose(0, 1)

    def k(a, b):
        d = a.unsqueeze(2) - b.unsqueeze(1)  # (B, n, m, A)
        dist = d.abs().sum(-1) if kernel == "laplacian" else d.pow(2).sum(-1)
        return torch.exp(-dist / (2.0 * sigma)).mean((1, 2))

    return (k(x, x) + k(y, y) - 2.0 * k(x, y) + 1e-6).sqrt()


def critic_target(q_next: torch.Tensor, rew: torch.Tensor, done: torch.Tensor, discount: float,
                  lmbda: float) -> torch.Tensor:
    """``r + discount (1 - done) max_k [lmbda min_i + (1 - lmbda) max_i] Q'_i(s', a'_k)``.

    q_next (E, K, B): target critics at K sampled next actions per next state. Returns (B,).
    """
    return rew + discount * (1.0 - done) * soft_clipped_target(q_next, lmbda).max(0).values


def td_loss(qs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum over critics of the MSE of ``qs`` (E, B) against ``target`` (B,)."""
    return (qs - target.unsqueeze(0)).pow(2).mean(-1).sum()


def actor_loss(q_min: torch.Tensor, mmd_s: torch.Tensor, alpha: torch.Tensor,
               epsilon: float) -> torch.Tensor:
    """``mean(-min_i Q_i(s, a~) + alpha (MMD(s) - epsilon))`` (alpha a constant here)."""
    return (-q_min + alpha * (mmd_s - epsilon)).mean()


def alpha_loss(log_alpha: torch.Tensor, mmd_s: torch.Tensor, epsilon: float) -> torch.Tensor:
    """Dual ascent: minimising ``-alpha (mean MMD - epsilon)`` raises alpha while the constraint
    is violated and lowers it while it holds."""
    return -(log_alpha.exp() * (mmd_s.detach().mean() - epsilon))


# ---- the algorithm ---------------------------------------------------------------------------

class BEAR(Algorithm):
    name = "bear"
    discrete_ok = False
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = BEARConfig
    unit = "step"  # what one train_unit() is
    default_length = 100_000
    checkpoint_every = 2_000
    policy_class = BEARPolicy

    def __init__(self, config: BEARConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
        if c.kernel not in KERNELS:
            raise OprlError(f"bear: unknown kernel '{c.kernel}'; choose one of "
                            f"{', '.join(KERNELS)}")
        if c.n_mmd_samples < 1 or c.n_target_samples < 1:
            raise OprlError("bear: n_mmd_samples and n_target_samples must be at least 1")
        D, A = spaces.obs_dim, spaces.act_dim
        latent = c.latent_dim or 2 * A
        if c.eval_samples > 0:  # the critics live in the exported policy
            self.actor = BEARPolicy(BEARPolicyConfig("bear", D, A, tuple(c.actor_hidden),
                                                     tuple(c.critic_hidden), c.eval_samples),
                                    norm)
            self.q = self.actor.q
        else:
            self.actor = Actor(ActorConfig("tanh-gaussian", D, A, tuple(c.actor_hidden)), norm)
            self.q = EnsembleMLP(2, D + A, tuple(c.critic_hidden), 1)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.encoder = mlp(D + A, tuple(c.vae_hidden), 2 * latent)
        self.decoder = Decoder(D, A, c.vae_hidden, latent)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(c.alpha)))
        self._scalars = nn.ParameterDict({"log_alpha": self.log_alpha})
        actor_params = [p for n, p in self.actor.named_parameters() if not n.startswith("q.")]
        self.opt = adam([{"params": actor_params, "lr": c.actor_lr},
                         {"params": list(self.q.parameters()), "lr": c.critic_lr},
                         {"params": list(self.encoder.parameters())
                          + list(self.decoder.parameters()), "lr": c.vae_lr},
                         {"params": [self.log_alpha], "lr": c.alpha_lr}], c.critic_lr)

    def modules(self) -> dict[str, nn.Module]:
        m = {"actor": self.actor, "q_target": self.q_target, "encoder": self.encoder,
             "decoder": self.decoder, "scalars": self._scalars}
        if self.q is not getattr(self.actor, "q", None):
            m["q"] = self.q
        return m

    def optimizers(self):
        return {"all": self.opt}

    def update(self, batch: Batch) -> dict[str, float]:
        c = self.config
        B = batch.obs.shape[0]
        N, K = c.n_mmd_samples, c.n_target_samples
        warm = self.counters["updates"] < c.warmup_steps
        losses = []
        # behaviour VAE
        h = self.encoder(torch.cat([batch.obs, batch.act], -1))
        mean, log_std = h.chunk(2, -1)
        log_std = log_std.clamp(-4.0, 15.0)
        z = mean + torch.exp(log_std) * cpu_draw(torch.randn, mean.shape, dtype=mean.dtype,
                                                 device=mean.device)
        v_loss = vae_loss(self.decoder(batch.obs, z), batch.act, mean, log_std, c.kl_weight)
        losses.append(v_loss)
        # one actor evaluation: N samples at s (with gradient), K at s' (detached)
        acts, _, _ = self.actor.rsample(torch.cat([batch.obs, batch.next_obs], 0), n=max(N, K))
        pi = acts[:N, :B]  # (N, B, A)
        # critics
        with torch.no_grad():
            nxt = acts[:K, B:].detach()  # (K, B, A)
            q_in = torch.cat([batch.next_obs.unsqueeze(0).expand(K, B, -1), nxt], -1)
            q_next = self.q_target(q_in.reshape(K * B, -1)).view(2, K, B)
            target = critic_target(q_next, batch.rew, batch.done, c.discount, c.lmbda)
        qs = self.q(torch.cat([batch.obs, batch.act], -1)).squeeze(-1)
        q_loss = td_loss(qs, target)
        losses.append(q_loss)
        # support constraint: MMD between actor and VAE samples at s
        with torch.no_grad():
            beh = self.decoder(batch.obs.repeat(N, 1)).view(N, B, -1)
        mmd_s = mmd(pi, beh, c.kernel, c.sigma)
        alpha = self.log_alpha.detach().exp()
        if warm:
            p_loss = mmd_s.mean()
        else:
            self.q.requires_grad_(False)  # the actor loss moves only the actor
            q_pi = self.q(torch.cat([batch.obs, pi[0]], -1)).squeeze(-1).min(0).values
            self.q.requires_grad_(True)
            p_loss = actor_loss(q_pi, mmd_s, alpha, c.epsilon)
            losses.append(alpha_loss(self.log_alpha, mmd_s, c.epsilon))
        losses.append(p_loss)
        self.opt.zero_grad(set_to_none=True)
        torch.stack(losses).sum().backward()
        self.opt.step()
        with torch.no_grad():
            self.log_alpha.clamp_(c.log_alpha_min, c.log_alpha_max)
        soft_update(self.q_target, self.q, c.tau)
        self.counters["updates"] += 1
        return {"vae_loss": v_loss.item(), "q_loss": q_loss.item(), "actor_loss": p_loss.item(),
                "mmd": mmd_s.mean().item(), "alpha": alpha.item(), "q": qs.mean().item()}
