"""Implicit Q-Learning (Kostrikov et al. 2021), following CORL's single-file version.

Per gradient step, on one batch:

* value: expectile regression of ``V(s)`` towards ``min_i Q_target_i(s, a)``
  (``L = |expectile - 1(u < 0)| u^2``, ``u = Q - V``);
* critics: twin ``Q_i(s, a)`` regress on ``r + discount (1 - done) V(s')``;
* actor: advantage-weighted log-likelihood, weights ``min(exp(beta (Q_target - V)), 100)``;
* target critics track the critics by Polyak averaging (``tau``).

The twin critics are one fused ensemble network. Continuous actions use a Gaussian policy with
a tanh-squashed mean and a learned state-independent std (CORL); discrete actions (``Q(s, .)``
heads) a categorical policy. The learning rate is constant (CORL decays the actor's with a cosine
schedule; a constant rate keeps a resumed run identical to an uninterrupted one for any length).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from oprl_cli import fused
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, Spaces
from oprl_cli.rl.nets import Actor, ActorConfig, EnsembleMLP, check_precision, mixed_precision, mlp
from oprl_cli.rl.optim import adam, soft_update


@dataclass
class IQLConfig:
    """IQL hyperparameters (CORL's maze2d settings)."""

    hidden: tuple[int, ...] = (256, 256)  # actor, critics and value MLPs
    lr: float = 3e-4  # Adam, all networks
    batch_size: int = 256
    discount: float = 0.99
    tau: float = 0.005  # target critic Polyak rate
    expectile: float = 0.7
    beta: float = 3.0  # inverse temperature of the actor's advantage weights
    exp_adv_max: float = 100.0  # clip of the actor's weights
    reward_scale: float = 1.0
    normalize_obs: bool = True
    precision: str = "float32"  # or "bfloat16": hidden layers in bfloat16 (float32 weights, losses)


def expectile_loss(diff: torch.Tensor, expectile: float) -> torch.Tensor:
    """Asymmetric squared loss of ``diff = Q - V``."""
    w = torch.where(diff > 0, expectile, 1.0 - expectile)
    return (w * diff.pow(2)).mean()


def critic_loss(qs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean over members of the MSE of each ``qs[i]`` (E, B) against ``target`` (B,): one
    fused kernel (every member has B terms, so the mean of all is the mean of the means)."""
    return F.mse_loss(qs, target.unsqueeze(0).expand_as(qs))


def actor_loss(logp: torch.Tensor, adv: torch.Tensor, beta: float, max_w: float) -> torch.Tensor:
    w = torch.exp(beta * adv).clamp(max=max_w)
    return -(w * logp).mean()


class IQL(Algorithm):
    name = "iql"
    discrete_ok = True
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = IQLConfig
    unit = "step"  # what one train_unit() is
    default_length = 100_000
    checkpoint_every = 5_000
    policy_class = Actor

    def __init__(self, config: IQLConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
        check_precision(c.precision)
        h = tuple(c.hidden)
        self.discrete = spaces.discrete
        if self.discrete:
            self.actor = Actor(ActorConfig("categorical", spaces.obs_dim, spaces.act_dim, h), norm)
            self.q = EnsembleMLP(2, spaces.obs_dim, h, spaces.act_dim)
        else:
            self.actor = Actor(ActorConfig("gaussian", spaces.obs_dim, spaces.act_dim, h,
                                           std=None, tanh_mean=True), norm)
            self.q = EnsembleMLP(2, spaces.obs_dim + spaces.act_dim, h, 1)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.v = mlp(spaces.obs_dim, h, 1)
        # one optimizer, one parameter group per network (Adam is per-parameter: the same as
        # three optimizers, with one fused kernel launch per step)
        self.opt = adam([{"params": list(self.actor.parameters())},
                         {"params": list(self.q.parameters())},
                         {"params": list(self.v.parameters())}], c.lr)


    def _compiled_applies(self) -> bool:
        return not self.discrete and super()._compiled_applies()

    def _compiled_step(self, lib):
        """IQL's compiled step (oprl_cli.fused.IQLStep): continuous actions, float32, CPU."""
        return fused.IQLStep(lib, self)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "q": self.q, "q_target": self.q_target, "v": self.v}

    def optimizers(self):
        return {"all": self.opt}

    def _q(self, net: EnsembleMLP, obs: torch.Tensor, act: torch.Tensor,
           obs_act: torch.Tensor | None = None) -> torch.Tensor:
        """(E, B) Q-values of the batch's actions (``obs_act``: their concatenation, if made)."""
        if self.discrete:
            out = net(obs)  # (E, B, n)
            return out.gather(2, act.view(1, -1, 1).expand(out.shape[0], -1, 1)).squeeze(-1)
        if obs_act is None:
            obs_act = torch.cat([obs, act], dim=-1)
        return net(obs_act).squeeze(-1)

    def update(self, batch: Batch) -> dict[str, float]:
        """One IQL step. All three losses are computed from the current parameters (as in CORL,
        where ``V(s')`` and the advantage come from the value network before its update); the
        networks' parameters are disjoint, so one backward pass and one fused Adam step over
        all of them equal three separate updates."""
        c = self.config
        out = self.compiled_update(batch)
        if out is not None:
            return out
        sa = None if self.discrete else torch.cat([batch.obs, batch.act], dim=-1)
        with mixed_precision(c.precision):
            with torch.no_grad():
                q_t = self._q(self.q_target, batch.obs, batch.act, sa).min(0).values
                next_v = self.v(batch.next_obs).squeeze(-1)
                target = c.reward_scale * batch.rew + c.discount * (1.0 - batch.done) * next_v
            v = self.v(batch.obs).squeeze(-1)
            adv = q_t - v
            v_loss = expectile_loss(adv, c.expectile)
            q_loss = critic_loss(self._q(self.q, batch.obs, batch.act, sa), target)
            a_loss = actor_loss(self.actor.log_prob(batch.obs, batch.act), adv.detach(), c.beta,
                                c.exp_adv_max)
        self.opt.zero_grad(set_to_none=True)
        (v_loss + q_loss + a_loss).backward()
        self.opt.step()
        soft_update(self.q_target, self.q, c.tau)
        self.counters["updates"] += 1
        return {"v_loss": v_loss.item(), "q_loss": q_loss.item(), "actor_loss": a_loss.item(),
                "q": q_t.mean().item()}
