"""Conservative Q-Learning (Kumar et al. 2020), continuous actions, SAC-style.

Per gradient step, on one batch (following the authors' code and CORL):

* actor: SAC loss ``alpha log pi(a~|s) - min_i Q_i(s, a~)`` with a tanh-Gaussian policy; the
  entropy temperature ``alpha`` is tuned towards ``target_entropy`` (default ``-act_dim``);
* critics: twin ``Q_i`` regress on ``r + discount (1 - done) min_i Q_target_i(s', a')`` with
  ``a' ~ pi(.|s')`` (a *deterministic backup*: no entropy term, as in the authors' settings),
  plus the conservative penalty ``min_q_weight * (logsumexp_a Q(s, a) - Q(s, a_data))``;
  the log-sum-exp is estimated by importance sampling ("min-Q version 3") from ``n_actions``
  uniform actions and ``n_actions`` policy actions at ``s`` and at ``s'``;
* with ``lagrange_threshold >= 0`` the penalty's weight is tuned by dual gradient descent so
  that the gap stays near the threshold; a negative threshold (the paper's -1.0, the authors'
  convention) disables this and uses the fixed ``min_q_weight``.

All sampled actions at ``s`` and ``s'`` come from one actor evaluation; the critic loss's
Q-values from fused twin-critic evaluations over chunks of the batch's states, each
back-propagated at once (cache-sized; see :meth:`CQL.update`). ``precision="bfloat16"`` runs the
networks' hidden layers in bfloat16 (:func:`oprl_cli.rl.nets.mixed_precision`).

On the CPU in float32 the whole step after the first runs through the compiled step loop
(:class:`oprl_cli.fused.CQLStep`, the same losses, draws and Adam step in C), unless
``OPRL_ENGINE=torch``; :meth:`CQL._backward` is the reference it is tested against.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from torch import nn

from oprl_cli import fused
from oprl_cli.device import cpu_draw
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, Spaces
from oprl_cli.rl.nets import Actor, ActorConfig, EnsembleMLP, check_precision, mixed_precision
from oprl_cli.rl.optim import adam, soft_update


@dataclass
class CQLConfig:
    """CQL hyperparameters (the paper: policy lr 1e-4, min-Q weight 5, Lagrange threshold -1)."""

    hidden: tuple[int, ...] = (256, 256)  # actor and critic MLPs
    actor_lr: float = 1e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4  # entropy temperature (and Lagrange multiplier) learning rate
    batch_size: int = 256
    discount: float = 0.99
    tau: float = 0.005  # target critic Polyak rate
    target_entropy: float | None = None  # None: -act_dim
    auto_alpha: bool = True
    alpha: float = 1.0  # initial (or fixed, without auto_alpha) entropy temperature
    min_q_weight: float = 5.0
    n_actions: int = 10  # sampled actions per state and source for the log-sum-exp
    cql_temperature: float = 1.0
    lagrange_threshold: float = -1.0  # < 0 disables the Lagrange tuning
    deterministic_backup: bool = True
    reward_scale: float = 1.0
    normalize_obs: bool = True
    precision: str = "float32"  # or "bfloat16": hidden layers in bfloat16 (float32 weights, losses)


#: critic inputs per chunk of the critic loss's evaluation (see CQL.update)
CRITIC_CHUNK_ROWS = 2048


def td_loss(qs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Sum over critics of the MSE of ``qs`` (E, B) against ``target`` (B,)."""
    return (qs - target.unsqueeze(0)).pow(2).mean(-1).sum()


def cql_gap(q_samples: torch.Tensor, log_density: torch.Tensor, q_data: torch.Tensor,
            temperature: float) -> torch.Tensor:
    """Per-critic conservative gap ``E_s[T logsumexp(Q(s, a_k) - log mu(a_k)) / T - Q(s, a)]``.

    q_samples (E, K, B), log_density (K, B) of each sampled action under its proposal,
    q_data (E, B). Returns (E,).
    """
    x = (q_samples - log_density.unsqueeze(0)) / temperature
    lse = temperature * torch.logsumexp(x, dim=1)
    return (lse - q_data).mean(-1)


def actor_loss(logp: torch.Tensor, q_min: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    return (alpha * logp - q_min).mean()


def alpha_loss(log_alpha: torch.Tensor, logp: torch.Tensor, target_entropy: float) -> torch.Tensor:
    return -(log_alpha * (logp.detach() + target_entropy)).mean()


class CQL(Algorithm):
    name = "cql"
    discrete_ok = False
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = CQLConfig
    unit = "step"  # what one train_unit() is
    default_length = 100_000
    checkpoint_every = 2_000
    policy_class = Actor

    def __init__(self, config: CQLConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
        check_precision(c.precision)
        h = tuple(c.hidden)
        A = spaces.act_dim
        self.actor = Actor(ActorConfig("tanh-gaussian", spaces.obs_dim, A, h), norm)
        self.q = EnsembleMLP(2, spaces.obs_dim + A, h, 1)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.log_alpha = nn.Parameter(torch.tensor(math.log(c.alpha)))
        self.log_alpha_prime = nn.Parameter(torch.tensor(0.0))
        self.target_entropy = -float(A) if c.target_entropy is None else float(c.target_entropy)
        # one optimizer with a parameter group (and learning rate) per network: one fused step
        self.opt = adam([{"params": list(self.actor.parameters()), "lr": c.actor_lr},
                         {"params": list(self.q.parameters()), "lr": c.critic_lr},
                         {"params": [self.log_alpha], "lr": c.alpha_lr},
                         {"params": [self.log_alpha_prime], "lr": c.alpha_lr}], c.critic_lr)
        self._scalars = nn.ParameterDict({"log_alpha": self.log_alpha,
                                          "log_alpha_prime": self.log_alpha_prime})

    def _compiled_step(self, lib):
        """CQL's compiled step (oprl_cli.fused.CQLStep): float32, CPU."""
        return fused.CQLStep(lib, self, CRITIC_CHUNK_ROWS)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "q": self.q, "q_target": self.q_target,
                "scalars": self._scalars}

    def optimizers(self):
        return {"all": self.opt}

    def update(self, batch: Batch) -> dict[str, float]:
        """One CQL step. As in CORL, every loss is computed from the current parameters and
        then all networks step; the parameter sets are disjoint (the actor loss sees the
        critics with their gradients switched off, the critic loss sees detached actions), so
        backward passes of the separate losses and one fused Adam step over all parameters
        equal separate updates. The critic loss, a mean over the batch's states, is evaluated
        and back-propagated in chunks of about ``CRITIC_CHUNK_ROWS`` critic inputs (gradients
        accumulate): the activations of a chunk stay in cache, where the whole
        ``(3 n_actions + 1) x batch`` evaluation at once would stream through memory."""
        out = self.compiled_update(batch)
        if out is not None:
            return out
        self.opt.zero_grad(set_to_none=True)
        with mixed_precision(self.config.precision):
            m = self._backward(batch)
        self.opt.step()
        soft_update(self.q_target, self.q, self.config.tau)
        self.counters["updates"] += 1
        return {k: v.item() for k, v in m.items()}

    def _backward(self, batch: Batch) -> dict[str, torch.Tensor]:
        """Every loss's gradient into ``.grad``; returns the metrics (0-d tensors)."""
        c = self.config
        B = batch.obs.shape[0]
        A = self.spaces.act_dim
        N = c.n_actions
        obs2 = torch.cat([batch.obs, batch.next_obs], 0)
        acts, logps, _ = self.actor.rsample(obs2, n=N + 1)  # (N+1, 2B, A), (N+1, 2B)
        pi_a, pi_logp = acts[0, :B], logps[0, :B]  # with gradient: actor and alpha losses
        alpha = self.log_alpha.detach().exp()

        # actor (and alpha): critic weights frozen for this forward pass only
        self.q.requires_grad_(False)
        q_pi = self.q(torch.cat([batch.obs, pi_a], -1)).squeeze(-1).min(0).values
        self.q.requires_grad_(True)
        p_loss = actor_loss(pi_logp, q_pi, alpha)
        if c.auto_alpha:
            torch.stack([alpha_loss(self.log_alpha, pi_logp, self.target_entropy),
                         p_loss]).sum().backward()
        else:
            p_loss.backward()

        # critics: TD + conservative penalty on detached sampled actions
        acts = acts.detach()
        logps = logps.detach()
        with torch.no_grad():
            next_a, next_logp = acts[0, B:], logps[0, B:]
            tq = self.q_target(torch.cat([batch.next_obs, next_a], -1)).squeeze(-1).min(0).values
            if not c.deterministic_backup:
                tq = tq - alpha * next_logp
            target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * tq
        dev = batch.obs.device
        rand = cpu_draw(torch.rand, N, B, A, device=dev) * 2.0 - 1.0
        cur, cur_logp = acts[1:, :B], logps[1:, :B]  # pi(.|s)
        nxt, nxt_logp = acts[1:, B:], logps[1:, B:]  # pi(.|s'), evaluated at s
        sampled = torch.cat([rand, cur, nxt], 0)  # (3N, B, A)
        K = 3 * N + 1
        obs_rep = batch.obs.unsqueeze(0).expand(3 * N, B, -1)
        q_in = torch.cat([torch.cat([batch.obs, batch.act], -1).unsqueeze(0),
                          torch.cat([obs_rep, sampled], -1)], 0)  # (K, B, D + A)
        log_density = torch.cat([torch.full((N, B), -A * math.log(2.0), device=dev), cur_logp,
                                 nxt_logp], 0)
        lagrange = c.lagrange_threshold >= 0
        if lagrange:
            alpha_prime = self.log_alpha_prime.exp().clamp(0.0, 1e6)
            weight = alpha_prime.detach() * c.min_q_weight
        else:
            weight = c.min_q_weight
        per = max(1, CRITIC_CHUNK_ROWS // K)  # states per chunk
        td_sum = gap_sum = q_sum = None
        for s in range(0, B, per):
            n = min(B, s + per) - s
            x = q_in[:, s:s + n]
            q_all = self.q(x.reshape(K * n, -1)).squeeze(-1).view(2, K, n)
            q_data, q_samp = q_all[:, 0], q_all[:, 1:]
            f = n / B  # chunk means -> its share of the batch means
            gap = cql_gap(q_samp, log_density[:, s:s + n], q_data, c.cql_temperature) * f
            td = td_loss(q_data, target[s:s + n]) * f
            (td + (weight * gap).sum()).backward()
            parts = (td.detach(), gap.detach(), q_data.detach().sum())
            if td_sum is None:
                td_sum, gap_sum, q_sum = parts
            else:
                td_sum, gap_sum, q_sum = td_sum + parts[0], gap_sum + parts[1], q_sum + parts[2]
        if lagrange:
            (-(alpha_prime * c.min_q_weight * (gap_sum - c.lagrange_threshold)).mean()).backward()
        return {"q_loss": td_sum, "cql_gap": gap_sum.mean(), "actor_loss": p_loss.detach(),
                "alpha": alpha, "q": q_sum / (2 * B)}
