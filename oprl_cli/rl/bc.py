"""Behaviour cloning: maximum likelihood of the dataset's actions, ignoring rewards.

Continuous actions: a Gaussian policy with a fixed unit std in normalised action units, i.e.
mean-squared error on the mean; its deterministic action is the behaviour policy's mean
action for the state. Discrete actions: a categorical policy trained with cross-entropy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from oprl_cli import fused
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, ReplayBuffer, Spaces
from oprl_cli.rl.nets import Actor, ActorConfig, LOG_2PI, check_precision, mixed_precision
from oprl_cli.rl.optim import adam


@dataclass
class BCConfig:
    """Behaviour-cloning hyperparameters."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3  # Adam
    batch_size: int = 256
    normalize_obs: bool = True
    precision: str = "float32"  # or "bfloat16": hidden layers in bfloat16 (float32 weights, loss)


def bc_loss(logp):
    """Negative log-likelihood of the data's actions."""
    return -logp.mean()


def fixed_std_nll(mu: torch.Tensor, act: torch.Tensor, std: float) -> torch.Tensor:
    """Mean negative log-likelihood of ``act`` (B, A) under N(mu, std^2 I): the same value as
    ``bc_loss(gaussian_log_prob(mu, log(std), act))``, as one fused mean-squared-error kernel
    (forward and backward) instead of a chain of small element-wise ops."""
    A = mu.shape[-1]
    return F.mse_loss(mu, act) * (0.5 * A / std ** 2) + A * (math.log(std) + 0.5 * LOG_2PI)


class BC(Algorithm):
    name = "bc"
    discrete_ok = True
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = BCConfig
    unit = "step"  # what one train_unit() is
    default_length = 20_000
    checkpoint_every = 5_000
    policy_class = Actor

    def __init__(self, config: BCConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        check_precision(config.precision)
        kind = "categorical" if spaces.discrete else "gaussian"
        self.actor = Actor(ActorConfig(kind, spaces.obs_dim, spaces.act_dim, tuple(config.hidden),
                                       std=None if spaces.discrete else 1.0), norm)
        self.opt = adam(self.actor.parameters(), config.lr)

    def _compiled_step(self, lib):
        """BC's compiled step (oprl_cli.fused.LinearAdam): float32 on the CPU."""
        return fused.LinearAdam(lib, self.actor.net, self.opt, self.config.batch_size)

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor}

    def optimizers(self):
        return {"actor": self.opt}

    def train_unit(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One step on a batch of the only fields BC reads (observations and actions)."""
        idx = buffer.sample_indices(self.config.batch_size)
        return self.update(Batch(buffer.obs.index_select(0, idx), buffer.act.index_select(0, idx),
                                 None, None, None))  # type: ignore[arg-type]

    def update(self, batch: Batch) -> dict[str, float]:
        fast = self._compiled() if batch.obs.shape[0] == self.config.batch_size else None
        if fast is not None:
            self.step_loop = "compiled"
            self.counters["updates"] += 1
            if self.spaces.discrete:
                return {"loss": fast.step("discrete", batch.obs, batch.act.view(-1)) /
                        batch.obs.shape[0]}
            std = self.actor.cfg.std
            A = self.spaces.act_dim
            sq = fast.step("gaussian", batch.obs, batch.act, inv_var=1.0 / std ** 2)
            return {"loss": 0.5 * sq / (batch.obs.shape[0] * std ** 2)
                    + A * (math.log(std) + 0.5 * LOG_2PI)}
        with mixed_precision(self.config.precision):
            if self.spaces.discrete:
                loss = bc_loss(self.actor.log_prob(batch.obs, batch.act))
            else:
                loss = fixed_std_nll(self.actor.gaussian_params(batch.obs)[0], batch.act,
                                     self.actor.cfg.std)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.counters["updates"] += 1
        return {"loss": loss.item()}
