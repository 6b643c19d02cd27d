"""Acquisition functions: how informative asking about a pair would be. Pure array maths.

Inputs are posterior samples of snippet returns: ``ret_a`` and ``ret_b`` of shape ``(S, P)``,
row ``s`` the returns of the ``P`` pairs' snippets A and B under posterior sample ``s`` (an
ensemble member or an MC-dropout mask). No network runs here.

* Disagreement (the paper's ``*-dis``): ``p (1 - p)`` where ``p`` is the fraction of samples
  voting that A is better (a tie counts as half a vote). Largest (1/4) when the samples split
  evenly.
* Information gain (``*-info``, the paper's appendix, after Houlsby et al. 2011): the mutual
  information between the answer ``Y`` and the reward parameters,
  ``I = H(mean_s p_s) - mean_s H(p_s)``, with each sample's Bradley-Terry probability
  ``p_s = P(A > B) = exp(beta R_A) / (exp(beta R_A) + exp(beta R_B)) = sigmoid(beta (R_A - R_B))``
  and the binary entropy ``H`` in nats (at most ``log 2``). High when the samples are each
  confident but disagree with each other.

``beta`` is the Bradley-Terry temperature. oprl's default (``oprl query --acq-beta``) is the
model's own ``config.beta`` = 1: the likelihood the model is trained with
(``sigmoid(R_A - R_B)``). The paper's public code uses 10 (``--acq-beta 10``); the two are
measured side by side in PAPER_DIFFERENCES.md, row 1.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from oprl_cli.errors import OprlError
from oprl_cli.registry import Registry

#: Bradley-Terry temperature of the paper's public code for information gain
PAPER_BETA = 10.0


def _as2d(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    return a[None, :] if a.ndim == 1 else a


def bt_probs(ret_a, ret_b, beta: float = 1.0) -> np.ndarray:
    """``(S, P)`` Bradley-Terry probability that A is preferred, per posterior sample.

    ``sigmoid(beta (R_A - R_B))`` computed as ``(1 + tanh(x / 2)) / 2``: no overflow for any
    return difference.
    """
    x = np.float32(beta) * (_as2d(ret_a) - _as2d(ret_b))
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def _votes(a: np.ndarray, b: np.ndarray, axis: int) -> np.ndarray:
    n = a.shape[axis]
    return (np.count_nonzero(a > b, axis=axis) + 0.5 * np.count_nonzero(a == b, axis=axis)) / n


def vote_fraction(ret_a, ret_b) -> np.ndarray:
    """``(P,)`` fraction of posterior samples voting A better (ties count half)."""
    return _votes(_as2d(ret_a), _as2d(ret_b), 0)


def disagreement(ret_a, ret_b) -> np.ndarray:
    """``(P,)`` ``p (1 - p)`` with ``p`` the fraction of samples voting A better."""
    p = vote_fraction(ret_a, ret_b)
    return (p * (1.0 - p)).astype(np.float32)


def binary_entropy(p) -> np.ndarray:
    """Entropy in nats of a Bernoulli(``p``); 0 at ``p`` = 0 or 1."""
    p = np.asarray(p)
    q = 1.0 - p
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log(p), 0.0) + np.where(q > 0, q * np.log(q), 0.0))
    return h


def _info(x: np.ndarray, axis: int) -> np.ndarray:
    """Information gain from Bradley-Terry logits ``x = beta (R_A - R_B)`` (float32, modified
    in place), samples along ``axis``.

    Per sample, with ``e = exp(-|x|)``: ``sigmoid(-|x|) = e / (1 + e)``, ``p = sigmoid(x)``
    and the entropy ``H(sigmoid(x)) = log(1 + e) + |x| sigmoid(-|x|)``: one ``exp`` and one
    ``log`` per sample, exact and stable for any ``x`` (the naive ``-p log p`` loses everything
    once ``p`` rounds to 1).
    """
    ax = np.abs(x)
    e = np.exp(-ax)
    d = e + np.float32(1.0)
    sig_neg = e / d
    h = np.log(d)
    h += ax * sig_neg
    p = np.where(x >= 0, np.float32(1.0) - sig_neg, sig_neg)
    return np.maximum(binary_entropy(p.mean(axis=axis)) - h.mean(axis=axis), 0.0)


def info_gain(ret_a, ret_b, beta: float = 1.0) -> np.ndarray:
    """``(P,)`` information gain ``H(mean_s p_s) - mean_s H(p_s)`` in nats (>= 0)."""
    x = _as2d(ret_a) - _as2d(ret_b)
    x *= np.float32(beta)
    return _info(x, 0).astype(np.float32)


def score_pairs(returns: np.ndarray, pairs: np.ndarray, measure: str, beta: float = 1.0,
                chunk: int = 8192) -> np.ndarray:
    """Score candidate pairs from per-sample snippet returns.

    ``returns``: ``(S, n_snippets)``; ``pairs``: ``(P, 2)`` snippet indices (A, B);
    ``measure``: ``"dis"`` or ``"info"``. Works on the transposed returns (one contiguous row
    of ``S`` samples per snippet) in chunks of ``chunk`` pairs, so every temporary stays in
    cache: several million pairs per second for 7 samples.
    """
    if measure not in ("dis", "info"):
        raise ValueError(f"unknown measure {measure!r}")
    rt = np.ascontiguousarray(np.asarray(returns, dtype=np.float32).T)  # (n_snippets, S)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    out = np.empty(pairs.shape[0], np.float32)
    b = np.float32(beta)
    for s in range(0, pairs.shape[0], chunk):
        pr = pairs[s:s + chunk]
        a = rt[pr[:, 0]]
        if measure == "dis":
            p = _votes(a, rt[pr[:, 1]], 1)
            out[s:s + chunk] = p * (1.0 - p)
        else:
            a -= rt[pr[:, 1]]
            if b != 1:
                a *= b
            out[s:s + chunk] = _info(a, 1)
    return out


def snippet_returns(state_rewards: np.ndarray, rows: np.ndarray, starts: np.ndarray,
                    length: int) -> np.ndarray:
    """Returns of snippets from per-state rewards by prefix sums.

    ``rows``: sorted unique dataset rows ``(U,)`` that ``state_rewards`` ``(S, U)`` belongs
    to, containing every row of every snippet; ``starts``: ``(n,)`` snippet starts. Each
    snippet's rows are consecutive in ``rows``, so its return is a difference of two prefix
    sums: ``O(S (U + n))`` whatever the snippet length, and overlapping snippets share work.
    """
    r = np.asarray(state_rewards, dtype=np.float64)
    c = np.zeros((r.shape[0], r.shape[1] + 1), np.float64)
    np.cumsum(r, axis=1, out=c[:, 1:])
    pos = np.searchsorted(rows, np.asarray(starts, np.int64))
    return (c[:, pos + int(length)] - c[:, pos]).astype(np.float32)


# ---- the registry: name, posterior kind, score ------------------------------------------------

ScoreFn = Callable[[np.ndarray, np.ndarray, float], np.ndarray]

#: posterior kinds a reward model offers (:data:`oprl_cli.reward.model.KINDS`)
POSTERIORS = ("ensemble", "dropout")


@dataclass(frozen=True)
class Acquisition:
    """One acquisition function.

    ``posterior``: the reward model kind whose posterior samples it scores (``"ensemble"`` or
    ``"dropout"``), or None for one that needs no model (``random``: pairs ranked by a seeded
    uniform key). ``score(ret_a, ret_b, beta) -> (P,)``: the score of ``P`` pairs from the
    ``(S, P)`` posterior-sample returns of their snippets A and B (higher = ask sooner).
    ``measure``: the built-ins' name for the fused fast path of :func:`score_pairs`.
    """

    name: str
    posterior: str | None
    score: ScoreFn | None = None
    description: str = ""
    measure: str | None = None

    def __post_init__(self):
        if self.posterior is not None and self.posterior not in POSTERIORS:
            raise ValueError(f"acquisition '{self.name}': posterior must be one of "
                             f"{', '.join(POSTERIORS)} or None, not {self.posterior!r}")
        if self.posterior is not None and self.score is None and self.measure is None:
            raise ValueError(f"acquisition '{self.name}' needs a score function")

    @property
    def needs_model(self) -> bool:
        return self.posterior is not None

    def score_pairs(self, returns: np.ndarray, pairs: np.ndarray, beta: float = 1.0,
                    chunk: int = 8192) -> np.ndarray:
        """``(P,)`` scores of ``pairs`` from ``(S, n_snippets)`` returns (see
        :func:`score_pairs`)."""
        if self.measure is not None:
            return score_pairs(returns, pairs, self.measure, beta, chunk)
        r = np.asarray(returns, dtype=np.float32)
        pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        out = np.empty(pairs.shape[0], np.float32)
        for s in range(0, pairs.shape[0], chunk):
            pr = pairs[s:s + chunk]
            v = np.asarray(self.score(r[:, pr[:, 0]], r[:, pr[:, 1]], float(beta)),
                           dtype=np.float32).reshape(-1)
            if v.shape[0] != pr.shape[0]:
                raise OprlError(f"acquisition '{self.name}': its score gave {v.shape[0]} values "
                                f"for {pr.shape[0]} pairs")
            out[s:s + chunk] = v
        return out


def _adapt(name: str, obj) -> Acquisition:
    if isinstance(obj, Acquisition):
        return obj if obj.name == name else replace(obj, name=name)
    raise TypeError(f"expected an oprl_cli.reward.acquisition.Acquisition, got "
                    f"{type(obj).__name__}")


def _builtins() -> dict[str, Acquisition]:
    def dis(a, b, beta):
        return disagreement(a, b)

    def info(a, b, beta):
        return info_gain(a, b, beta)

    return {a.name: a for a in [
        Acquisition("random", None, None, "uniformly random pairs (no model)"),
        Acquisition("ensem-dis", "ensemble", dis, "disagreement p(1-p) of an ensemble's votes",
                    "dis"),
        Acquisition("ensem-info", "ensemble", info, "information gain H(mean p) - mean H(p) of "
                    "an ensemble", "info"),
        Acquisition("drop-dis", "dropout", dis, "disagreement of MC-dropout samples' votes",
                    "dis"),
        Acquisition("drop-info", "dropout", info, "information gain of MC-dropout samples",
                    "info"),
    ]}


#: name -> :class:`Acquisition` (built-ins, then the ``oprl.acquisitions`` entry points)
ACQUISITION_REGISTRY = Registry("acquisition", "oprl.acquisitions", _builtins(), _adapt)


def get_acquisition(name: str) -> Acquisition:
    """The acquisition called ``name``; OprlError listing the names when unknown."""
    return ACQUISITION_REGISTRY.get(name)
