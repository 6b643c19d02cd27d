"""``mean-action``: an offline "algorithm" that learns the dataset's mean action per state
with a linear policy (least squares by gradient steps). Small on purpose: it shows everything
oprl needs from an algorithm class."""

from __future__ import annotations

from dataclasses import dataclass

from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, Spaces
from oprl_cli.rl.nets import Actor, ActorConfig
from oprl_cli.rl.optim import adam


@dataclass
class MeanActionConfig:
    """Hyperparameters (``--set KEY=VALUE`` sets them)."""

    hidden: tuple[int, ...] = (32,)
    lr: float = 1e-3
    batch_size: int = 64
    normalize_obs: bool = True


class MeanAction(Algorithm):
    name = "mean-action"
    discrete_ok = False
    config_class = MeanActionConfig
    unit = "step"
    default_length = 200
    checkpoint_every = 100
    policy_class = Actor

    def __init__(self, config: MeanActionConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        self.actor = Actor(ActorConfig("gaussian", spaces.obs_dim, spaces.act_dim,
                                       tuple(config.hidden), std=1.0), norm)
        self.opt = adam(self.actor.parameters(), config.lr)

    def modules(self):
        return {"actor": self.actor}

    def optimizers(self):
        return {"actor": self.opt}

    def update(self, batch: Batch) -> dict[str, float]:
        loss = -self.actor.log_prob(batch.obs, batch.act).mean()
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.counters["updates"] += 1
        return {"loss": loss.item()}
