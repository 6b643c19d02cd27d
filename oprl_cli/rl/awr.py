"""Advantage-Weighted Regression (Peng et al. 2019), offline, as in the OPRL paper's code.

One *iteration* (the training unit; ``--iterations``, paper: 400 for maze2d and hopper, 1,000 for
halfcheetah):

1. evaluate the critic on every state of the dataset and compute TD(lambda) returns ``G`` of
   every transition, per episode (:func:`~oprl_cli.rl.data.td_lambda_returns`);
2. ``critic_steps`` SGD steps regressing ``V(s)`` on ``G`` (the critic predicts values in units
   of ``1 / (1 - discount)``, as the original code's value normaliser does);
3. evaluate the critic again, recompute ``G``; advantages ``A = G - V(s)`` are standardised over
   the dataset and turned into weights ``w = min(exp(A / temperature), weight_clip)``;
4. ``actor_steps`` SGD steps on ``-mean(w * log pi(a | s))`` plus the action-bound penalty.

Steps 3-4 of iteration k and step 2 of iteration k+1 depend only on the critic of step 2 of
iteration k: the fast path (:class:`~oprl_cli.rl.awr_batched.AWREngine`, used by the training
driver; the code below is its autograd reference) runs them side by side. Each phase draws its
batches from its own :class:`torch.Generator` (``critic_gen``, ``actor_gen``, seeded from the
run's seed), one ``(steps, batch)`` draw per phase, so the order of the phases cannot change
the data, and a run trained in a batch of K draws what it draws alone.

Step 3's critic is the one step 1 of the next iteration uses, so each iteration evaluates it
over the dataset once. The actor is a Gaussian with a fixed standard deviation (``action_std``,
in normalised action units) and a ReLU MLP mean; for a discrete action space a categorical
policy with the same trunk. Batches are drawn uniformly with replacement (the original code
shuffles and cycles; in expectation the same).

``counters`` track ``critic_iters`` and ``actor_iters``: after an iteration of the fast path
the critic is usually one phase ahead (its next phase ran beside the actor's), which a
checkpoint records so that a resumed run continues exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from oprl_cli.device import cpu_draw
from oprl_cli.rl.base import Algorithm
from oprl_cli.rl.data import Batch, Normalization, ReplayBuffer, Spaces, td_lambda_returns
from oprl_cli.rl.nets import Actor, ActorConfig, gaussian_log_prob, mlp


@dataclass
class AWRConfig:
    """AWR hyperparameters; defaults are those of the paper's public code."""

    actor_hidden: tuple[int, ...] = (128, 64)  # actor MLP
    critic_hidden: tuple[int, ...] = (128, 64)  # value MLP
    actor_lr: float = 5e-5  # SGD with momentum
    actor_momentum: float = 0.9
    critic_lr: float = 0.01  # SGD with momentum
    critic_momentum: float = 0.9
    actor_steps: int = 1000  # actor updates per iteration
    critic_steps: int = 500  # critic updates per iteration
    batch_size: int = 256
    discount: float = 0.99
    td_lambda: float = 0.95
    temperature: float = 1.0  # of the (standardised) advantage in exp(A / temperature)
    weight_clip: float = 20.0  # max advantage weight
    action_std: float = 0.2  # fixed std of the Gaussian policy, normalised action units
    actor_init_scale: float = 0.01  # U(-s, s) init of the actor's output layer
    bound_loss_weight: float = 10.0  # penalty on means outside the action bounds
    normalize_advantages: bool = True  # standardise A over the dataset before exp()
    normalize_obs: bool = True  # standardise states with the whole dataset's mean and std
    recent_transitions: int = 0  # train on only the last N transitions (whole episodes); 0 = all.
    #   The paper's code filled a 50,000-transition ring buffer with the dataset in order, so it
    #   trained on about the last 50,000 (its normaliser still saw every state): 50000 mimics it.
    value_chunk: int = 2048  # rows per critic evaluation over the dataset (cache-sized: fastest)


# ---- pure losses -----------------------------------------------------------------------------

def critic_loss(v_norm: torch.Tensor, target: torch.Tensor, discount: float) -> torch.Tensor:
    """0.5 * MSE between the normalised critic output and the normalised target."""
    return 0.5 * (target * (1.0 - discount) - v_norm).pow(2).mean()


def advantage_weights(adv: np.ndarray, temperature: float, clip: float,
                      normalize: bool = True) -> np.ndarray:
    """``min(exp(A' / temperature), clip)`` with A' the standardised advantage."""
    a = np.asarray(adv, np.float64)
    if normalize:
        a = (a - a.mean()) / (a.std() + 1e-5)
    return np.minimum(np.exp(np.minimum(a / temperature, 50.0)), clip).astype(np.float32)


def actor_loss(logp: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return -(weight * logp).mean()


def bound_loss(mean_n: torch.Tensor) -> torch.Tensor:
    """0.5 * mean squared violation of [-1, 1] by the (normalised) policy mean."""
    viol = torch.clamp(mean_n + 1.0, max=0.0).pow(2) + torch.clamp(mean_n - 1.0, min=0.0).pow(2)
    return 0.5 * viol.sum(-1).mean()


class AWR(Algorithm):
    name = "awr"
    discrete_ok = True
    # the registry reads these (oprl_cli.rl.check_algorithm_class)
    config_class = AWRConfig
    unit = "iteration"  # what one train_unit() is
    default_length = 400  # the paper's maze2d / hopper setting (1,000 for halfcheetah)
    checkpoint_every = 10
    policy_class = Actor

    def __init__(self, config: AWRConfig, spaces: Spaces, norm: Normalization):
        super().__init__(config, spaces, norm)
        c = config
        kind = "categorical" if spaces.discrete else "gaussian"
        self.actor = Actor(ActorConfig(kind, spaces.obs_dim, spaces.act_dim, tuple(c.actor_hidden),
                                       std=None if spaces.discrete else c.action_std,
                                       init_scale=c.actor_init_scale), norm)
        self.critic = mlp(spaces.obs_dim, tuple(c.critic_hidden), 1)
        self.actor_opt = torch.optim.SGD(self.actor.parameters(), lr=c.actor_lr,
                                         momentum=c.actor_momentum, foreach=True)
        self.critic_opt = torch.optim.SGD(self.critic.parameters(), lr=c.critic_lr,
                                          momentum=c.critic_momentum, foreach=True)
        # one generator per phase, from the seeded global generator: the data order of a run
        # is the same alone, in a batch, and with the phases overlapped
        s = torch.randint(0, 2 ** 62, (2,), device="cpu").tolist()
        self.critic_gen = torch.Generator().manual_seed(int(s[0]))
        self.actor_gen = torch.Generator().manual_seed(int(s[1]))
        self.counters.update(critic_iters=0, actor_iters=0)
        self._vg: tuple[np.ndarray, np.ndarray] | None = None  # (V, G) of the current critic
        self._engine = None  # the fast path (oprl_cli.rl.awr_batched.AWREngine), built on first use
        self.total_units: int | None = None  # set by the driver: no critic phase past the end
        self.use_engine = True  # False: the autograd reference below

    def modules(self) -> dict[str, nn.Module]:
        return {"actor": self.actor, "critic": self.critic}

    def optimizers(self):
        return {"actor": self.actor_opt, "critic": self.critic_opt}

    def state_dict(self) -> dict:
        if self._engine is not None:
            self._engine.sync_optimizers()
        sd = super().state_dict()
        sd["modules"]["rng"] = {"critic_gen": self.critic_gen.get_state(),
                                "actor_gen": self.actor_gen.get_state()}
        return sd

    def load_state_dict(self, sd: dict) -> None:
        super().load_state_dict(sd)
        rng = sd["modules"].get("rng", {})
        for k in ("critic_gen", "actor_gen"):
            if k in rng:
                getattr(self, k).set_state(rng[k].to(torch.uint8))
        self._engine = None
        self._vg = None

    # ---- dataset-wide quantities ----
    @torch.inference_mode()
    def values(self, obs_n: torch.Tensor) -> torch.Tensor:
        """V(s) in reward units for normalised observations, chunked."""
        scale = 1.0 / (1.0 - self.config.discount)
        n = obs_n.shape[0]
        out = torch.empty(n, device=obs_n.device)
        ch = self.config.value_chunk
        for i in range(0, n, ch):
            out[i:i + ch] = self.critic(obs_n[i:i + ch]).squeeze(-1)
        return out * scale

    def returns(self, buffer: ReplayBuffer) -> tuple[np.ndarray, np.ndarray]:
        """(V(s_t), TD(lambda) return G_t) of every transition under the current critic."""
        v = self.values(buffer.obs).cpu().numpy()
        ends = buffer.ends.cpu().numpy()
        if buffer.next_is_shift:
            v_next = np.empty_like(v)
            v_next[:-1] = v[1:]
            e = np.flatnonzero(ends)
            rows = torch.from_numpy(e).to(buffer.next_obs.device)
            v_next[e] = self.values(buffer.next_obs[rows]).cpu().numpy()
        else:
            v_next = self.values(buffer.next_obs).cpu().numpy()
        g = td_lambda_returns(buffer.rew.cpu().numpy(), v_next, ends,
                              buffer.done.cpu().numpy().astype(bool), self.config.discount,
                              self.config.td_lambda)
        return v, g

    # ---- updates ----
    def update_critic(self, batch: Batch) -> float:
        v = self.critic(batch.obs).squeeze(-1)
        loss = critic_loss(v, batch.target, self.config.discount)
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        return loss.item()

    def update_actor(self, batch: Batch) -> float:
        if self.spaces.discrete:
            loss = actor_loss(self.actor.log_prob(batch.obs, batch.act), batch.weight)
        else:
            mu, log_std = self.actor.gaussian_params(batch.obs)
            loss = actor_loss(gaussian_log_prob(mu, log_std, batch.act), batch.weight)
            if self.config.bound_loss_weight:
                loss = loss + self.config.bound_loss_weight * bound_loss(mu)
        self.actor_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.actor_opt.step()
        return loss.item()

    def update(self, batch: Batch) -> dict[str, float]:
        """One critic and one actor step on a batch carrying ``target`` and ``weight``."""
        self.counters["updates"] += 1
        return {"critic_loss": self.update_critic(batch), "actor_loss": self.update_actor(batch)}

    def prepare(self, buffer: ReplayBuffer) -> None:
        self._vg = None
        if self._engine is not None:
            self._engine.close()
        self._engine = None

    def finish(self) -> None:
        if self._engine is not None:
            self._engine.close()  # its worker process; a later train_unit starts another

    def _draw(self, gen: torch.Generator, buffer: ReplayBuffer, steps: int) -> torch.Tensor:
        """(steps, batch_size) indices of one phase, from that phase's (CPU) generator."""
        return cpu_draw(torch.randint, 0, len(buffer), (steps, self.config.batch_size),
                        generator=gen, device=buffer.obs.device)

    def train_unit(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One AWR iteration (see the module docstring)."""
        from oprl_cli.rl.awr_batched import AWREngine, supports

        if self.use_engine and supports(self):
            if self._engine is None:
                self._engine = AWREngine([self], [buffer])
            return self._engine.train_unit(self.total_units)[0]
        return self.train_unit_reference(buffer)

    def train_unit_reference(self, buffer: ReplayBuffer) -> dict[str, float]:
        """One AWR iteration with autograd and torch's SGD, the phases in sequence."""
        c = self.config
        if self._vg is None:
            self._vg = self.returns(buffer)
        cnt = self.counters
        if cnt["critic_iters"] == cnt["actor_iters"]:  # else a checkpoint's critic is ahead
            targets = torch.from_numpy(self._vg[1].astype(np.float32)).to(buffer.obs.device)
            closs = 0.0
            for idx in self._draw(self.critic_gen, buffer, c.critic_steps):
                obs = buffer.obs.index_select(0, idx)
                v = self.critic(obs).squeeze(-1)
                loss = critic_loss(v, targets.index_select(0, idx), c.discount)
                self.critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                self.critic_opt.step()
                closs += loss.item()
            cnt["critic_loss_ahead"] = closs / max(c.critic_steps, 1)
            cnt["critic_iters"] += 1
            self._vg = self.returns(buffer)
        v, g = self._vg
        adv = g - v
        w = advantage_weights(adv, c.temperature, c.weight_clip, c.normalize_advantages)
        weights = torch.from_numpy(w).to(buffer.obs.device)
        aloss = 0.0
        for idx in self._draw(self.actor_gen, buffer, c.actor_steps):
            batch = Batch(buffer.obs.index_select(0, idx), buffer.act.index_select(0, idx),
                          None, None, None,  # type: ignore[arg-type]  (the actor needs no more)
                          weight=weights.index_select(0, idx))
            aloss += self.update_actor(batch)
        cnt["actor_iters"] += 1
        cnt["updates"] += c.critic_steps + c.actor_steps
        return {"critic_loss": float(cnt.pop("critic_loss_ahead", 0.0)),
                "actor_loss": aloss / max(c.actor_steps, 1),
                "value": float(v.mean()), "adv_std": float(adv.std()),
                "w_mean": float(w.mean()), "w_max": float(w.max())}
