"""Bradley-Terry reward networks with an uncertainty estimate: an ensemble or MC dropout.

One :class:`RewardModel` holds every posterior network *stacked*: layer ``i`` of all ``M``
members is one tensor of shape ``(M, in, out)`` (bias ``(M, out)``). Inference makes one pass
over the states in chunks of ~2k rows; each chunk goes through all members while it is in
cache (per-member GEMMs on the shared chunk, or one ``torch.baddbmm`` per layer with
``backend="bmm"``; the former measured faster on CPU), so 7 members cost one pass over the
data and no per-pair calls. Training uses ``baddbmm`` on the stacked weights, each member on
its own batch. Ensemble (``kind="ensemble"``): ``M`` =
``members`` networks, each initialised from its own seed; their rewards are the posterior
samples. MC dropout (``kind="dropout"``): one network (``M = 1``) with dropout on the last
hidden layer; posterior sample ``s`` is the network with a fixed dropout mask ``s`` drawn from a
seeded generator, applied to every state, so one sample is one coherent reward function.
Because that layer feeds the linear output directly, the 30 samples cost one extra
``(T, 32) x (32, 30)`` product, and the posterior mean is exactly the no-dropout network.

Inputs are standardised with per-feature mean/std stored in the model (computed from the
dataset when the model is first fitted). With ``use_actions`` the input is the state followed by
the action (one-hot for a discrete action space).

Files are weights + JSON config in HDF5 (:mod:`oprl_cli.formats.reward_model`); never pickle.

torch is imported inside the functions that need it (start-up time): this module's
:class:`RewardConfig` gives the commands their option defaults, so ``oprl --help`` imports it.
"""

from __future__ import annotations

import copy as _copy
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from oprl_cli import runtime
from oprl_cli.device import current_device, is_cuda
from oprl_cli.errors import FormatError, OprlError
from oprl_cli.formats.reward_model import read_reward_model, write_reward_model

KINDS = ("ensemble", "dropout")
#: rows per batched forward chunk; ~2k rows keeps each member's activations cache-friendly
DEFAULT_CHUNK = 2048
#: rows normalised at a time before the compiled forward pass (oprl_cli.fused) shares their
#: (member, chunk) tasks among the cores
COMPILED_SLAB = 1 << 17
#: how the stacked networks run at inference: "loop" (one GEMM per member and layer on the shared
#: chunk) measured faster than "bmm" (baddbmm over stacked weights) on the 2-core CPU
#: (PERFORMANCE.md, "Measurements behind defaults")
DEFAULT_BACKEND = "loop"
#: rows per chunk and backend on a CUDA device (one big batched product per layer)
CUDA_CHUNK = 1 << 16
#: precision of inference (scoring, relabelling): "float32", "bfloat16" (hidden layers in
#: bfloat16, the output layer and every sum in float32) or "auto" (bfloat16 where the hardware
#: multiplies bfloat16 natively -- AMX / AVX512-BF16 CPUs and CUDA GPUs -- else float32); see
#: :func:`resolve_precision`. benchmarks/bench_reward_forward.py --agreement measures bfloat16
#: against float32 (PERFORMANCE.md, "Measurements behind defaults": the same queries chosen,
#: relabelling errors a fraction of a percent of the rewards' range). So the scoring commands (query,
#: label --active, learn-reward) default to "auto"; relabelling and this library default to
#: float32 (a relabelled dataset is reused across machines; no policy was trained on both).
PRECISIONS = ("float32", "bfloat16", "auto")
DEFAULT_PRECISION = "float32"


@dataclass
class RewardConfig:
    """Architecture and training hyperparameters of a reward model (stored in its file).

    kind: ``ensemble`` (``members`` networks, each with its own seed and its own shuffle of the
        labelled pairs) or ``dropout`` (one network, dropout on the last hidden layer, posterior
        samples = ``mc_samples`` fixed dropout masks).
    members: ensemble size (ignored for dropout).
    hidden: hidden layer widths; ReLU between layers; the output is one scalar per state.
    use_actions: reward of (state, action) instead of the state alone (the paper: state only).
    dropout: drop probability on the last hidden layer (``kind="dropout"`` only).
    mc_samples: number of MC-dropout posterior samples (``kind="dropout"`` only).
    lr: Adam learning rate (paper: 5e-5).
    epochs: passes over the labelled pairs per fit (paper: 5 on the initial pairs, then 1 per
        round when warm-started with ``init``).
    batch_size: labelled pairs per Adam step (each member draws its own batches). Default 1,
        as the paper's T-REX-style code steps once per pair: with lr 5e-5 and 1 epoch per round,
        batches of 32 give too few steps (measured in PERFORMANCE.md, "Measurements behind
        defaults").
    beta: Bradley-Terry temperature used by information-gain acquisition (not in training,
        whose likelihood is ``sigmoid(R(A) - R(B))``).
    bootstrap: each ensemble member trains on its own bootstrap resample of the labelled pairs
        (drawn with replacement, once per fit) instead of on all of them; off by default (the
        paper found different seeds enough).
    normalize: standardise inputs with the dataset's per-feature mean and std (stored in the
        model; kept when warm-starting).
    """

    kind: str = "ensemble"
    members: int = 7
    hidden: tuple[int, ...] = (512, 256, 128, 64, 32)
    use_actions: bool = False
    dropout: float = 0.5
    mc_samples: int = 30
    lr: float = 5e-5
    epochs: int = 5
    batch_size: int = 1
    beta: float = 1.0
    bootstrap: bool = False
    normalize: bool = True

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)

    def validate(self) -> "RewardConfig":
        if self.kind not in KINDS:
            raise OprlError(f"unknown reward model kind '{self.kind}'; use one of "
                            f"{', '.join(KINDS)}")
        if self.members < 1:
            raise OprlError(f"members must be at least 1, got {self.members}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise OprlError(f"hidden sizes must be positive integers, got {list(self.hidden)}")
        if not 0.0 <= self.dropout < 1.0:
            raise OprlError(f"dropout must be in [0, 1), got {self.dropout}")
        if self.mc_samples < 1:
            raise OprlError(f"mc_samples must be at least 1, got {self.mc_samples}")
        if not self.lr > 0:
            raise OprlError(f"learning rate must be positive, got {self.lr}")
        if self.epochs < 0:
            raise OprlError(f"epochs must be >= 0, got {self.epochs}")
        if self.batch_size < 1:
            raise OprlError(f"batch size must be at least 1, got {self.batch_size}")
        return self

    @property
    def networks(self) -> int:
        """Number of stacked networks: ``members`` for an ensemble, 1 for dropout."""
        return self.members if self.kind == "ensemble" else 1

    @property
    def samples(self) -> int:
        """Number of posterior samples ``state_rewards`` returns."""
        return self.members if self.kind == "ensemble" else self.mc_samples

    def architecture(self) -> dict:
        return {"kind": self.kind, "members": self.networks, "hidden": list(self.hidden),
                "use_actions": self.use_actions}

    def to_dict(self) -> dict:
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict, path: str | None = None) -> "RewardConfig":
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise FormatError(path, f"reward model config has unknown fields {unknown}",
                              "the file was written by a newer oprl; upgrade oprl")
        try:
            cfg = cls(**d)
        except (TypeError, ValueError) as e:
            raise FormatError(path, f"reward model config is invalid ({e})",
                              "re-create the file with oprl fit-reward") from e
        try:
            return cfg.validate()
        except OprlError as e:
            raise FormatError(path, f"reward model config is invalid ({e})",
                              "re-create the file with oprl fit-reward") from e


# ---- threads -------------------------------------------------------------------------------------

def available_cpus() -> int:
    """The CPUs this process may run on (see :func:`oprl_cli.runtime.available_cpus`)."""
    return runtime.available_cpus()


def configure_threads() -> int:
    """Cap torch's intra-op threads at the CPUs this process may run on (once per process).

    The count is chosen by :func:`oprl_cli.runtime.configure` (``OPRL_THREADS`` overrides it)
    and applied here, when torch is first needed. Returns the thread count in use.
    """
    return runtime.apply_torch_threads()


def native_bfloat16(device=None) -> bool:
    """True when ``device`` multiplies bfloat16 natively: a CUDA GPU, or a CPU with AMX-BF16 or
    AVX512-BF16 (elsewhere oneDNN emulates bfloat16, measured ~3x slower than float32)."""
    import torch

    if is_cuda(current_device(device)):
        return True
    caps = getattr(torch.cpu, "get_capabilities", lambda: {})()
    return bool(caps.get("amx_bf16") or caps.get("avx512_bf16"))


def use_precision(precision: str) -> str:
    """Make ``precision`` the process's inference precision (what ``precision=None`` means);
    the CLI's ``--precision``. Training always runs in float32."""
    global DEFAULT_PRECISION
    if precision not in PRECISIONS:
        raise OprlError(f"unknown --precision '{precision}'; use one of {', '.join(PRECISIONS)}")
    DEFAULT_PRECISION = precision
    return precision


def resolve_precision(precision: str | None, device=None) -> str:
    """``float32`` or ``bfloat16`` for a precision name (None: :data:`DEFAULT_PRECISION`)."""
    p = DEFAULT_PRECISION if precision is None else precision
    if p not in PRECISIONS:
        raise OprlError(f"unknown precision '{p}'; use one of {', '.join(PRECISIONS)}")
    if p == "auto":
        return "bfloat16" if native_bfloat16(device) else "float32"
    return p


# ---- the stacked MLP -----------------------------------------------------------------------------

def init_layers(in_dim: int, hidden: tuple[int, ...], networks: int, seeds: list[int]):
    """Per-network seeded initialisation (torch.nn.Linear's rule: U(-1/sqrt(in), 1/sqrt(in)))
    stacked into ``[(W (M, in, out), b (M, out)), ...]`` float32 numpy arrays."""
    sizes = [in_dim, *hidden, 1]
    layers = [(np.empty((networks, i, o), np.float32), np.empty((networks, o), np.float32))
              for i, o in zip(sizes[:-1], sizes[1:])]
    for m in range(networks):
        rng = np.random.default_rng(seeds[m])
        for (W, b), i in zip(layers, sizes[:-1]):
            k = 1.0 / np.sqrt(i)
            W[m] = rng.uniform(-k, k, size=W.shape[1:])
            b[m] = rng.uniform(-k, k, size=b.shape[1:])
    return layers


def mlp_hidden(layers, x, last_mask=None):
    """Last hidden activations of all stacked networks.

    ``layers``: list of ``(W (M, in, out), b (M, 1, out))`` torch tensors (all but the output
    layer). ``x``: ``(n, in)`` (shared by all networks) or ``(M, n, in)``. ``last_mask``:
    optional multiplier broadcast onto the last hidden activations (dropout). Returns
    ``(M, n, H)``. Works with and without autograd.
    """
    import torch

    h = x
    for W, b in layers:
        if h.dim() == 2:  # shared input: a stride-0 view, no copy
            h = h.expand(W.shape[0], *h.shape)
        h = torch.baddbmm(b, h, W)
        h = torch.relu(h) if h.requires_grad else torch.relu_(h)
    if last_mask is not None:
        h = h * last_mask
    return h


class RewardModel:
    """A fitted (or freshly initialised) reward model: all posterior networks stacked.

    Attributes: ``config`` (:class:`RewardConfig`), ``obs_dim``, ``act_dim``,
    ``discrete_actions`` (actions are indices, one-hot encoded when ``use_actions``),
    ``layers`` (list of ``(W (M, in, out), b (M, out))`` float32 torch tensors),
    ``input_mean``/``input_std`` (input standardisation), ``metrics`` (from the last fit).
    """

    def __init__(self, config: RewardConfig, obs_dim: int, act_dim: int, layers,
                 input_mean=None, input_std=None, discrete_actions: bool = False,
                 metrics: dict | None = None, device=None):
        import torch

        configure_threads()
        self.config = config.validate()
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.discrete_actions = bool(discrete_actions)
        self.device = current_device(device)
        dev = self.device
        d = self.in_dim
        self.layers = [(_as_f32(W, dev), _as_f32(b, dev)) for W, b in layers]
        self.input_mean = torch.zeros(d, device=dev) if input_mean is None else \
            _as_f32(input_mean, dev).clone()
        self.input_std = torch.ones(d, device=dev) if input_std is None else \
            _as_f32(input_std, dev).clone()
        self.metrics = dict(metrics or {})
        self._low: tuple | None = None  # (layers id, bfloat16 hidden layers) cache
        self._check_shapes()

    # ---- construction ----------------------------------------------------------------------
    @classmethod
    def create(cls, config: RewardConfig, obs_dim: int, act_dim: int, seed: int,
               discrete_actions: bool = False, input_mean=None, input_std=None
               ) -> "RewardModel":
        """Fresh networks; network ``m`` is initialised from its own seed (derived from
        ``seed`` and ``m``), so members differ and the same seed gives the same model."""
        config = config.validate()
        in_dim = obs_dim + (act_dim if config.use_actions else 0)
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EED])
        seeds = [int(s.generate_state(1)[0]) for s in ss.spawn(config.networks)]
        layers = init_layers(in_dim, config.hidden, config.networks, seeds)
        return cls(config, obs_dim, act_dim, layers, input_mean, input_std, discrete_actions)

    @property
    def in_dim(self) -> int:
        return self.obs_dim + (self.act_dim if self.config.use_actions else 0)

    @property
    def num_networks(self) -> int:
        return self.config.networks

    @property
    def num_samples(self) -> int:
        return self.config.samples

    def _check_shapes(self) -> None:
        sizes = [self.in_dim, *self.config.hidden, 1]
        if len(self.layers) != len(sizes) - 1:
            raise OprlError(f"reward model has {len(self.layers)} layers, config says "
                            f"{len(sizes) - 1}")
        M = self.num_networks
        for i, ((W, b), fi, fo) in enumerate(zip(self.layers, sizes[:-1], sizes[1:])):
            if tuple(W.shape) != (M, fi, fo) or tuple(b.shape) != (M, fo):
                raise OprlError(f"layer {i} has shapes {tuple(W.shape)}/{tuple(b.shape)}, "
                                f"config implies {(M, fi, fo)}/{(M, fo)}")
        if tuple(self.input_mean.shape) != (self.in_dim,) or \
                tuple(self.input_std.shape) != (self.in_dim,):
            raise OprlError(f"input statistics must have shape ({self.in_dim},)")

    def copy(self) -> "RewardModel":
        return RewardModel(_copy.deepcopy(self.config), self.obs_dim, self.act_dim,
                           [(W.clone(), b.clone()) for W, b in self.layers],
                           self.input_mean.clone(), self.input_std.clone(),
                           self.discrete_actions, _copy.deepcopy(self.metrics), self.device)

    def to(self, device) -> "RewardModel":
        """This model with its tensors on ``device`` (itself when already there)."""
        dev = current_device(device)
        if dev == self.device:
            return self
        self.device = dev
        self.layers = [(W.to(dev), b.to(dev)) for W, b in self.layers]
        self.input_mean = self.input_mean.to(dev)
        self.input_std = self.input_std.to(dev)
        self._low = None
        return self

    # ---- state dict (what the file stores) ---------------------------------------------------
    def state_dict(self) -> dict[str, np.ndarray]:
        """CPU arrays, whatever the device: files never depend on where a model ran."""
        out: dict[str, np.ndarray] = {}
        for i, (W, b) in enumerate(self.layers):
            out[f"layers.{i}.weight"] = W.detach().cpu().numpy()
            out[f"layers.{i}.bias"] = b.detach().cpu().numpy()
        out["input.mean"] = self.input_mean.detach().cpu().numpy()
        out["input.std"] = self.input_std.detach().cpu().numpy()
        return out

    def expected_shapes(self) -> dict[str, tuple[int, ...]]:
        return expected_shapes(self.config, self.in_dim)

    # ---- inputs --------------------------------------------------------------------------------
    def features(self, obs, acts=None, where: str | None = None):
        """The network input ``(T, in_dim)`` float32 torch tensor (not yet standardised)."""
        import torch

        return torch.from_numpy(feature_array(self, obs, acts, where))

    def _prepared(self):
        """Layers in the shape the forward pass wants (biases as (M, 1, out))."""
        return [(W, b.unsqueeze(1)) for W, b in self.layers]

    def normalize(self, x):
        return (x - self.input_mean) / self.input_std

    # ---- posterior samples -----------------------------------------------------------------------
    def dropout_masks(self, seed: int = 0, n: int | None = None) -> np.ndarray:
        """``(n, H_last)`` float32 inverted-dropout masks (0 or 1/(1-p)), fixed by ``seed``:
        sample ``s`` uses mask ``s`` for every state. ``n``: default ``mc_samples``; the first
        ``mc_samples`` of a larger ``n`` are the default masks."""
        p = self.config.dropout
        n = self.config.mc_samples if n is None else int(n)
        rng = np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xD70]))
        keep = rng.random((n, self.config.hidden[-1])) >= p
        return (keep / (1.0 - p)).astype(np.float32)

    def state_rewards(self, obs, acts=None, seed: int = 0, chunk: int | None = None,
                      backend: str | None = None, precision: str | None = None,
                      n_masks: int | None = None) -> np.ndarray:
        """Per-state reward of every posterior sample: ``(S, T)`` float32.

        ``S`` = ensemble members, or MC-dropout samples with masks fixed by ``seed`` (the same
        seed gives the same samples; ``n_masks`` of them, default ``mc_samples``). One pass
        over the states in chunks of ``chunk`` rows, every network evaluated on each chunk
        while it is in cache, under
        ``torch.inference_mode``, on the model's device (the result is always a CPU array).
        ``backend``: ``"loop"`` (one GEMM per member and layer on the shared chunk; fastest on
        CPU, see benchmarks/bench_reward_forward.py) or ``"bmm"`` (one ``baddbmm`` per layer
        over the stacked ``(M, in, out)`` weights; the default on CUDA). ``precision``: see
        :data:`PRECISIONS` (default :data:`DEFAULT_PRECISION`).
        """
        import torch

        chunk, backend, low = self._plan(chunk, backend, precision)
        x_all = self.features(obs, acts)
        T = x_all.shape[0]
        dev = self.device
        if self.config.kind == "ensemble":
            S = self.num_networks
        else:
            S = self.config.mc_samples if n_masks is None else int(n_masks)
            Wl, bl = self.layers[-1]
            masks = torch.from_numpy(self.dropout_masks(seed, S)).to(dev)  # (S, H)
            w_mc = (masks * Wl[0, :, 0]).T.contiguous()  # (H, S): sample s = mask s
            b_mc = bl[0, 0].expand(S).contiguous()
        out = torch.empty((S, T), dtype=torch.float32, device=dev)
        from oprl_cli import fused  # lazy: it imports torch (this module must not, see above)

        lib = (fused.library() if self.config.kind == "ensemble" and low is None
               and backend == "loop" and torch.device(dev).type == "cpu" else None)
        if lib is not None:  # the compiled forward pass: members x chunks over the cores
            with torch.inference_mode():
                W = [w.contiguous() for w, _ in self.layers]
                b = [bb.contiguous() for _, bb in self.layers]
                work: list = []
                for s in range(0, T, COMPILED_SLAB):
                    x = self.normalize(x_all[s:s + COMPILED_SLAB]).contiguous()
                    fused.forward_into(lib, W, b, x, out[:, s:s + COMPILED_SLAB].unsqueeze(-1),
                                       work, chunk=chunk, threads=torch.get_num_threads())
            return out.numpy()
        with torch.inference_mode():
            bufs = self._buffers(min(chunk, max(T, 1)), low)
            for s in range(0, T, chunk):
                x = self.normalize(x_all[s:s + chunk].to(dev, non_blocking=True))
                if self.config.kind == "ensemble":
                    self._ensemble_chunk(x, backend, out[:, s:s + chunk], bufs, low)
                else:
                    h = self._hidden_chunk(x, backend, bufs, low)[0].float()  # (n, H)
                    out[:, s:s + chunk] = torch.addmm(b_mc, h, w_mc).T
        return out.cpu().numpy()

    def _plan(self, chunk, backend, precision):
        """``(chunk, backend, bfloat16 hidden layers or None)`` for this model's device."""
        cuda = is_cuda(self.device)
        chunk = int(chunk or (CUDA_CHUNK if cuda else DEFAULT_CHUNK))
        backend = backend or ("bmm" if cuda else DEFAULT_BACKEND)
        if backend not in ("loop", "bmm"):
            raise OprlError(f"unknown forward backend '{backend}'; use loop or bmm")
        low = self._bf16_layers() if resolve_precision(precision, self.device) == "bfloat16" \
            else None
        return chunk, backend, low

    def _bf16_layers(self):
        """The hidden layers in bfloat16 (``[(W (M, in, out), b (M, 1, out))]``), cached until
        ``self.layers`` is replaced (a refit assigns a new list)."""
        import torch

        if self._low is None or self._low[0] is not self.layers:
            low = [(W.detach().to(torch.bfloat16).contiguous(),
                    b.detach().to(torch.bfloat16).unsqueeze(1).contiguous())
                   for W, b in self.layers[:-1]]
            self._low = (self.layers, low)
        return self._low[1]

    def _buffers(self, rows: int, low=None) -> list:
        """Reused per-layer activation buffers for the loop backend: allocating fresh
        megabyte-sized tensors per GEMM costs page faults (measured ~6% of the pass)."""
        import torch

        dt = torch.float32 if low is None else torch.bfloat16
        return [torch.empty((rows, W.shape[2]), dtype=dt, device=self.device)
                for W, _ in self.layers[:-1]]

    def _member_hidden(self, j: int, x, bufs, low=None):
        import torch

        n = x.shape[0]
        if low is None:
            h = x
            for (W, b), buf in zip(self.layers[:-1], bufs):
                o = buf[:n]
                torch.addmm(b[j], h, W[j], out=o)
                h = o.relu_()
            return h
        h = x.to(torch.bfloat16)
        for (W, b), buf in zip(low, bufs):
            o = buf[:n]
            torch.addmm(b[j], h, W[j], out=o)
            h = o.relu_()
        return h

    def _hidden_chunk(self, x, backend: str, bufs=None, low=None):
        """Last hidden activations ``(M, n, H)`` of all networks on one chunk (bfloat16 with
        ``low``)."""
        import torch

        if backend == "bmm":
            if low is not None:
                return mlp_hidden(low, x.to(torch.bfloat16))
            return mlp_hidden(self._prepared()[:-1], x)
        if backend != "loop":
            raise OprlError(f"unknown forward backend '{backend}'; use loop or bmm")
        bufs = bufs or self._buffers(x.shape[0], low)
        return torch.stack([self._member_hidden(j, x, bufs, low)
                            for j in range(self.num_networks)])

    def _ensemble_chunk(self, x, backend: str, out=None, bufs=None, low=None):
        """Rewards ``(M, n)`` of all ensemble members on one (standardised) chunk. With
        ``low`` (bfloat16 hidden layers) the output layer still runs in float32."""
        import torch

        Wl, bl = self.layers[-1]
        n = x.shape[0]
        if out is None:
            out = torch.empty((self.num_networks, n), dtype=torch.float32, device=self.device)
        if backend == "bmm":
            h = self._hidden_chunk(x, "bmm", low=low).float()
            out.copy_(torch.baddbmm(bl.unsqueeze(1), h, Wl).squeeze(2))
            return out
        if backend != "loop":
            raise OprlError(f"unknown forward backend '{backend}'; use loop or bmm")
        bufs = bufs or self._buffers(n, low)
        for j in range(self.num_networks):
            h = self._member_hidden(j, x, bufs, low)
            if low is not None:
                h = h.float()
            torch.addmv(bl[j, 0].expand(n), h, Wl[j, :, 0], out=out[j])
        return out

    def mean_rewards(self, obs, acts=None, chunk: int | None = None,
                     precision: str | None = None, backend: str | None = None) -> np.ndarray:
        """Posterior-mean reward per state ``(T,)`` float32: the mean over ensemble members;
        for dropout, the network without dropout, which is exactly the expectation over
        dropout masks (the dropped layer feeds the linear output)."""
        import torch

        if self.config.kind == "ensemble":
            return self.state_rewards(obs, acts, chunk=chunk, backend=backend,
                                      precision=precision).mean(axis=0)
        chunk, _, low = self._plan(chunk, backend, precision)
        x_all = self.features(obs, acts)
        Wl, bl = self.layers[-1]
        out = torch.empty(x_all.shape[0], dtype=torch.float32, device=self.device)
        with torch.inference_mode():
            bufs = self._buffers(min(chunk, max(x_all.shape[0], 1)), low)
            for s in range(0, x_all.shape[0], chunk):
                x = self.normalize(x_all[s:s + chunk].to(self.device, non_blocking=True))
                h = self._member_hidden(0, x, bufs, low).float()
                out[s:s + chunk] = torch.addmv(bl[0, 0].expand(h.shape[0]), h, Wl[0, :, 0])
        return out.cpu().numpy()

    def describe(self) -> str:
        c = self.config
        what = f"{c.members}-member ensemble" if c.kind == "ensemble" else \
            f"MC dropout (p={c.dropout}, {c.mc_samples} samples)"
        inp = "state-action" if c.use_actions else "state"
        return f"{what}, {inp} MLP {'-'.join(map(str, c.hidden))}-1"


def feature_array(model, obs, acts=None, where: str | None = None) -> np.ndarray:
    """``model``'s network input ``(T, in_dim)`` as a C-contiguous float32 array (not yet
    standardised): the observations, then (``use_actions``) the actions, one-hot when
    discrete. ``model``: anything with ``obs_dim``, ``act_dim``, ``discrete_actions`` and
    ``config.use_actions``."""
    obs = np.asarray(obs)
    src = f"{where}: " if where else ""
    if obs.ndim != 2:
        raise OprlError(f"{src}observations must be 2-D (T, obs_dim), got shape "
                        f"{obs.shape}")
    if obs.shape[1] != model.obs_dim:
        raise OprlError(f"{src}model expects obs_dim {model.obs_dim}, dataset has "
                        f"{obs.shape[1]}; fit a reward model on this dataset")
    x = np.ascontiguousarray(obs, dtype=np.float32)
    if not model.config.use_actions:
        return x
    if acts is None:
        raise OprlError("this reward model is state-action (use_actions): pass actions")
    acts = np.asarray(acts)
    if acts.shape[0] != obs.shape[0]:
        raise OprlError(f"{src}{acts.shape[0]} actions for {obs.shape[0]} observations")
    if model.discrete_actions:
        a = acts.reshape(-1).astype(np.int64)
        if a.size and (a.min() < 0 or a.max() >= model.act_dim):
            raise OprlError(f"{src}discrete actions must lie in [0, {model.act_dim}), got "
                            f"{a.min()}..{a.max()}")
        a1 = np.zeros((a.shape[0], model.act_dim), np.float32)
        a1[np.arange(a.shape[0]), a] = 1.0
    else:
        a1 = acts.reshape(acts.shape[0], -1).astype(np.float32, copy=False)
        if a1.shape[1] != model.act_dim:
            raise OprlError(f"{src}model expects act_dim {model.act_dim}, dataset has "
                            f"{a1.shape[1]}")
    return np.concatenate([x, a1], axis=1)


class CpuEnsembleScorer:
    """An ensemble reward model's posterior-mean reward on the CPU in float32 through the
    compiled forward pass, over numpy arrays, without importing torch: relabelling's path
    (:func:`open_scorer`). The same inputs, standardisation, forward pass and mean over
    members as :meth:`RewardModel.mean_rewards` there, so the same rewards bit for bit."""

    device = "cpu"

    def __init__(self, config: RewardConfig, f: dict, lib, threads: int):
        self.config = config
        self.obs_dim, self.act_dim = int(f["obs_dim"]), int(f["act_dim"])
        self.discrete_actions = bool(f["discrete_actions"])
        st = f["state"]
        n = len(config.hidden) + 1
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
        self.W = [f32(st[f"layers.{i}.weight"]) for i in range(n)]
        self.b = [f32(st[f"layers.{i}.bias"])[:, None, :] for i in range(n)]
        self.input_mean, self.input_std = f32(st["input.mean"]), f32(st["input.std"])
        self.metrics = dict(f["metrics"] or {})
        self.lib, self.threads = lib, int(threads)

    @property
    def in_dim(self) -> int:
        return self.obs_dim + (self.act_dim if self.config.use_actions else 0)

    def mean_rewards(self, obs, acts=None, chunk: int | None = None) -> np.ndarray:
        from oprl_cli import fused

        x_all = feature_array(self, obs, acts)
        T, M = x_all.shape[0], self.W[0].shape[0]
        out = np.empty((M, T, 1), np.float32)
        work: list = []
        for s in range(0, T, COMPILED_SLAB):
            x = np.ascontiguousarray((x_all[s:s + COMPILED_SLAB] - self.input_mean)
                                     / self.input_std)
            fused.forward_numpy(self.lib, self.W, self.b, x, out[:, s:s + COMPILED_SLAB], work,
                                chunk=int(chunk or DEFAULT_CHUNK), threads=self.threads)
        return out[:, :, 0].mean(axis=0)


def open_scorer(path):
    """What scores a reward-model file for relabelling: a :class:`CpuEnsembleScorer` where it
    gives the same rewards without importing torch (an ensemble, the process's device the CPU,
    float32, the compiled forward pass available, at least two threads: the forward pass's
    parallel path, whose BLAS calls are single-threaded as torch's are), else the
    :class:`RewardModel` (:func:`load_reward_model`)."""
    from oprl_cli import fused, runtime
    from oprl_cli.device import on_cpu

    f, cfg = _read_checked(path)
    threads = runtime.ensure().threads
    if (cfg.kind == "ensemble" and DEFAULT_PRECISION == "float32" and on_cpu()
            and threads >= 2 and fused.engine_choice() != "torch"):
        lib = fused.library()
        if lib is not None:
            sc = CpuEnsembleScorer(cfg, f, lib, threads)
            sc.source = str(path)
            sc.provenance = f.get("provenance", {})
            return sc
    return _model_from(f, cfg, path)


def _as_f32(a, device):
    """A float32 tensor on ``device`` from a numpy array or a tensor (no copy when it is one)."""
    import torch

    if isinstance(a, torch.Tensor):
        return a.detach().to(device=device, dtype=torch.float32)
    return torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32)).to(device)


def expected_shapes(config: RewardConfig, in_dim: int) -> dict[str, tuple[int, ...]]:
    sizes = [in_dim, *config.hidden, 1]
    M = config.networks
    out: dict[str, tuple[int, ...]] = {}
    for i, (fi, fo) in enumerate(zip(sizes[:-1], sizes[1:])):
        out[f"layers.{i}.weight"] = (M, fi, fo)
        out[f"layers.{i}.bias"] = (M, fo)
    out["input.mean"] = (in_dim,)
    out["input.std"] = (in_dim,)
    return out


def random_reward_model(obs_dim: int, act_dim: int, seed: int, use_actions: bool = False,
                        discrete_actions: bool = False, config: RewardConfig | None = None
                        ) -> RewardModel:
    """An untrained reward model (a single network by default): the paper's random-reward
    baseline for ``oprl relabel --reward random``."""
    cfg = config or RewardConfig(members=1, use_actions=use_actions)
    return RewardModel.create(cfg, obs_dim, act_dim, seed, discrete_actions=discrete_actions)


# ---- files ---------------------------------------------------------------------------------------

def save_reward_model(model: RewardModel, path, prov, metrics: dict | None = None,
                      extra: dict | None = None) -> Path:
    """Write ``model`` (weights + JSON config + shapes + metrics) atomically; return the path."""
    m = dict(model.metrics)
    m.update(metrics or {})
    return write_reward_model(path, config=model.config.to_dict(), obs_dim=model.obs_dim,
                              act_dim=model.act_dim, discrete_actions=model.discrete_actions,
                              state=model.state_dict(), prov=prov, metrics=m, extra=extra)


def load_reward_model(path, device=None) -> RewardModel:
    """Read a reward-model file; :class:`FormatError` (one line) on a bad or foreign file.

    The arrays are read on the CPU and the model is put on ``device`` (default: the process's,
    :func:`oprl_cli.device.current_device`)."""
    return _model_from(*_read_checked(path), path, device)


def _read_checked(path) -> tuple[dict, RewardConfig]:
    """The file's contents and config, its tensors' names and shapes checked (no torch)."""
    f = read_reward_model(path)
    cfg = RewardConfig.from_dict(f["config"], str(path))
    in_dim = f["obs_dim"] + (f["act_dim"] if cfg.use_actions else 0)
    want = expected_shapes(cfg, in_dim)
    st = f["state"]
    for k, shp in want.items():
        if k not in st:
            raise FormatError(path, f"is missing tensor '{k}'", "the file is damaged; re-create "
                              "it with oprl fit-reward")
        if tuple(st[k].shape) != shp:
            raise FormatError(path, f"tensor '{k}' has shape {list(st[k].shape)}, the config "
                              f"implies {list(shp)}", "the file is damaged; re-create it")
    extra = sorted(set(st) - set(want))
    if extra:
        raise FormatError(path, f"has unexpected tensors {extra}", "re-create it with oprl")
    if (st["input.std"] <= 0).any():
        raise FormatError(path, "input.std has non-positive entries", "re-create the file")
    return f, cfg


def _model_from(f: dict, cfg: RewardConfig, path, device=None) -> RewardModel:
    st = f["state"]
    n = len(cfg.hidden) + 1
    layers = [(st[f"layers.{i}.weight"], st[f"layers.{i}.bias"]) for i in range(n)]
    model = RewardModel(cfg, f["obs_dim"], f["act_dim"], layers, st["input.mean"],
                        st["input.std"], f["discrete_actions"], f["metrics"], device)
    model.source = str(path)
    model.provenance = f.get("provenance", {})
    return model
