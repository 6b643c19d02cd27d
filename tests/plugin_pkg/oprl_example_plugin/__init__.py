"""An example oprl plugin: a task reward and an acquisition function (the algorithm is in
:mod:`oprl_example_plugin.algo`, imported only when ``--algo mean-action`` is used)."""

from __future__ import annotations

import numpy as np

from oprl_cli.reward.acquisition import Acquisition


def upper_half(obs, actions, next_obs, meta):
    """1 when the first observation coordinate is positive after the step (Pendulum: the
    pole above the horizontal)."""
    return (np.asarray(next_obs)[:, 0] > 0).astype(np.float32)


def return_gap_std(ret_a, ret_b, beta):
    """Spread over the posterior samples of the return difference R_A - R_B."""
    return np.std(np.asarray(ret_a) - np.asarray(ret_b), axis=0)


#: ask where the ensemble members disagree most about how much better A is than B
ENSEMBLE_STD = Acquisition("ensem-std", "ensemble", return_gap_std,
                           "standard deviation of R_A - R_B over the ensemble members")
