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

All sampled actions at ``s`` and ``s'`` come from one actor evaluation; all Q-values of a step
from one fused twin-critic evaluation.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
from torch import nn

from oprl_cli.rl.common import (Actor, ActorConfig, Algorithm, Batch, EnsembleMLP, Normalization,
                                Spaces, adam, soft_update)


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

    def __init__(self, config: CQLConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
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

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "q": self.q, "q_target": self.q_target,
                "scalars": self._scalars}

    def optimizers(self):
        return {"all": self.opt}

    def update(self, batch: Batch) -> dict[str, float]:
        """One CQL step. As in CORL, every loss is computed from the current parameters and
        then all networks step; the parameter sets are disjoint (the actor loss sees the
        critics with their gradients switched off, the critic loss sees detached actions), so
        one backward pass and one fused Adam step over all of them equal separate updates."""
        c = self.config
        B = batch.obs.shape[0]
        A = self.spaces.act_dim
        N = c.n_actions
        obs2 = torch.cat([batch.obs, batch.next_obs], 0)
        acts, logps, _ = self.actor.rsample(obs2, n=N + 1)  # (N+1, 2B, A), (N+1, 2B)
        pi_a, pi_logp = acts[0, :B], logps[0, :B]  # with gradient: actor and alpha losses
        alpha = self.log_alpha.detach().exp()
        losses = []
        if c.auto_alpha:
            losses.append(alpha_loss(self.log_alpha, pi_logp, self.target_entropy))

        # actor: critic weights frozen for this forward pass only
        self.q.requires_grad_(False)
        q_pi = self.q(torch.cat([batch.obs, pi_a], -1)).squeeze(-1).min(0).values
        self.q.requires_grad_(True)
        p_loss = actor_loss(pi_logp, q_pi, alpha)
        losses.append(p_loss)

        # critics: TD + conservative penalty on detached sampled actions
        acts = acts.detach()
        logps = logps.detach()
        with torch.no_grad():
            next_a, next_logp = acts[0, B:], logps[0, B:]
            tq = self.q_target(torch.cat([batch.next_obs, next_a], -1)).squeeze(-1).min(0).values
            if not c.deterministic_backup:
                tq = tq - alpha * next_logp
            target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * tq
        rand = torch.rand(N, B, A) * 2.0 - 1.0
        cur, cur_logp = acts[1:, :B], logps[1:, :B]  # pi(.|s)
        nxt, nxt_logp = acts[1:, B:], logps[1:, B:]  # pi(.|s'), evaluated at s
        sampled = torch.cat([rand, cur, nxt], 0)  # (3N, B, A)
        obs_rep = batch.obs.unsqueeze(0).expand(3 * N, B, -1)
        q_in = torch.cat([torch.cat([batch.obs, batch.act], -1).unsqueeze(0),
                          torch.cat([obs_rep, sampled], -1)], 0).reshape((3 * N + 1) * B, -1)
        q_all = self.q(q_in).squeeze(-1).view(2, 3 * N + 1, B)
        q_data, q_samp = q_all[:, 0], q_all[:, 1:]
        log_density = torch.cat([torch.full((N, B), -A * math.log(2.0)), cur_logp, nxt_logp], 0)
        gap = cql_gap(q_samp, log_density, q_data, c.cql_temperature)  # (2,)
        td = td_loss(q_data, target)
        if c.lagrange_threshold >= 0:
            alpha_prime = self.log_alpha_prime.exp().clamp(0.0, 1e6)
            penalty = alpha_prime.detach() * c.min_q_weight * (gap - c.lagrange_threshold)
            losses.append(-(alpha_prime * c.min_q_weight *
                            (gap.detach() - c.lagrange_threshold)).mean())
        else:
            penalty = c.min_q_weight * gap
        losses.append(td + penalty.sum())
        self.opt.zero_grad(set_to_none=True)
        torch.stack(losses).sum().backward()
        self.opt.step()
        soft_update(self.q_target, self.q, c.tau)
        self.counters["updates"] += 1
        return {"q_loss": td.item(), "cql_gap": gap.mean().item(), "actor_loss": p_loss.item(),
                "alpha": alpha.item(), "q": q_data.mean().item()}
