"""Reward learning: Bradley-Terry reward models (ensemble / MC dropout), their fitting, the
candidate pool, acquisition functions, query selection, simulated teachers and the pieces of
the active loop.

* :mod:`oprl_cli.reward.model` -- :class:`~oprl_cli.reward.model.RewardConfig`,
  :class:`~oprl_cli.reward.model.RewardModel`, ``load_reward_model``, ``save_reward_model``;
* :mod:`oprl_cli.reward.fit` -- ``fit_reward``, pairs from labels, held-out accuracy;
* :mod:`oprl_cli.reward.pool` -- candidate snippets and pairs;
* :mod:`oprl_cli.reward.acquisition` -- acquisition functions and their registry;
* :mod:`oprl_cli.reward.select` -- scoring a pool's pairs, the anytime search;
* :mod:`oprl_cli.reward.teachers` -- simulated teachers;
* :mod:`oprl_cli.reward.loop` -- which model scores a round, the loop's settings.
"""
