"""Fitting a Bradley-Terry reward model to labelled snippet pairs (T-REX / OPRL style).

Likelihood of one label: ``P(A > B) = sigmoid(R(A) - R(B))`` with ``R`` the sum of per-state
rewards over the snippet; loss = binary cross-entropy against the label (1 A better, 0 B better,
0.5 equal; skipped labels are dropped). Every ensemble member is trained *at the same time*:
the stacked weights ``(M, in, out)`` go through one batched forward/backward per step
(``torch.baddbmm``), while each member draws its own permutation of the labelled pairs every
epoch (and, with ``bootstrap``, its own resample of them). Adam is elementwise, so one Adam over
the stacked tensors is exactly ``M`` independent Adams. Dropout models use one mask per pair on
the last hidden layer (the same mask for all states of both snippets: the pair's likelihood
under one sampled reward function, as MC-dropout prediction uses it).

Only the rows the labelled snippets touch are gathered from the dataset (once per fit), so a
warm-started 1-epoch refit on 15 pairs costs milliseconds of tensor work whatever the dataset's
size.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from oprl_cli.checks import check_model_fits
from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.dataset import dataset_sha256
from oprl_cli.formats.labels import LABEL_NAMES
from oprl_cli.reward.model import RewardConfig, RewardModel, configure_threads, mlp_hidden

#: label codes (same values as oprl_cli.formats.labels)
LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP = 0, 1, 2, -1

#: Adam implementation: "fused" (one kernel over each tensor; fastest on CPU in torch >= 2.4)
_ADAM_KW: dict = {"fused": True}

#: config fields that define the networks (taken from ``init`` when warm-starting)
ARCH_FIELDS = ("kind", "members", "hidden", "use_actions", "dropout", "normalize")


# ---- labels -> index arrays ----------------------------------------------------------------------

def _dataset_sha(dataset) -> str | None:
    src = getattr(dataset, "source", "") or ""
    if not src:
        return None
    try:
        return dataset_sha256(src)
    except (OprlError, OSError):
        return None


def check_labels_dataset(dataset, labels, labels_path: str | None = None) -> None:
    """FormatError when the labels were given on another dataset (by SHA-256).

    A dataset built in memory (no ``source``) cannot be hashed and is not checked."""
    want = getattr(labels, "dataset_sha256", None)
    have = _dataset_sha(dataset)
    if want and have and want != have:
        raise FormatError(labels_path or getattr(labels, "source", None) or "labels",
                          f"labels are for another dataset ({getattr(labels, 'dataset', '?')}, "
                          f"sha256 {want[:12]}), not {dataset.source} (sha256 {have[:12]})",
                          "pass the dataset the labels were given on (--dataset)")


def labels_to_pairs(dataset, labels, where: str | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Row indices of every answered pair and its target.

    Returns ``idx_a (N, L)``, ``idx_b (N, L)`` int64 absolute dataset rows and ``target (N,)``
    float32 (1.0 A better, 0.0 B better, 0.5 equal); skipped labels are dropped. When pairs have
    different lengths, ``L`` is the longest and shorter snippets are padded with ``-1``.
    """
    where = where or getattr(labels, "source", None) or "labels"
    lab = np.asarray(labels.label).astype(np.int64).reshape(-1)
    sa = np.asarray(labels.start_a, np.int64).reshape(-1)
    sb = np.asarray(labels.start_b, np.int64).reshape(-1)
    ln = np.asarray(labels.length, np.int64).reshape(-1)
    if not (lab.shape == sa.shape == sb.shape == ln.shape):
        raise FormatError(where, "label, start_a, start_b and length differ in length",
                          "the labels file is inconsistent; re-create it")
    bad = ~np.isin(lab, (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP))
    if bad.any():
        raise FormatError(where, f"has label value {int(lab[bad][0])}; labels are 0 (A), 1 (B), "
                          "2 (equal) or -1 (skipped)", "fix or re-create the labels file")
    keep = lab != LABEL_SKIP
    lab, sa, sb, ln = lab[keep], sa[keep], sb[keep], ln[keep]
    T = len(dataset)
    if ln.size and ln.min() < 1:
        raise FormatError(where, f"has a snippet of length {int(ln.min())}",
                          "snippet lengths must be positive")
    for name, s in (("start_a", sa), ("start_b", sb)):
        out = (s < 0) | (s + ln > T)
        if out.any():
            i = int(np.flatnonzero(out)[0])
            raise FormatError(where, f"{name} row {int(s[i])} + length {int(ln[i])} lies outside "
                              f"the dataset ({T} rows)", "pass the dataset the labels were "
                              "given on (--dataset)")
    L = int(ln.max()) if ln.size else 0
    ar = np.arange(L, dtype=np.int64)
    idx_a = sa[:, None] + ar[None, :]
    idx_b = sb[:, None] + ar[None, :]
    pad = ar[None, :] >= ln[:, None]
    idx_a[pad] = -1
    idx_b[pad] = -1
    target = np.where(lab == LABEL_A, 1.0, np.where(lab == LABEL_B, 0.0, 0.5)).astype(np.float32)
    return idx_a, idx_b, target


def snippet_rows(starts, length) -> np.ndarray:
    """``(K, L)`` row indices of snippets (``length`` scalar or per snippet; -1 pads)."""
    starts = np.asarray(starts, np.int64).reshape(-1)
    ln = np.broadcast_to(np.asarray(length, np.int64).reshape(-1), starts.shape)
    L = int(ln.max()) if ln.size else 0
    ar = np.arange(L, dtype=np.int64)
    idx = starts[:, None] + ar[None, :]
    idx[ar[None, :] >= ln[:, None]] = -1
    return idx


# ---- returns and accuracy ------------------------------------------------------------------------

def _gather_inputs(model: RewardModel, dataset, idx: np.ndarray):
    """Model input for the unique rows in ``idx`` and ``idx`` remapped into them (pads -> -1)."""
    flat = idx.reshape(-1)
    valid = flat >= 0
    rows, inv = np.unique(flat[valid], return_inverse=True)
    pos = np.full(flat.shape, -1, np.int64)
    pos[valid] = inv
    acts = dataset.actions[rows] if model.config.use_actions else None
    return dataset.observations[rows], acts, pos.reshape(idx.shape)


def snippet_returns(model: RewardModel, dataset, starts, length, samples: bool = True,
                    seed: int = 0) -> np.ndarray:
    """Predicted returns of snippets: ``(S, K)`` per posterior sample, or ``(K,)`` for the
    posterior mean when ``samples`` is False. Each needed row is evaluated once."""
    idx = snippet_rows(starts, length)
    obs, acts, pos = _gather_inputs(model, dataset, idx)
    r = model.state_rewards(obs, acts, seed=seed) if samples else \
        model.mean_rewards(obs, acts)[None]
    r = np.concatenate([r, np.zeros((r.shape[0], 1), np.float32)], axis=1)  # pad column
    ret = r[:, pos].sum(axis=-1, dtype=np.float64)  # pads index the zero column (-1)
    return ret.astype(np.float32) if samples else ret[0].astype(np.float32)


def true_returns(dataset, starts, length) -> np.ndarray:
    """Ground-truth snippet returns from ``dataset.rewards`` by prefix sums, float64."""
    starts = np.asarray(starts, np.int64).reshape(-1)
    ln = np.broadcast_to(np.asarray(length, np.int64).reshape(-1), starts.shape)
    T = len(dataset.rewards)
    bad = (starts < 0) | (starts + ln > T)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise OprlError(f"snippet at row {int(starts[i])} of length {int(ln[i])} lies outside "
                        f"the dataset ({T} rows)")
    c = np.concatenate([[0.0], np.cumsum(np.asarray(dataset.rewards, np.float64))])
    return c[starts + ln] - c[starts]


def pair_accuracy(model: RewardModel, dataset, starts_a, starts_b, length) -> float:
    """Fraction of pairs the posterior-mean return orders like the ground-truth return.

    Pairs whose true returns are equal are left out; a predicted tie counts as half right.
    NaN when no pair is left."""
    starts_a = np.asarray(starts_a, np.int64).reshape(-1)
    starts_b = np.asarray(starts_b, np.int64).reshape(-1)
    K = starts_a.shape[0]
    ln = np.broadcast_to(np.asarray(length, np.int64).reshape(-1), (K,))
    if K == 0:
        return float("nan")
    gt = true_returns(dataset, starts_a, ln) - true_returns(dataset, starts_b, ln)
    pr = snippet_returns(model, dataset, np.concatenate([starts_a, starts_b]),
                         np.concatenate([ln, ln]), samples=False)
    pd = pr[:K].astype(np.float64) - pr[K:]
    ok = gt != 0
    if not ok.any():
        return float("nan")
    score = np.where(pd[ok] == 0, 0.5, (np.sign(pd[ok]) == np.sign(gt[ok])).astype(float))
    return float(score.mean())


# ---- training ------------------------------------------------------------------------------------

def bt_loss(ret_a, ret_b, target):
    """Bradley-Terry cross-entropy per member: ``(M, b)`` returns, ``(b,)`` target -> ``(M,)``."""
    import torch.nn.functional as F

    logits = ret_a - ret_b
    return F.binary_cross_entropy_with_logits(logits, target.expand_as(logits),
                                              reduction="none").mean(dim=1)


def _effective_config(config: RewardConfig | None, init: RewardModel | None) -> RewardConfig:
    if init is None:
        return (config or RewardConfig()).validate()
    if config is None:
        return init.config
    keep = {f: getattr(init.config, f) for f in ARCH_FIELDS}
    return dataclasses.replace(config, **keep).validate()


def _epochs_so_far(init: RewardModel | None) -> int:
    """Epochs behind a warm-start model (its fits' total; older files: its last fit's)."""
    if init is None:
        return 0
    m = init.metrics or {}
    return int(m.get("epochs_total", m.get("epochs", 0)) or 0)


def label_counts(labels) -> dict:
    """Answers of a labels file by kind: ``total``, ``A``, ``B``, ``equal``, ``skipped``."""
    lab = np.asarray(labels.label)
    out = {"total": int(lab.size)}
    out.update({name: int((lab == code).sum()) for code, name in LABEL_NAMES.items()})
    return out


def fit_reward(dataset, labels, config: RewardConfig | None = None, seed: int = 0,
               init: RewardModel | None = None,
               heldout: tuple | None = None, *, labels_path: str | None = None,
               on_epoch=None, device=None) -> tuple[RewardModel, dict]:
    """Fit a reward model to ``labels`` on ``dataset``; returns ``(model, metrics)``.

    ``init``: warm start from this model (its architecture and input statistics are kept; only
    the training fields of ``config`` are used: ``lr``, ``epochs``, ``batch_size``, ``beta``,
    ``mc_samples``, ``bootstrap``); ``init`` itself is not modified. ``heldout``:
    ``(starts_a, starts_b, length)`` pairs for ``heldout_accuracy`` against the dataset's
    ground-truth rewards. ``on_epoch(epoch, loss)`` is called after each epoch. The same seed
    gives the same model. ``device``: where to train (default: ``init``'s device, else the
    process's, :func:`oprl_cli.device.current_device`); random draws are made on the CPU, so the
    seed means the same on every device.

    Metrics: ``train_loss`` (mean BT loss over members in the last epoch, before the epoch's
    updates finished), ``final_loss`` (after training, on all pairs), ``train_accuracy``
    (posterior mean vs the labels, equal labels left out), ``loss_curve``, ``pairs``,
    ``equal_pairs``, ``epochs``, ``steps``, ``members``, ``fit_s``, ``warm_start`` and, with
    ``heldout``, ``heldout_accuracy`` and ``heldout_pairs``.
    """
    t0 = time.perf_counter()
    configure_threads()
    check_labels_dataset(dataset, labels, labels_path)
    where = labels_path or getattr(labels, "source", None) or "labels"
    idx_a, idx_b, target = labels_to_pairs(dataset, labels, where)
    N = int(target.shape[0])
    if N == 0:
        n_all = int(np.asarray(labels.label).shape[0])
        raise OprlError(f"{where}: holds no usable labels ({n_all} answers, all skipped or none)"
                        "; label some pairs first (oprl label)")
    cfg = _effective_config(config, init)
    model = _start_model(cfg, dataset, init, seed, device)
    pairs = _PairTensors.gather(model, dataset, idx_a, idx_b, target)
    layers, curve, steps = _train_members(model, cfg, pairs, seed, on_epoch)
    model.layers = [(W.detach().clone(), b.detach().squeeze(1).clone()) for W, b in layers]
    metrics = _fit_metrics(model, cfg, pairs, target, labels, init, seed, curve, steps)
    if heldout is not None:
        sa, sb, ln = heldout
        if len(dataset.rewards) and np.asarray(sa).size:
            metrics["heldout_accuracy"] = pair_accuracy(model, dataset, sa, sb, ln)
            metrics["heldout_pairs"] = int(np.asarray(sa).size)
    metrics["fit_s"] = time.perf_counter() - t0
    model.metrics = metrics
    return model, metrics


def _start_model(cfg: RewardConfig, dataset, init: RewardModel | None, seed: int,
                 device) -> RewardModel:
    """The model training starts from: ``init``'s weights and input statistics (shared: the
    fit clones them), or a fresh one with the dataset's input statistics."""
    import torch  # lazy: the reward modules are imported by `oprl --help`, torch is not

    if init is not None:
        check_model_fits(init, dataset, getattr(init, "source", "init model"),
                         fix="warm-start only from a model of this dataset")
        # the fitted tensors are fresh clones (in _train_members), so the init's are shared
        return RewardModel(cfg, init.obs_dim, init.act_dim, init.layers, init.input_mean,
                           init.input_std, init.discrete_actions,
                           device=init.device if device is None else device)
    model = RewardModel.create(cfg, dataset.obs_dim, dataset.act_dim, seed,
                               discrete_actions=dataset.discrete)
    model.to(device)
    if cfg.normalize:
        x = model.features(dataset.observations, dataset.actions if cfg.use_actions else None)
        mean = x.mean(0)
        std = x.std(0)
        std = torch.where(std > 1e-6, std, torch.ones_like(std))
        model.input_mean, model.input_std = mean.to(model.device), std.to(model.device)
    return model


@dataclass
class _PairTensors:
    """The labelled pairs as tensors on the model's device: ``X`` the normalised features of
    every row the pairs touch (plus a zero row for padding), ``pos`` ``(N, 2, L)`` indices
    into it, ``valid`` 1 where a position is a real step, ``target`` the labels."""

    X: object
    pos: object
    valid: object
    target: object

    @property
    def n(self) -> int:
        return int(self.pos.shape[0])

    @property
    def length(self) -> int:
        return int(self.pos.shape[2])

    @classmethod
    def gather(cls, model: RewardModel, dataset, idx_a, idx_b, target) -> "_PairTensors":
        import torch  # lazy: see _start_model

        dev = model.device
        # gather the rows the pairs touch, once; a zero row at the end stands for padding
        idx = np.stack([idx_a, idx_b], axis=1)  # (N, 2, L)
        obs, acts, pos = _gather_inputs(model, dataset, idx)
        with torch.no_grad():
            X = model.normalize(model.features(obs, acts).to(dev))
        R = X.shape[0]
        X = torch.cat([X, torch.zeros(1, X.shape[1], device=dev)], dim=0)
        pad = torch.from_numpy(pos < 0).to(dev)
        pos_t = torch.from_numpy(np.where(pos < 0, R, pos)).to(dev)  # (N, 2, L)
        valid = (~pad).to(torch.float32)
        return cls(X, pos_t, valid, torch.from_numpy(target).to(dev))


def _train_members(model: RewardModel, cfg: RewardConfig, pairs: _PairTensors, seed: int,
                   on_epoch) -> tuple[list, list[float], int]:
    """Adam on every member's Bradley-Terry loss for ``cfg.epochs`` epochs; returns the trained
    ``layers`` (as ``(W, b)`` with ``b`` of shape ``(M, 1, out)``), the loss curve and the
    number of steps."""
    import torch  # lazy: see _start_model

    dev = model.device
    X, pos_t, valid, tgt = pairs.X, pairs.pos, pairs.valid, pairs.target
    N, L = pairs.n, pairs.length
    M = model.num_networks
    # The output bias adds the same constant to both snippets of a pair (equal lengths), so
    # its gradient is zero up to rounding, which Adam would blow up into a random walk of
    # ~lr per step: it is left out of the optimisation (kept from init / initialisation).
    layers = [(W.clone().requires_grad_(True), b.clone().unsqueeze(1).requires_grad_(True))
              for W, b in model.layers[:-1]]
    Wl, bl = model.layers[-1]
    layers.append((Wl.clone().requires_grad_(True), bl.clone().unsqueeze(1)))
    params = [t for pair in layers for t in pair if t.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.lr, **_ADAM_KW)

    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xF17])
    rngs = [np.random.default_rng(s) for s in ss.spawn(M + 1)]
    gen = torch.Generator().manual_seed(int(rngs[M].integers(2**62)))
    base = np.tile(np.arange(N), (M, 1))
    if cfg.bootstrap and cfg.kind == "ensemble":
        base = np.stack([rngs[m].integers(0, N, N) for m in range(M)])
    B = min(cfg.batch_size, N)
    steps = 0
    curve: list[float] = []
    use_drop = cfg.kind == "dropout" and cfg.dropout > 0
    H = cfg.hidden[-1]

    def forward(sel_t):  # sel_t: (M, b) pair indices -> returns (M, b, 2)
        b = sel_t.shape[1]
        rows = pos_t[sel_t]  # (M, b, 2, L)
        x = X[rows.reshape(M, -1)]  # (M, b*2*L, D)
        mask = None
        if use_drop:
            keep = (torch.rand((M, b, 1, H), generator=gen) >= cfg.dropout).to(dev, torch.float32)
            mask = (keep / (1.0 - cfg.dropout)).expand(M, b, 2 * L, H).reshape(M, -1, H)
        h = mlp_hidden(layers[:-1], x, mask)
        Wl, bl = layers[-1]
        r = torch.baddbmm(bl, h, Wl).reshape(M, b, 2, L)
        return (r * valid[sel_t]).sum(-1)

    for ep in range(cfg.epochs):
        order = np.stack([base[m][rngs[m].permutation(N)] for m in range(M)])
        tot, nb = 0.0, 0
        for k in range(0, N, B):
            sel = torch.from_numpy(np.ascontiguousarray(order[:, k:k + B])).to(dev)
            ret = forward(sel)
            loss_m = bt_loss(ret[..., 0], ret[..., 1], tgt[sel])
            loss = loss_m.sum()  # members are independent: each gets its own mean loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            tot += float(loss_m.detach().mean())
            nb += 1
            steps += 1
        curve.append(tot / max(nb, 1))
        if on_epoch is not None:
            on_epoch(ep, curve[-1])
    return layers, curve, steps


def _fit_metrics(model: RewardModel, cfg: RewardConfig, pairs: _PairTensors, target, labels,
                 init: RewardModel | None, seed: int, curve: list[float], steps: int) -> dict:
    """Loss and accuracy on the labelled pairs with the fitted model (the posterior mean for
    accuracy; for dropout the no-dropout network), and how the fit went."""
    import torch  # lazy: see _start_model

    M, N, L = model.num_networks, pairs.n, pairs.length
    with torch.inference_mode():
        flat = pairs.pos.reshape(-1)
        xs = pairs.X[flat]
        hid = model._prepared()
        h = mlp_hidden(hid[:-1], xs)
        Wl, bl = hid[-1]
        r = torch.baddbmm(bl, h, Wl).reshape(M, N, 2, L) * pairs.valid
        ret = r.sum(-1)  # (M, N, 2)
        final_loss = float(bt_loss(ret[..., 0], ret[..., 1], pairs.target).mean())
        d = (ret[..., 0] - ret[..., 1]).mean(0).cpu().numpy()
    strict = target != 0.5
    acc = float(np.mean(np.where(d[strict] == 0, 0.5,
                                 (d[strict] > 0) == (target[strict] > 0.5)))) \
        if strict.any() else float("nan")
    return {
        "pairs": N, "equal_pairs": int((~strict).sum()), "epochs": cfg.epochs, "steps": steps,
        "members": M, "kind": cfg.kind, "seed": int(seed), "warm_start": init is not None,
        "train_loss": curve[-1] if curve else final_loss, "final_loss": final_loss,
        "train_accuracy": acc, "loss_curve": curve,
        "answers": label_counts(labels),
        "epochs_total": cfg.epochs + _epochs_so_far(init),
    }
