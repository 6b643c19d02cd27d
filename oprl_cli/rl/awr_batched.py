"""AWR's fast path: K independent trainings as one set of stacked kernels, actor and critic
phases side by side.

The networks of AWR are small (128-64 units, batch 256): a gradient step is some twenty short
kernels whose cost is per-operation overhead (Python, dispatch, autograd bookkeeping) rather
than arithmetic. :class:`AWREngine` removes most of it:

* **stacked runs**: the actor and critic MLPs of K runs are held as weight stacks ``(K, in,
  out)`` and evaluated with one ``baddbmm`` per layer (the trick of
  :class:`~oprl_cli.rl.nets.EnsembleMLP`), so K runs cost about as many kernel launches as
  one. Each run keeps its own initialisation, seed, data order (its own
  :class:`torch.Generator` per phase, the same ones :class:`~oprl_cli.rl.awr.AWR` uses alone),
  normaliser, optimiser state, rewards and outputs;
* **no autograd**: the forward pass keeps its activations and the backward pass of the ReLU
  MLP and of AWR's two losses is written out (a few ``bmm`` per layer), with SGD with momentum
  applied to the stacks by one fused kernel (``torch._fused_sgd_``: the arithmetic of
  ``torch.optim.SGD``, up to rounding);
* **overlapped phases**: the actor phase of iteration k and the critic phase of iteration k+1
  both depend only on the critic of iteration k (its TD(lambda) returns are the critic's
  targets, its advantages the actor's weights), so with ``overlap`` they run side by side on
  two cores: by default the actor phase runs in a forked worker process that shares the actor's
  weight stacks, momentum buffers and the phase's batch indices and advantage weights with this
  one through anonymous shared memory (``overlap="process"``; threads, ``overlap="thread"``,
  gain almost nothing: a step is some twenty operations of a few microseconds each and the two
  threads queue for the GIL between them). Each phase draws its batches from its own generator
  (the indices are drawn here and handed to the worker), so the result is bit-for-bit the
  sequential order's. With K runs, the worker takes the actor phases of runs [0, split) and
  this process the critic phase and value pass of every run plus the actor phases of the rest
  (``split`` from a fixed model of the multiply-adds, so it never depends on timings); the
  one done first helps with the value pass, chunk by chunk (a chunk is the same kernel on the
  same shapes whoever computes it). The worker ends with its parent, however that ends;
* **fewer operations per step**: a block of steps' batches is gathered at once, and the
  losses (metrics only) are summed once per block from the residuals the steps keep.

The engine writes its stacks back into each run's ``actor`` / ``critic`` modules after every
iteration and their momentum buffers into the runs' ``torch.optim.SGD`` states when a state
dict is taken, so policy files and checkpoints are exactly those of a single run.
:func:`train_awr_batch` is the driver of a batch (``oprl degradation --batch-runs``); a single
``oprl train-policy --algo awr`` runs through the same engine with K = 1.

On a CUDA device (the runs' buffers there) the engine runs the pure-torch step loop, the phases
one after the other: the compiled loop is CPU code, and a forked worker cannot use CUDA once
the parent has initialised it (a GPU runs the kernels asynchronously anyway). That is the
sequential order, whose numbers the overlapped ones equal; batch indices are still drawn from
the runs' CPU generators and moved, so the data order is the CPU's. (Not yet run on a GPU.)
"""

from __future__ import annotations

import math
import mmap
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import nn

from oprl_cli.device import current_device
from oprl_cli.errors import OprlError
from oprl_cli import fused
from oprl_cli.rl import algorithm_class
from oprl_cli.rl.base import config_to_dict
from oprl_cli.rl.data import ReplayBuffer, td_lambda_returns as scan
from oprl_cli.rl.train import (CHECKPOINT_MAX_AGE_S, TrainResult, _move_to, _resume, build,
                               make_config, write_checkpoint)
from oprl_cli.runtime import set_threads, tune_allocator


# ---- TD(lambda) by episode columns ---------------------------------------------------------

def td_lambda_returns(rewards: np.ndarray, next_values: np.ndarray, ends: np.ndarray,
                      terminals: np.ndarray, discount: float, lam: float,
                      breaks: np.ndarray | None = None) -> np.ndarray:
    """The TD(lambda) returns of :func:`oprl_cli.rl.data.td_lambda_returns` (same recursion,
    float64), computed as one backward loop over the time steps of an episode, vectorised over
    the episodes laid side by side (a (longest episode, episodes) array, zero past each
    episode's end): O(T) work in L vector operations instead of the scan's O(T log L). Falls
    back to the scan when padding would more than double the work (very uneven episodes).

    ``breaks``: indices after which the array is cut as if the data ended there (several runs'
    datasets one after the other, each computed as alone)."""

    r = np.asarray(rewards, np.float64)
    v = np.asarray(next_values, np.float64)
    ends = np.asarray(ends, bool)
    T = r.shape[0]
    if T == 0:
        return np.zeros(0)
    term = np.asarray(terminals, bool)
    boot = np.where(term, 0.0, v)
    b = np.where(ends, r + discount * boot, r + discount * (1.0 - lam) * v)
    cut = ends.copy()
    cut[-1] = True  # an open episode at the end: G past it is 0
    if breaks is not None:
        cut[np.asarray(breaks, np.int64)] = True
    last = np.flatnonzero(cut)
    starts = np.concatenate(([0], last[:-1] + 1))
    lens = last - starts + 1
    L = int(lens.max())
    if L * len(lens) > 2 * T + 4096:
        if breaks is None:
            return scan(rewards, next_values, ends, terminals, discount, lam)
        bounds = np.concatenate(([0], np.asarray(breaks, np.int64) + 1, [T]))
        return np.concatenate([scan(r[i:j], v[i:j], ends[i:j], term[i:j], discount, lam)
                               for i, j in zip(bounds[:-1], bounds[1:]) if j > i])
    n_ep = len(lens)
    ep = np.repeat(np.arange(n_ep), lens)
    cell = (np.arange(T) - starts[ep]) * n_ep + ep  # transition t -> (step in episode, episode)
    B = np.zeros((L, n_ep))
    B.ravel()[cell] = b
    dl = discount * lam
    tmp = np.empty(len(lens))
    for j in range(L - 2, -1, -1):  # G_t = b_t + discount * lam * G_{t+1}; 0 past an end
        np.multiply(B[j + 1], dl, out=tmp)
        B[j] += tmp
    return B.ravel()[cell]


# ---- stacked MLPs with a hand-written backward pass -------------------------------------------

def _linears(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


class StackedMLP:
    """K ReLU MLPs of one shape as weight stacks ``W_i`` (K, in, out) and ``b_i`` (K, 1, out).

    ``params`` lists them in the order of ``nn.Module.parameters()`` of one MLP (weight, bias
    per layer), which is also the order of the momentum buffers.
    """

    def __init__(self, nets: list[nn.Module]):
        lins = [_linears(n) for n in nets]
        self.n_layers = len(lins[0])
        with torch.no_grad():
            self.W = [torch.stack([ls[i].weight.t() for ls in lins]).contiguous()
                      for i in range(self.n_layers)]
            self.b = [torch.stack([ls[i].bias for ls in lins]).unsqueeze(1).contiguous()
                      for i in range(self.n_layers)]
        self.params = [t for i in range(self.n_layers) for t in (self.W[i], self.b[i])]
        self.lib = None  # the compiled step loop (oprl_cli.fused) when the engine uses it

    def forward(self, x: torch.Tensor, keep: bool = True):
        """x: (K, B, in), or (B, in) shared by every run. Returns (output (K, B, out), the
        inputs of every layer for :meth:`backward`)."""
        K = self.W[0].shape[0]
        if x.dim() == 2:
            x = x.expand(K, *x.shape)
        hs = []
        last = self.n_layers - 1
        for i in range(self.n_layers):
            if keep:
                hs.append(x)
            x = torch.baddbmm(self.b[i], x, self.W[i])
            if i < last:
                x = torch.relu_(x)
        return x, hs

    @torch.no_grad()
    def evaluate_into(self, x: torch.Tensor, out: torch.Tensor, bufs: list) -> None:
        """Forward pass without autograd into preallocated buffers (no allocation per chunk:
        the dataset-wide value pass). x: (n, in) shared or (K, n, in); out: (K, n, out_dim);
        bufs: a list this method fills with one (K, n, width) buffer per hidden layer."""
        if self.lib is not None:
            fused.forward_into(self.lib, self.W, self.b, x, out, bufs)
            return
        K = self.W[0].shape[0]
        n = x.shape[-2]
        if x.dim() == 2:
            x = x.expand(K, *x.shape)
        if not bufs:
            bufs.extend(torch.empty(K, n, w.shape[2]) for w in self.W[:-1])
        last = self.n_layers - 1
        for i in range(self.n_layers):
            o = out if i == last else bufs[i][:, :n]
            torch.baddbmm(self.b[i], x, self.W[i], out=o)
            if i < last:
                torch.relu_(o)
            x = o

    def backward(self, hs: list[torch.Tensor], g: torch.Tensor) -> list[torch.Tensor]:
        """Gradients of ``params`` given d loss / d output ``g`` (K, B, out)."""
        grads: list[torch.Tensor] = [None] * (2 * self.n_layers)  # type: ignore[list-item]
        for i in range(self.n_layers - 1, -1, -1):
            x = hs[i]
            grads[2 * i] = torch.bmm(x.transpose(1, 2), g)
            grads[2 * i + 1] = g.sum(1, keepdim=True)
            if i > 0:
                g = torch.ops.aten.threshold_backward(torch.bmm(g, self.W[i].transpose(1, 2)),
                                                      x, 0.0)
        return grads

    @torch.no_grad()
    def write_back(self, nets: list[nn.Module]) -> None:
        for k, n in enumerate(nets):
            for i, lin in enumerate(_linears(n)):
                lin.weight.copy_(self.W[i][k].t())
                lin.bias.copy_(self.b[i][k, 0])


_FUSED_SGD = hasattr(torch, "_fused_sgd_")


class StackedSGD:
    """SGD with momentum (no dampening, weight decay or Nesterov) on weight stacks: the
    arithmetic of ``torch.optim.SGD(foreach=True)``, whose state it reads and writes."""

    def __init__(self, params: list[torch.Tensor], lr: float, momentum: float):
        self.params = params
        self.lr = float(lr)
        self.momentum = float(momentum)
        self.bufs: list[torch.Tensor] | None = None

    def ensure_buffers(self) -> None:
        """Zero momentum buffers when there are none yet (``0 * momentum + grad`` is exactly
        torch's first step, ``buf = grad``), so that every step takes the same kernel."""
        if self.momentum != 0.0 and self.bufs is None:
            self.bufs = [torch.zeros_like(p) for p in self.params]

    @torch.no_grad()
    def step(self, grads: list[torch.Tensor]) -> None:
        if self.momentum != 0.0:
            if self.bufs is None:
                self.bufs = [g.clone() for g in grads]
            elif _FUSED_SGD:  # one kernel: buf = momentum * buf + grad; p -= lr * buf
                torch._fused_sgd_(self.params, grads, self.bufs, weight_decay=0.0,
                                  momentum=self.momentum, lr=self.lr, dampening=0.0,
                                  nesterov=False, maximize=False, is_first_step=False)
                return
            else:
                torch._foreach_mul_(self.bufs, self.momentum)
                torch._foreach_add_(self.bufs, grads)
            grads = self.bufs
        torch._foreach_add_(self.params, grads, alpha=-self.lr)

    # torch.optim.SGD states of the K runs <-> the stacks
    def load(self, opts: list[torch.optim.Optimizer], nets: list[nn.Module]) -> None:
        bufs = []
        for opt, net in zip(opts, nets):
            ps = [t for lin in _linears(net) for t in (lin.weight, lin.bias)]
            b = [opt.state.get(p, {}).get("momentum_buffer") for p in ps]
            bufs.append(b)
        have = [all(x is not None for x in b) for b in bufs]
        if not any(have):
            self.bufs = None
            return
        if not all(have):
            raise OprlError("the runs of a batch are at different optimiser steps; train them "
                            "in separate batches")
        self.bufs = [torch.stack([(b[j].t() if b[j].dim() == 2 else b[j].unsqueeze(0))
                                  for b in bufs]).contiguous() for j in range(len(bufs[0]))]

    @torch.no_grad()
    def store(self, opts: list[torch.optim.Optimizer], nets: list[nn.Module]) -> None:
        if self.bufs is None:
            return
        for k, (opt, net) in enumerate(zip(opts, nets)):
            ps = [t for lin in _linears(net) for t in (lin.weight, lin.bias)]
            for j, p in enumerate(ps):
                buf = self.bufs[j][k]
                buf = buf.t().contiguous() if p.dim() == 2 else buf[0].clone()
                opt.state[p]["momentum_buffer"] = buf


# ---- the engine --------------------------------------------------------------------------------

OVERLAP_MODES = ("process", "thread", "off")


def _fork_ok() -> bool:
    return sys.platform.startswith("linux") and "fork" in mp.get_all_start_methods()


def default_overlap() -> str:
    """How the actor and critic phases run side by side: ``process`` (a forked worker; Linux)
    when this process may use two cores or more, else ``off``. ``OPRL_AWR_OVERLAP`` overrides
    it: ``process``, ``thread``, or 0 / off."""
    env = os.environ.get("OPRL_AWR_OVERLAP")
    if env is not None:
        e = env.strip().lower()
        if e in ("0", "false", "no", "off", ""):
            return "off"
        if e == "thread":
            return "thread"
        return "process" if _fork_ok() else "thread"
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    if cores < 2:
        return "off"
    return "process" if _fork_ok() else "thread"


def overlap_mode(overlap) -> str:
    """``overlap`` as given to :class:`AWREngine` (None: :func:`default_overlap`; True: the
    default way of overlapping; False: off; or a name of :data:`OVERLAP_MODES`)."""
    if overlap is None:
        return default_overlap()
    if overlap is True:
        d = default_overlap()
        return d if d != "off" else ("process" if _fork_ok() else "thread")
    if overlap is False:
        return "off"
    o = str(overlap).lower()
    if o not in OVERLAP_MODES:
        raise OprlError(f"unknown overlap mode {overlap!r}; use one of {', '.join(OVERLAP_MODES)}")
    if o == "process" and not _fork_ok():
        return "thread"
    return o


def _shared_empty(shape, dtype, keep: list) -> torch.Tensor:
    """A tensor in anonymous shared memory (MAP_SHARED): a forked child writes what the parent
    reads. Not limited by the size of /dev/shm. ``keep`` holds the mapping alive."""
    shape = tuple(int(x) for x in shape)
    n = int(np.prod(shape)) if shape else 1
    nbytes = max(n * torch.empty((), dtype=dtype).element_size(), 1)
    m = mmap.mmap(-1, nbytes)
    keep.append(m)
    return torch.frombuffer(m, dtype=dtype, count=n).view(shape)


def _shared_copy(t: torch.Tensor, keep: list) -> torch.Tensor:
    s = _shared_empty(t.shape, t.dtype, keep)
    s.copy_(t)
    return s


def _send(conn, msg) -> None:
    """``conn.send`` that raises BrokenPipeError when the other end is gone, also where
    SIGPIPE has its default action (the CLI's: writing to a dead pipe would end the process)."""
    if not hasattr(signal, "pthread_sigmask"):
        conn.send(msg)
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGPIPE})
    try:
        conn.send(msg)
    finally:
        try:
            signal.sigtimedwait({signal.SIGPIPE}, 0)  # drop the SIGPIPE a failed write raised
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _actor_worker(engine: "AWREngine", conn) -> None:
    """The forked worker: runs actor phases of runs [0, split) on the shared stacks, then (when
    told) helps with the value pass, until told to stop. Ends with its parent, however the
    parent ends (killed included)."""
    parent_pid = engine._parent_pid
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    torch.set_num_threads(1)
    try:
        if os.getppid() != parent_pid:
            raise EOFError
        while True:
            msg = conn.recv()
            if msg is None:
                break
            steps, help_rows = msg
            shm = engine._shm
            t0 = time.perf_counter()
            loss = engine.actor_runs(shm["weights"], shm["idx"][:steps], 0, engine.split)
            shm["loss"][:engine.split].copy_(loss)
            t1 = time.perf_counter()
            if help_rows:
                while not shm["ready"].wait(1.0):
                    if os.getppid() != parent_pid:
                        raise EOFError
                engine._shared_rows.work()
            conn.send(("ok", t1 - t0))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    except BaseException as e:  # noqa: BLE001  (reported to the parent, which raises)
        try:
            conn.send(("error", f"{type(e).__name__}: {e}"))
        except Exception:  # noqa: BLE001
            pass
    finally:
        os._exit(0)


def supports(algo) -> bool:
    """Whether :class:`AWREngine` can train this AWR (a fixed-std Gaussian or a categorical
    policy; a learned std takes AWR's autograd path)."""
    cfg = algo.actor.cfg
    return cfg.kind == "categorical" or (cfg.kind == "gaussian" and cfg.std is not None
                                         and not cfg.tanh_mean)


def _same(tensors: list[torch.Tensor]) -> bool:
    t0 = tensors[0]
    return all(t is t0 or (t.shape == t0.shape and torch.equal(t, t0)) for t in tensors[1:])


class AWREngine:
    """K AWR runs (:class:`~oprl_cli.rl.awr.AWR` objects of one config, on buffers of one size)
    trained in lockstep; see the module docstring. ``train_unit(total)`` runs one iteration of
    every run and returns K metric dicts."""

    def __init__(self, algos: list, buffers: list, overlap: bool | None = None,
                 value_chunk: int | None = None, step_loop: str | None = None):
        """``step_loop``: ``compiled``, ``torch`` or None (``OPRL_ENGINE``, see
        :mod:`oprl_cli.fused`). Off the CPU (the buffers' device): the torch loop and no
        overlap, whatever is asked (see the module docstring)."""

        if not algos or len(algos) != len(buffers):
            raise OprlError("a batch needs one buffer per run")
        a0 = algos[0]
        c0 = config_to_dict(a0.config)
        for a in algos[1:]:
            if config_to_dict(a.config) != c0:
                raise OprlError("the runs of a batch must share one AWR config")
            if a.spaces != a0.spaces:
                raise OprlError("the runs of a batch must have the same observation and action "
                                "spaces")
        if any(not supports(a) for a in algos):
            raise OprlError("the batched AWR engine needs a fixed action_std")
        sizes = {len(b) for b in buffers}
        if len(sizes) != 1:
            raise OprlError(f"the runs of a batch must have datasets of one size, got "
                            f"{sorted(sizes)}")
        cnt = {(a.counters.get("critic_iters", 0), a.counters.get("actor_iters", 0))
               for a in algos}
        if len(cnt) != 1:
            raise OprlError("the runs of a batch are at different iterations; train them in "
                            "separate batches")
        self.algos = algos
        self.K = K = len(algos)
        self.N = N = sizes.pop()
        self.cfg = c = a0.config
        self.discrete = a0.spaces.discrete
        self.device = buffers[0].obs.device
        on_cpu = self.device.type == "cpu"
        if not on_cpu and step_loop == "compiled":
            raise OprlError(f"the compiled step loop runs on the CPU, not {self.device}")
        self.overlap_mode = overlap_mode(overlap) if on_cpu else "off"
        self.overlap = self.overlap_mode != "off"
        # batches per step to gather: shared arrays when every run has the same (relabelled
        # datasets), otherwise the K arrays one after the other (flat index k * N + i)
        self.obs_shared = _same([b.obs for b in buffers])
        self.obs = buffers[0].obs if self.obs_shared else torch.cat([b.obs for b in buffers])
        self.act_shared = _same([b.act for b in buffers])
        self.act = buffers[0].act if self.act_shared else torch.cat([b.act for b in buffers])
        self.offsets = (torch.arange(K, device=self.device) * N).view(K, 1)
        self._val_obs = (self.obs if self.obs_shared else self.obs.view(K, N, -1))
        # rows of next_obs whose value is not that of the next row (per run)
        self._next_rows = []
        for b in buffers:
            if b.next_is_shift:  # e: CPU indices (into numpy arrays), moved to gather
                e = torch.from_numpy(np.flatnonzero(b.ends.cpu().numpy()))
                self._next_rows.append((e, b.next_obs.index_select(0, e.to(self.device))))
            else:
                self._next_rows.append((None, b.next_obs))
        # the K runs' rewards and episode ends one after the other, for one TD(lambda) call
        self._rew = np.concatenate([b.rew.cpu().numpy() for b in buffers])
        self._ends = np.concatenate([b.ends.cpu().numpy() for b in buffers])
        self._done = np.concatenate([b.done.cpu().numpy().astype(bool) for b in buffers])
        self._breaks = np.arange(1, K) * N - 1
        self.value_chunk = int(value_chunk or c.value_chunk)
        self.critic = StackedMLP([a.critic for a in algos])
        self.actor = StackedMLP([a.actor.net for a in algos])
        # the step loop: compiled (a block of steps per call) or pure torch (OPRL_ENGINE)
        if step_loop not in (None, "auto", "compiled", "torch"):
            raise OprlError(f"step_loop {step_loop!r}: compiled, torch or auto")
        self.lib = (None if step_loop == "torch" or not on_cpu
                    else fused.library(required=step_loop == "compiled" or None))
        self.engine = "torch" if self.lib is None else "compiled"
        for a in algos:
            a.step_loop = self.engine  # into the policy files' training record
        self.critic.lib = self.actor.lib = self.lib
        self.critic_opt = StackedSGD(self.critic.params, c.critic_lr, c.critic_momentum)
        self.actor_opt = StackedSGD(self.actor.params, c.actor_lr, c.actor_momentum)
        self.critic_opt.load([a.critic_opt for a in algos], [a.critic for a in algos])
        self.actor_opt.load([a.actor_opt for a in algos], [a.actor.net for a in algos])
        self.critic_opt.ensure_buffers()
        self.actor_opt.ensure_buffers()
        self.c_it, self.a_it = cnt.pop()
        self._vals: dict | None = None  # value pass of the current critic
        self._closs: dict[int, torch.Tensor] = {}  # critic phase -> (K,) mean loss
        if self.c_it > self.a_it:  # resumed with the critic ahead: its phase's loss
            self._closs[self.a_it] = torch.tensor(
                [float(a.counters.get("critic_loss_ahead", 0.0)) for a in algos],
                device=self.device)
        self._pool: ThreadPoolExecutor | None = None
        self._shm: dict | None = None  # the actor worker's shared tensors
        self._shm_keep: list = []  # their mappings
        self._worker = None  # (process, connection)
        self.block = 128  # steps whose batches are gathered at once
        self.split = self._plan_split()  # actor phases of runs [0, split) | [split, K)
        self._views: dict = {}
        self.timing = {"critic": 0.0, "values": 0.0, "actor": 0.0, "unit": 0.0}

    def _plan_split(self) -> int:
        """Where the runs' actor phases are cut between the worker (runs [0, split)) and this
        process (the critic phase and value pass of every run, then the actor phases of runs
        [split, K)): balances the two by a fixed model of their multiply-adds, so the cut, and
        so every number, does not depend on timings. K = 1: the worker takes the actor phase
        and then helps with the value pass."""
        def macs(net: StackedMLP) -> int:
            return sum(int(w.shape[1]) * int(w.shape[2]) for w in net.W)

        c, B = self.cfg, self.cfg.batch_size
        a = 3 * B * c.actor_steps * macs(self.actor)
        cv = 3 * B * c.critic_steps * macs(self.critic) + self.N * macs(self.critic)
        if a <= 0:
            return self.K
        return int(min(self.K, max(1, round(self.K * (cv + a) / (2 * a)))))

    def _ranges(self) -> list[tuple[int, int]]:
        return [(0, self.split)] + ([(self.split, self.K)] if self.split < self.K else [])

    def _actor_view(self, r0: int, r1: int):
        """(stacked MLP, SGD) of runs [r0, r1) of the actor: views of the full stacks."""
        key = (r0, r1)
        if key not in self._views:
            if (r0, r1) == (0, self.K):
                self._views[key] = (self.actor, self.actor_opt)
            else:
                net = StackedMLP.__new__(StackedMLP)
                net.n_layers = self.actor.n_layers
                net.lib = self.actor.lib
                net.W = [w[r0:r1] for w in self.actor.W]
                net.b = [b[r0:r1] for b in self.actor.b]
                net.params = [t for i in range(net.n_layers) for t in (net.W[i], net.b[i])]
                opt = StackedSGD(net.params, self.actor_opt.lr, self.actor_opt.momentum)
                if self.actor_opt.bufs is not None:
                    opt.bufs = [b[r0:r1] for b in self.actor_opt.bufs]
                self._views[key] = (net, opt)
        return self._views[key]

    # ---- dataset-wide quantities ----
    @torch.no_grad()
    def _stacked_values(self, x: torch.Tensor) -> torch.Tensor:
        """(K, n) critic values in reward units of x (n, d) shared or (K, n, d)."""
        scale = 1.0 / (1.0 - self.cfg.discount)
        n = x.shape[-2]
        out = torch.empty(self.K, n, 1)
        ch = self.value_chunk
        bufs: list = []
        for i in range(0, n, ch):
            self.critic.evaluate_into(x[..., i:i + ch, :], out[:, i:i + ch], bufs)
        return out.squeeze_(-1).mul_(scale)

    def value_rows(self) -> "_Chunks":
        """The main part of a value pass (every state of every run), to be computed by calling
        ``work()`` from one thread or several."""
        return _Chunks(self.critic, self._val_obs, self.K, self.value_chunk)

    def value_pass(self, rows: "_Chunks | None" = None) -> dict:
        """Values, TD(lambda) returns and advantage weights of every run under the current
        critic (AWR steps 1 and 3); ``rows``: its main part, already computed."""
        t0 = time.perf_counter()
        c = self.cfg
        if rows is None:
            rows = self.value_rows()
            rows.work()
        v_all = rows.out.squeeze(-1).mul_(1.0 / (1.0 - c.discount)).cpu().numpy()
        shift = [r for r in self._next_rows if r[0] is not None]
        if shift:
            m = max(len(r[1]) for r in shift)
            x = torch.zeros(self.K, m, self.obs.shape[-1])
            for k, (e, nx) in enumerate(self._next_rows):
                if e is not None:
                    x[k, :len(nx)] = nx
            v_end = self._stacked_values(x).cpu().numpy()
        full = [k for k, r in enumerate(self._next_rows) if r[0] is None]
        if full:
            v_full = self._stacked_values(torch.stack([self._next_rows[k][1] for k in range(
                self.K)])).cpu().numpy()
        K, N = self.K, self.N
        v_next = np.empty((K, N), np.float32)
        for k in range(K):
            e, _ = self._next_rows[k]
            if e is not None:
                v_next[k, :-1] = v_all[k, 1:]
                v_next[k, e.numpy()] = v_end[k, :len(e)]
            else:
                v_next[k] = v_full[k]
        g = td_lambda_returns(self._rew, v_next.reshape(-1), self._ends, self._done, c.discount,
                              c.td_lambda, breaks=self._breaks).reshape(K, N)
        adv = g - v_all
        a = adv
        if c.normalize_advantages:
            a = (adv - adv.mean(1, keepdims=True)) / (adv.std(1, keepdims=True) + 1e-5)
        w = np.minimum(np.exp(np.minimum(a / c.temperature, 50.0)), c.weight_clip)
        w = w.astype(np.float32)
        stats = [{"value": float(v_all[k].mean()), "adv_std": float(adv[k].std()),
                  "w_mean": float(w[k].mean()), "w_max": float(w[k].max())} for k in range(K)]
        targets = g.astype(np.float32)
        weights = w
        self.timing["values"] += time.perf_counter() - t0
        return {"targets": torch.from_numpy(targets).view(-1).to(self.device),
                "weights": torch.from_numpy(weights).view(-1).to(self.device), "stats": stats}

    # ---- phases ----
    def _indices(self, gens: list[torch.Generator], steps: int) -> torch.Tensor:
        """(steps, K, B) row indices, run k's drawn from its own (CPU) generator."""
        B = self.cfg.batch_size
        return torch.stack([torch.randint(0, self.N, (steps, B), generator=g, device="cpu")
                            for g in gens], 1).to(self.device)

    def _blocks(self, steps: int):
        b = max(1, min(self.block, steps))
        return [(i, min(i + b, steps)) for i in range(0, steps, b)]

    @torch.no_grad()
    def critic_phase(self, targets: torch.Tensor) -> torch.Tensor:
        """``critic_steps`` SGD steps of every run on V(s) -> G; returns the (K,) mean loss."""
        t0 = time.perf_counter()
        c = self.cfg
        K, B = self.K, c.batch_size
        steps = c.critic_steps
        acc = torch.zeros(K)
        if steps <= 0:
            return acc
        idx = self._indices([a.critic_gen for a in self.algos], steps)
        flat = idx + self.offsets
        obs_idx = idx if self.obs_shared else flat
        tgt = targets * (1.0 - c.discount)  # the critic's units
        d = self.obs.shape[-1]
        inv_b = 1.0 / B
        for s0, s1 in self._blocks(steps):
            n = s1 - s0
            X = self.obs.index_select(0, obs_idx[s0:s1].reshape(-1)).view(n, K, B, d)
            T = tgt.index_select(0, flat[s0:s1].reshape(-1)).view(n, K, B, 1)
            D = torch.empty(n, K, B, 1)  # residuals, kept for the loss
            if self.lib is not None:
                opt = self.critic_opt
                fused.sgd_steps(self.lib, self.critic.W, self.critic.b, opt.bufs, "critic", X,
                                Y=T, R=D, lr=opt.lr, momentum=opt.momentum, inv_b=inv_b)
            for j in range(n if self.lib is None else 0):
                v, hs = self.critic.forward(X[j])
                diff = torch.sub(v, T[j], out=D[j])
                self.critic_opt.step(self.critic.backward(hs, diff * inv_b))
            acc.add_(D.square().sum((0, 2, 3)))
        self.timing["critic"] += time.perf_counter() - t0
        return acc.mul_(0.5 / (B * steps))

    def _actor_indices(self) -> torch.Tensor:
        return self._indices([a.actor_gen for a in self.algos], self.cfg.actor_steps)

    def actor_phase(self, weights: torch.Tensor, idx: torch.Tensor | None = None) -> torch.Tensor:
        """``actor_steps`` SGD steps of every run on -w log pi(a|s) (+ the bound penalty);
        returns the (K,) mean loss. ``idx``: the phase's (steps, K, B) indices, drawn from the
        runs' actor generators (drawn here when not given). Runs the ranges of
        :meth:`_ranges` one after the other (the worker and this process run them side by
        side: the same kernels on the same shapes)."""
        t0 = time.perf_counter()
        if self.cfg.actor_steps <= 0:
            return torch.zeros(self.K)
        if idx is None:
            idx = self._actor_indices()
        loss = torch.cat([self.actor_runs(weights, idx, r0, r1) for r0, r1 in self._ranges()])
        self.timing["actor"] += time.perf_counter() - t0
        return loss

    @torch.no_grad()
    def actor_runs(self, weights: torch.Tensor, idx: torch.Tensor, r0: int, r1: int
                   ) -> torch.Tensor:
        """The actor phase of runs [r0, r1); returns their mean losses."""
        c = self.cfg
        K, B = r1 - r0, c.batch_size
        steps = c.actor_steps
        acc = torch.zeros(K)
        net, opt = self._actor_view(r0, r1)
        idx = idx[:, r0:r1]
        flat = idx + self.offsets[r0:r1]
        obs_idx = idx if self.obs_shared else flat
        act_idx = idx if self.act_shared else flat
        d = self.obs.shape[-1]
        inv_b = 1.0 / B
        pol = self.algos[0].actor.cfg
        A = pol.act_dim
        if not self.discrete:
            log_std = math.log(pol.std)
            inv_var = math.exp(-2.0 * log_std)
            const = A * (log_std + 0.5 * math.log(2 * math.pi))
            lam = float(c.bound_loss_weight)
        for s0, s1 in self._blocks(steps):
            n = s1 - s0
            X = self.obs.index_select(0, obs_idx[s0:s1].reshape(-1)).view(n, K, B, d)
            Wt = weights.index_select(0, flat[s0:s1].reshape(-1)).view(n, K, B, 1)
            if self.discrete:
                Ac = self.act.index_select(0, act_idx[s0:s1].reshape(-1)).view(n, K, B, 1)
                if self.lib is not None:
                    fused.sgd_steps(self.lib, net.W, net.b, opt.bufs, "discrete", X, Y=Ac,
                                    Wt=Wt, acc=acc, lr=opt.lr, momentum=opt.momentum,
                                    inv_b=inv_b)
                for j in range(n if self.lib is None else 0):
                    out, hs = net.forward(X[j])
                    a, w = Ac[j], Wt[j]
                    logp_all = torch.log_softmax(out, -1)
                    logp = logp_all.gather(2, a)
                    acc.sub_((w * logp).sum((1, 2)), alpha=inv_b)
                    g = logp_all.exp_()
                    g.scatter_add_(2, a, torch.full_like(logp, -1.0))
                    g.mul_(w * inv_b)
                    opt.step(net.backward(hs, g))
                continue
            Ac = self.act.index_select(0, act_idx[s0:s1].reshape(-1)).view(n, K, B, A)
            Wg = Wt * (-inv_var * inv_b)  # d loss / d mu = -w (a - mu) / (var B)
            R = torch.empty(n, K, B, A)  # residuals a - mu, kept for the loss
            V = torch.empty(n, K, B, A) if lam else None  # violations of [-1, 1]
            if self.lib is not None:
                fused.sgd_steps(self.lib, net.W, net.b, opt.bufs, "gaussian", X, Y=Ac, Wt=Wt,
                                R=R, V=V, lr=opt.lr, momentum=opt.momentum, inv_b=inv_b,
                                inv_var=inv_var, lam=lam)
            for j in range(n if self.lib is None else 0):
                out, hs = net.forward(X[j])
                g = torch.sub(Ac[j], out, out=R[j]) * Wg[j]
                if lam:  # violation of [-1, 1]: mu - clamp(mu, -1, 1)
                    viol = torch.sub(out, out.clamp(-1.0, 1.0), out=V[j])
                    g.add_(viol, alpha=lam * inv_b)
                opt.step(net.backward(hs, g))
            # -mean(w * logp) with logp = -0.5 * inv_var * |a - mu|^2 - const
            sq = R.square().sum(3, keepdim=True).mul_(0.5 * inv_var).add_(const)
            acc.add_((Wt * sq).sum((0, 2, 3)), alpha=inv_b)
            if lam:
                acc.add_(V.square().sum((0, 2, 3)), alpha=0.5 * lam * inv_b)
        return acc.mul_(1.0 / steps)

    # ---- the actor worker process ----
    def _start_worker(self) -> None:
        """Move the actor's and the critic's stacks (and the actor's momentum buffers) into
        shared memory and fork the worker that runs the actor phases."""
        keep = self._shm_keep
        for net in (self.actor, self.critic):
            sh = [_shared_copy(t, keep) for t in net.params]
            net.W = sh[0::2]
            net.b = sh[1::2]
            net.params[:] = sh  # the optimiser holds this list
        self.actor_opt.ensure_buffers()
        if self.actor_opt.bufs is not None:
            self.actor_opt.bufs = [_shared_copy(t, keep) for t in self.actor_opt.bufs]
        self._views = {}
        c = self.cfg
        ctx = mp.get_context("fork")
        self._shm = {
            "weights": _shared_empty((self.K * self.N,), torch.float32, keep),
            "idx": _shared_empty((max(c.actor_steps, 1), self.K, c.batch_size), torch.int64,
                                 keep),
            "loss": _shared_empty((self.K,), torch.float32, keep),
            "ready": ctx.Event(),
        }
        self._shared_rows = _Chunks(self.critic, self._val_obs, self.K, self.value_chunk,
                                    out=_shared_empty((self.K, self.N, 1), torch.float32, keep),
                                    counter=_shared_empty((1,), torch.int64, keep),
                                    lock=ctx.Lock())
        parent, child = ctx.Pipe()
        self._parent_pid = os.getpid()
        proc = ctx.Process(target=_actor_worker, args=(self, child), daemon=True,
                           name="oprl-awr-actor")
        proc.start()
        child.close()
        self._worker = (proc, parent)

    def _worker_failed(self, why: str):
        proc, conn = self._worker
        self._worker = None
        if proc.is_alive():
            proc.terminate()
        proc.join(timeout=5)
        conn.close()
        raise OprlError(f"the AWR actor worker failed: {why}; set OPRL_AWR_OVERLAP=thread (or 0) "
                        "to train without it")

    def _overlapped_in_worker(self, vals: dict):
        """The actor phase of runs [0, split) in the worker, beside the critic phase here, then
        the actor phases of runs [split, K) here, then the value pass by both; returns (the
        (K,) actor loss, (critic loss, the next value pass))."""
        if self._worker is None:
            self._start_worker()
        proc, conn = self._worker
        shm = self._shm
        rows = self._shared_rows
        idx = self._actor_indices()
        shm["ready"].clear()
        rows.reset()
        shm["idx"][:idx.shape[0]].copy_(idx)
        shm["weights"].copy_(vals["weights"])
        try:
            if not proc.is_alive():
                raise BrokenPipeError
            _send(conn, (int(idx.shape[0]), True))
        except (BrokenPipeError, OSError):
            self._worker_failed(f"the process ended (exit code {proc.exitcode})")
        ok = False
        try:
            closs = self.critic_phase(vals["targets"])
            if self.split < self.K:
                t0 = time.perf_counter()
                shm["loss"][self.split:].copy_(
                    self.actor_runs(shm["weights"], shm["idx"][:idx.shape[0]], self.split,
                                    self.K))
                self.timing["actor"] += time.perf_counter() - t0
            shm["ready"].set()
            rows.work()
            ok = True
        finally:
            if not ok:
                shm["ready"].set()  # let the worker finish its part before this one raises
            try:
                status, info = conn.recv()
            except (EOFError, OSError):
                status, info = "error", f"the process ended (exit code {proc.exitcode})"
        if status != "ok":
            self._worker_failed(info)
        self.timing["actor"] += float(info)
        return shm["loss"].clone(), (closs, self.value_pass(rows))

    # ---- one iteration ----
    def train_unit(self, total: int | None = None) -> list[dict[str, float]]:
        """One AWR iteration of every run: the actor phase of iteration ``a_it`` and, side by
        side with it, the critic phase (and value pass) of the next iteration unless ``total``
        iterations are reached. Returns the iteration's metrics of each run. Off the CPU, the
        tensors it makes default to the engine's device."""
        if self.device.type == "cpu":
            return self._train_unit(total)
        with torch.device(self.device):
            return self._train_unit(total)

    def _train_unit(self, total: int | None) -> list[dict[str, float]]:
        t0 = time.perf_counter()
        if self._vals is None:
            self._vals = self.value_pass()
        if self.c_it == self.a_it:  # the critic is not ahead: its phase of this iteration
            self._closs[self.c_it] = self.critic_phase(self._vals["targets"])
            self.c_it += 1
            self._vals = self.value_pass()
        it = self.a_it
        vals = self._vals
        ahead = total is None or self.c_it < total

        if ahead and self.overlap_mode == "process":
            aloss, nxt = self._overlapped_in_worker(vals)
        elif ahead and self.overlap:
            # thread 2: the actor phase, then it helps with the next value pass's rows;
            # this thread: the next critic phase, then the value pass. Each chunk of rows is
            # computed by the same kernel whichever thread takes it: the same numbers.
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="oprl-awr-actor")
            box: dict = {}
            ready = threading.Event()

            def actor_then_help():
                loss = self.actor_phase(vals["weights"])
                ready.wait()
                if "rows" in box:
                    box["rows"].work()
                return loss

            fut = self._pool.submit(actor_then_help)
            try:
                try:
                    closs_next = self.critic_phase(vals["targets"])
                    box["rows"] = rows = self.value_rows()
                finally:
                    ready.set()
                rows.work()
            finally:
                aloss = fut.result()
            nxt = (closs_next, self.value_pass(rows))
        else:
            aloss = self.actor_phase(vals["weights"])
            nxt = (self.critic_phase(vals["targets"]), self.value_pass()) if ahead else None
        self.a_it += 1
        closs = self._closs.pop(it)
        if nxt is not None:
            self._closs[self.c_it] = nxt[0]
            self.c_it += 1
            self._vals = nxt[1]
        c = self.cfg
        out = []
        for k, a in enumerate(self.algos):
            a.counters["critic_iters"] = self.c_it
            a.counters["actor_iters"] = self.a_it
            a.counters["updates"] = a.counters.get("updates", 0) + c.critic_steps + c.actor_steps
            if self.c_it > self.a_it:
                a.counters["critic_loss_ahead"] = float(self._closs[self.a_it][k])
            else:
                a.counters.pop("critic_loss_ahead", None)
            out.append({"critic_loss": float(closs[k]), "actor_loss": float(aloss[k]),
                        **vals["stats"][k]})
        self.write_back()
        self.timing["unit"] += time.perf_counter() - t0
        return out

    def write_back(self) -> None:
        """Copy the stacks into each run's actor and critic modules."""
        self.critic.write_back([a.critic for a in self.algos])
        self.actor.write_back([a.actor.net for a in self.algos])

    def sync_optimizers(self) -> None:
        """Copy the momentum buffers into each run's ``torch.optim.SGD`` state."""
        self.critic_opt.store([a.critic_opt for a in self.algos], [a.critic for a in self.algos])
        self.actor_opt.store([a.actor_opt for a in self.algos],
                             [a.actor.net for a in self.algos])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._worker is not None:
            proc, conn = self._worker
            self._worker = None
            try:
                if proc.is_alive():
                    _send(conn, None)
            except (OSError, ValueError):
                pass
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
            conn.close()


class _Chunks:
    """A dataset-wide critic evaluation handed out chunk by chunk to whichever thread calls
    :meth:`work` (each chunk's output has its own slice of ``out``)."""

    def __init__(self, net: StackedMLP, x: torch.Tensor, K: int, chunk: int,
                 out: torch.Tensor | None = None, counter: torch.Tensor | None = None,
                 lock=None):
        # out / counter / lock: in shared memory and a process lock, for the forked worker
        self.net, self.x, self.chunk = net, x, chunk
        self.n = x.shape[-2]
        self.out = torch.empty(K, self.n, 1) if out is None else out
        self._next = (torch.zeros(1, dtype=torch.int64, device="cpu") if counter is None
                      else counter)
        self._lock = threading.Lock() if lock is None else lock

    def reset(self) -> None:
        self._next.zero_()

    @torch.no_grad()
    def work(self) -> None:
        bufs: list = []
        ch = self.chunk
        while True:
            with self._lock:
                i = int(self._next[0])
                self._next[0] = i + ch
            if i >= self.n:
                return
            self.net.evaluate_into(self.x[..., i:i + ch, :], self.out[:, i:i + ch], bufs)


# ---- the driver of a batch ---------------------------------------------------------------------

def _start_runs(awr, datasets, seeds, config, total, ckpts, resume, refs, shas,
                n_threads, dev) -> tuple[list, list, list]:
    """Each run's AWR (seeded and initialised on the CPU as a single run is, then moved to
    ``dev``), replay buffer and result, resumed from its checkpoint when there is one."""
    algos, buffers, results = [], [], []
    for k in range(len(datasets)):
        torch.manual_seed(seeds[k])
        np.random.seed(seeds[k] % (2 ** 32))
        with torch.device("cpu"):
            algo, spaces, norm = build(awr, datasets[k], config)
        buffers.append(ReplayBuffer(datasets[k], norm, spaces, config.recent_transitions))
        if dev.type != "cpu":
            _move_to(dev, algo, buffers[-1])
        done, wall_before, resumed = 0, 0.0, None
        if ckpts[k] is not None and ckpts[k].exists() and resume:
            done, wall_before = _resume(ckpts[k], algo, "awr", config, seeds[k], shas[k])
            resumed = done
        algo.total_units = total
        algos.append(algo)
        results.append(TrainResult(algo, "awr", config, spaces, seeds[k], done, total,
                                   wall_before, n_threads, resumed_from=resumed, dataset=refs[k],
                                   dataset_sha256=shas[k], dataset_meta=dict(datasets[k].meta)))
    return algos, buffers, results


def train_awr_batch(datasets: list, seeds: list[int], *, config=None, total: int | None = None,
                    threads: int | None = None, checkpoints: list | None = None,
                    checkpoint_every: int | None = None, resume: bool = True,
                    dataset_refs: list[str] | None = None,
                    dataset_sha256s: list[str] | None = None,
                    progress: Callable[[int, int, int, dict], None] | None = None,
                    report_every_s: float = 1.0, overlap: bool | None = None,
                    on_unit: Callable[[int, list], None] | None = None, device=None) -> list:
    """Train K AWR runs (dataset k with seed k) in one batch; returns K
    :class:`~oprl_cli.rl.train.TrainResult` -- each the result that
    :func:`~oprl_cli.rl.train.train` gives that run alone, up to float rounding.

    ``checkpoints``: one path per run (or None); every ``checkpoint_every`` iterations (and at
    least every 5 minutes) each run's checkpoint is written, in the format of a single run's,
    and an interrupted batch started again resumes from them (all runs must be at the same
    iteration). ``progress(k, done, total, metrics)`` reports run k. ``device``: as
    :func:`~oprl_cli.rl.train.train`'s (default the process's).
    """

    awr = algorithm_class("awr")  # by name: oprl_cli.rl.awr imports this module
    K = len(datasets)
    if K == 0 or len(seeds) != K:
        raise OprlError("a batch needs one seed per dataset")
    if config is None or isinstance(config, dict):
        config = make_config(awr, config)
    total = awr.default_length if total is None else int(total)
    every = awr.checkpoint_every if checkpoint_every is None else int(checkpoint_every)
    refs = dataset_refs or [""] * K
    shas = dataset_sha256s or [""] * K
    ckpts = [None if p is None else Path(p) for p in (checkpoints or [None] * K)]
    n_threads = set_threads(1 if threads is None else threads)
    tune_allocator()
    dev = current_device(device)
    algos, buffers, results = _start_runs(awr, datasets, seeds, config, total, ckpts, resume,
                                          refs, shas, n_threads, dev)
    if len({r.units for r in results}) != 1:
        # a kill between writing two runs' checkpoints (a Ray worker killed mid-sweep) leaves
        # them at different iterations; a run cannot be rewound, so the batch starts again from
        # scratch: the same result as an uninterrupted batch, since training is seeded
        warnings.warn(f"the checkpoints of a batch are at iterations "
                      f"{sorted({r.units for r in results})}; training the batch from the start")
        algos, buffers, results = _start_runs(awr, datasets, seeds, config, total, ckpts, False,
                                              refs, shas, n_threads, dev)
    done = results[0].units
    walls = [r.wall_s for r in results]
    engine = AWREngine(algos, buffers, overlap=overlap)
    for a in algos:
        a._engine = engine
    t0 = time.perf_counter()
    last_report, last_ckpt = 0.0, t0
    acc: list[dict[str, float]] = [{} for _ in range(K)]
    n_acc = 0
    if progress is not None:
        for k in range(K):
            progress(k, done, total, {})
    try:
        while done < total:
            ms = engine.train_unit(total)
            done += 1
            for k, m in enumerate(ms):
                for key, v in m.items():
                    acc[k][key] = acc[k].get(key, 0.0) + v
            n_acc += 1
            if on_unit is not None:
                on_unit(done, ms)
            now = time.perf_counter()
            if (done % every == 0 or now - last_ckpt > CHECKPOINT_MAX_AGE_S) and done < total \
                    and any(p is not None for p in ckpts):
                engine.sync_optimizers()
                for r, p, wb in zip(results, ckpts, walls):
                    r.units = done
                    r.wall_s = wb + now - t0
                    if p is not None:
                        write_checkpoint(r, p)
                last_ckpt = time.perf_counter()
            if progress is not None and (now - last_report >= report_every_s or done == total):
                for k in range(K):
                    results[k].metrics = {key: v / n_acc for key, v in acc[k].items()}
                    progress(k, done, total, results[k].metrics)
                acc = [{} for _ in range(K)]
                n_acc = 0
                last_report = now
    finally:
        engine.close()
    wall = time.perf_counter() - t0
    for k, r in enumerate(results):
        if n_acc:
            r.metrics = {key: v / n_acc for key, v in acc[k].items()}
        r.units = done
        r.wall_s = walls[k] + wall
        bad = [key for key, v in r.metrics.items() if not np.isfinite(v)]
        if bad:
            raise OprlError(f"awr diverged (non-finite {', '.join(bad)}) in run {k} of the "
                            "batch; lower the learning rates or normalise the rewards")
    return results
