"""Reward learning: Bradley-Terry reward models (ensemble / MC dropout) and their fitting.

``from oprl_cli.reward import RewardConfig, RewardModel, fit_reward, load_reward_model``.
"""

from oprl_cli.reward.fit import (fit_reward, labels_to_pairs, pair_accuracy, snippet_returns,
                                 true_returns)
from oprl_cli.reward.model import (RewardConfig, RewardModel, load_reward_model,
                                   random_reward_model, save_reward_model)

__all__ = ["RewardConfig", "RewardModel", "fit_reward", "labels_to_pairs", "load_reward_model",
           "pair_accuracy", "random_reward_model", "save_reward_model", "snippet_returns",
           "true_returns"]
