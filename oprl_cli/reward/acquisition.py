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

Beyond the paper (each with its source in its function's docstring):

* Soft disagreement (``*-soft``, B-Pref, Lee, Smith & Abbeel 2021): the standard deviation over
  posterior samples of the Bradley-Terry probability ``p_s``. Continuous, so it rarely ties,
  unlike the hard vote's ``p (1 - p)``, which with 7 members takes only the values 0, 6/49,
  10/49 and 12/49. It is also the secondary score of ``--tie-break soft``.
* Predictive entropy (``*-ent``): ``H(mean_s p_s)``, the entropy of the posterior-mean
  preference probability (the "max entropy" acquisition of Gal, Islam & Ghahramani 2017;
  PEBBLE's and B-Pref's entropy sampling, Lee et al. 2021).
* Batch-diverse selection (``*-kcenter``): soft disagreement for the score, then greedy
  k-centre over snippet-feature embeddings of the top-scored candidates, the labelled pairs
  being the initial centres (the core-set selection of Sener & Savarese 2018, as B-Pref's
  ``kcenter_disagree`` sampling uses it); :func:`kcenter_greedy`.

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


def soft_disagreement(ret_a, ret_b, beta: float = 1.0) -> np.ndarray:
    """``(P,)`` standard deviation over posterior samples of the Bradley-Terry probability
    ``p_s = sigmoid(beta (R_A - R_B))`` (population std, at most 1/2).

    B-Pref's "disagreement" sampling (Lee, Smith & Abbeel, "B-Pref: Benchmarking
    Preference-Based Reinforcement Learning", NeurIPS Datasets and Benchmarks 2021; also
    PEBBLE, Lee et al. ICML 2021): the ensemble members' soft preference probabilities, where
    the paper's ``*-dis`` counts their hard votes.
    """
    p = bt_probs(ret_a, ret_b, beta)
    return p.std(axis=0).astype(np.float32)


def predictive_entropy(ret_a, ret_b, beta: float = 1.0) -> np.ndarray:
    """``(P,)`` entropy in nats of the posterior-mean preference probability,
    ``H(mean_s p_s)`` (at most ``log 2``).

    The "max entropy" acquisition (Shannon 1948; Gal, Islam & Ghahramani, "Deep Bayesian Active
    Learning with Image Data", ICML 2017), PEBBLE's / B-Pref's entropy sampling of preference
    queries (Lee et al. 2021). It is the first term of the information gain: high when the
    model as a whole cannot call the pair, whether or not its samples disagree.
    """
    return binary_entropy(bt_probs(ret_a, ret_b, beta).mean(axis=0)).astype(np.float32)


def _soft_rows(x: np.ndarray, axis: int) -> np.ndarray:
    """Soft disagreement from logits ``x = beta (R_A - R_B)``, samples along ``axis``."""
    p = 0.5 * (1.0 + np.tanh(0.5 * x))
    return p.std(axis=axis)


def _ent_rows(x: np.ndarray, axis: int) -> np.ndarray:
    p = 0.5 * (1.0 + np.tanh(0.5 * x))
    return binary_entropy(p.mean(axis=axis))


#: measures :func:`score_pairs` computes on its fused path
MEASURES = ("dis", "info", "soft", "ent")


def kcenter_greedy(features: np.ndarray, k: int, centres: np.ndarray | None = None
                   ) -> np.ndarray:
    """Indices of ``k`` rows of ``features`` ``(M, D)`` chosen by greedy k-centre.

    Each step takes the row farthest (Euclidean) from its nearest centre, then makes it a
    centre; ``centres`` ``(C, D)`` are the initial centres (the labelled pairs), and without
    any the first choice is row 0 (the best-scored candidate). Sener & Savarese, "Active
    Learning for Convolutional Neural Networks: A Core-Set Approach", ICLR 2018 (its greedy
    2-approximation); B-Pref's ``kcenter_disagree`` sampling applies it to the top-scored
    preference queries. Ties go to the lower index (the better-scored candidate).
    """
    f = np.asarray(features, np.float64)
    M = f.shape[0]
    k = min(int(k), M)
    if k <= 0:
        return np.zeros(0, np.int64)
    if centres is not None and len(centres):
        c = np.asarray(centres, np.float64)
        d = np.min(((f[:, None, :] - c[None, :, :]) ** 2).sum(-1), axis=1)
        first = int(np.argmax(d))
    else:
        d = np.full(M, np.inf)
        first = 0
    chosen = [first]
    d = np.minimum(d, ((f - f[first]) ** 2).sum(-1))
    while len(chosen) < k:
        d[chosen] = -1.0
        i = int(np.argmax(d))
        chosen.append(i)
        d = np.minimum(d, ((f - f[i]) ** 2).sum(-1))
    return np.asarray(chosen, np.int64)


def score_pairs(returns: np.ndarray, pairs: np.ndarray, measure: str, beta: float = 1.0,
                chunk: int = 8192) -> np.ndarray:
    """Score candidate pairs from per-sample snippet returns.

    ``returns``: ``(S, n_snippets)``; ``pairs``: ``(P, 2)`` snippet indices (A, B);
    ``measure``: one of :data:`MEASURES`. Works on the transposed returns (one contiguous row
    of ``S`` samples per snippet) in chunks of ``chunk`` pairs, so every temporary stays in
    cache: several million pairs per second for 7 samples.
    """
    if measure not in MEASURES:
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
            fn = {"info": _info, "soft": _soft_rows, "ent": _ent_rows}[measure]
            out[s:s + chunk] = fn(a, 1)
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
#: how a batch is taken from the ranked candidates
SELECTIONS = ("top", "kcenter")
#: B-Pref's ``large_batch``: k-centre picks ``k`` of the ``KCENTER_POOL * k`` best candidates
KCENTER_POOL = 10


@dataclass(frozen=True)
class Acquisition:
    """One acquisition function.

    ``posterior``: the reward model kind whose posterior samples it scores (``"ensemble"`` or
    ``"dropout"``), or None for one that needs no model (``random``: pairs ranked by a seeded
    uniform key). ``score(ret_a, ret_b, beta) -> (P,)``: the score of ``P`` pairs from the
    ``(S, P)`` posterior-sample returns of their snippets A and B (higher = ask sooner).
    ``measure``: the built-ins' name for the fused fast path of :func:`score_pairs`.
    ``select``: how a batch is taken from the ranking: ``"top"`` (the best-scored pairs without
    shared snippets) or ``"kcenter"`` (greedy k-centre over the top-scored candidates'
    snippet features, :func:`kcenter_greedy`). ``phrase``: how the pairs were chosen, in
    plain words for a labeller (the terminal prompt's and the page's header); empty: "chosen
    by NAME".
    """

    name: str
    posterior: str | None
    score: ScoreFn | None = None
    description: str = ""
    measure: str | None = None
    select: str = "top"
    phrase: str = ""

    def __post_init__(self):
        if self.select not in SELECTIONS:
            raise ValueError(f"acquisition '{self.name}': select must be one of "
                             f"{', '.join(SELECTIONS)}, not {self.select!r}")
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

    def soft(a, b, beta):
        return soft_disagreement(a, b, beta)

    def ent(a, b, beta):
        return predictive_entropy(a, b, beta)

    kc = (f"greedy k-centre (Sener & Savarese 2018) on snippet features among the "
          f"{KCENTER_POOL}k best by soft disagreement, labelled pairs as centres (B-Pref)")

    return {a.name: a for a in [
        Acquisition("random", None, None, "uniformly random pairs (no model)",
                    phrase="picked at random"),
        Acquisition("ensem-dis", "ensemble", dis, "disagreement p(1-p) of an ensemble's votes",
                    "dis", phrase="chosen where the reward models disagree most"),
        Acquisition("ensem-info", "ensemble", info, "information gain H(mean p) - mean H(p) of "
                    "an ensemble", "info", phrase="chosen to teach the reward models the most"),
        Acquisition("drop-dis", "dropout", dis, "disagreement of MC-dropout samples' votes",
                    "dis", phrase="chosen where the reward model is least sure"),
        Acquisition("drop-info", "dropout", info, "information gain of MC-dropout samples",
                    "info", phrase="chosen to teach the reward model the most"),
        Acquisition("ensem-soft", "ensemble", soft, "soft disagreement: std of the members' "
                    "Bradley-Terry probabilities (B-Pref, Lee et al. 2021)", "soft",
                    phrase="chosen where the reward models' odds differ most"),
        Acquisition("ensem-ent", "ensemble", ent, "predictive entropy H(mean p) of an ensemble "
                    "(Gal et al. 2017; PEBBLE's entropy sampling)", "ent",
                    phrase="chosen where the reward models are least sure together"),
        Acquisition("ensem-kcenter", "ensemble", soft, "ensemble: " + kc, "soft", "kcenter",
                    phrase="chosen where the reward models differ, spread over the data"),
        Acquisition("drop-soft", "dropout", soft, "soft disagreement of MC-dropout samples",
                    "soft", phrase="chosen where the reward model's odds vary most"),
        Acquisition("drop-ent", "dropout", ent, "predictive entropy of MC-dropout samples",
                    "ent", phrase="chosen where the reward model is least sure overall"),
        Acquisition("drop-kcenter", "dropout", soft, "MC dropout: " + kc, "soft", "kcenter",
                    phrase="chosen where the reward model is unsure, spread over the data"),
    ]}


#: name -> :class:`Acquisition` (built-ins, then the ``oprl.acquisitions`` entry points)
ACQUISITION_REGISTRY = Registry("acquisition", "oprl.acquisitions", _builtins(), _adapt)


def get_acquisition(name: str) -> Acquisition:
    """The acquisition called ``name``; OprlError listing the names when unknown."""
    return ACQUISITION_REGISTRY.get(name)
