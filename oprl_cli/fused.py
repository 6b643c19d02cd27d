"""The compiled step loop (``fused_steps.c``): built once per machine, loaded with ctypes, and a
pure-torch fallback whenever it cannot be.

What runs through it: the AWR engine's critic and actor steps, a block per call, and its value
pass (:mod:`oprl_cli.rl.awr_batched`); BC's, IQL's, CQL's and BCQ's update (continuous actions,
float32; :class:`LinearAdam`, :class:`IQLStep`, :class:`CQLStep`, :class:`BCQStep`); the
reward ensemble's float32 forward pass on CPU (relabelling, query scoring; :func:`forward_into`
over torch tensors, :func:`forward_numpy` without torch; over every core). ``OPRL_ENGINE`` picks:

* ``auto`` (default): the compiled loop when it builds and loads, otherwise the pure-torch
  loop, with one warning saying why;
* ``compiled``: the compiled loop or a clear error (what CI uses to prove the compiled path);
* ``torch``: always the pure-torch loop (what CI uses to prove the fallback).

The library is plain C over float pointers (no torch header, so a build takes a few seconds)
and links against the BLAS inside ``libtorch_cpu`` (``sgemm_``), the one torch itself calls.
It is compiled with ``-O3 -march=native`` by the C compiler found as ``$CC``, ``cc`` or
``gcc``, into ``$OPRL_CACHE_DIR`` (default ``$XDG_CACHE_HOME/oprl`` or ``~/.cache/oprl``),
under a name that hashes the source, the compiler's version, torch's version and this CPU's
flags, so a cache shared between machines never hands one CPU another's build. ``make``
builds it at install (``python -m oprl_cli.fused --build``); otherwise the first training
does. Builds go to a temporary file and are renamed into place, so concurrent first uses
(pytest -n 2, a sweep's workers) are safe.
"""

from __future__ import annotations

import ctypes
import hashlib
import importlib
import importlib.metadata
import importlib.util
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings
from pathlib import Path

from oprl_cli.errors import OprlError


class _Lazy:
    """A module imported on first use: building and loading the library, and the forward pass
    over numpy arrays (:func:`forward_numpy`, relabelling's), run without importing torch (1.5
    s of a relabelling's start-up); everything else here imports it on first use."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr):
        mod = importlib.import_module(self._name)
        globals()[self._name.rpartition(".")[2]] = mod  # later look-ups go straight to it
        return getattr(mod, attr)


torch = _Lazy("torch")
nn = _Lazy("torch.nn")

SOURCE = Path(__file__).with_name("fused_steps.c")
ENGINES = ("auto", "compiled", "torch")
ABI_VERSION = 5
MODES = {"critic": 0, "gaussian": 1, "discrete": 2}

_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_why_not: str | None = None  # why the compiled loop is unavailable (cached)
_warned = False


def engine_choice() -> str:
    v = os.environ.get("OPRL_ENGINE", "auto").strip().lower() or "auto"
    if v not in ENGINES:
        raise OprlError(f"OPRL_ENGINE={v!r} is not one of {', '.join(ENGINES)}; unset it or "
                        f"pick one")
    return v


def cache_dir() -> Path:
    d = os.environ.get("OPRL_CACHE_DIR")
    if d:
        return Path(d)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "oprl"


def _compiler() -> str | None:
    for c in (os.environ.get("CC"), "cc", "gcc"):
        if c and shutil.which(c):
            return c
    return None


def _cpu_flags() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("flags", "Features")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _torch_lib() -> Path:
    """torch's shared libraries (``libtorch_cpu``'s BLAS), found without importing torch."""
    spec = importlib.util.find_spec("torch")
    if spec is None or spec.origin is None:
        raise OprlError("torch is not installed")
    return Path(spec.origin).parent / "lib"


def _torch_version() -> str:
    return importlib.metadata.version("torch")


def _flags() -> list[str]:
    return ["-O3", "-march=native", "-fno-math-errno", "-fopenmp", "-fPIC", "-shared", "-std=c99"]


def library_path(cc: str) -> Path:
    ver = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    h = hashlib.sha256()
    for part in (SOURCE.read_bytes(), ver.encode(), _torch_version().encode(),
                 _cpu_flags().encode(), " ".join(_flags()).encode(), str(_torch_lib()).encode()):
        h.update(part)
        h.update(b"\0")
    return cache_dir() / f"fused_steps-{h.hexdigest()[:16]}.so"


def build(verbose: bool = False) -> Path:
    """Compile the library into the cache (no-op when it is there); returns its path. Raises
    OprlError saying what failed."""
    if sys.platform != "linux" and sys.platform != "darwin":
        raise OprlError(f"the compiled step loop is built on Linux and macOS, not {sys.platform}")
    cc = _compiler()
    if cc is None:
        raise OprlError("no C compiler (set CC, or install gcc: apt-get install gcc)")
    out = library_path(cc)
    if out.exists():
        return out
    lib = _torch_lib()
    if not any(lib.glob("libtorch_cpu.*")):
        raise OprlError(f"libtorch_cpu not found in {lib}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=out.stem + ".", suffix=".tmp.so", dir=out.parent)
    os.close(fd)
    cmd = [cc, *_flags(), str(SOURCE), "-o", tmp, f"-L{lib}", "-ltorch_cpu", "-lc10",
           f"-Wl,-rpath,{lib}", "-lm"]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            msg = (r.stderr or r.stdout).strip().splitlines()
            raise OprlError(f"building {SOURCE.name} failed: {msg[-1] if msg else r.returncode}"
                            f" (command: {' '.join(cmd)})")
        if verbose:
            print(" ".join(cmd), file=sys.stderr)
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _load() -> ctypes.CDLL:
    path = build()
    lib = ctypes.CDLL(str(path))
    if lib.oprl_abi_version() != ABI_VERSION:
        raise OprlError(f"{path} is of another version; delete it and run again")
    P, I, F, L = ctypes.c_void_p, ctypes.c_int, ctypes.c_float, ctypes.c_int64
    lib.oprl_workspace_floats.restype = L
    lib.oprl_workspace_floats.argtypes = [I, P, I]
    lib.oprl_mlp_sgd_steps.restype = I
    lib.oprl_mlp_sgd_steps.argtypes = [I, I, I, I, I, P, P, P, P, P, P, P, P, P, P, P, P,
                                       F, F, F, F, F, P]
    lib.oprl_mlp_forward.restype = I
    lib.oprl_mlp_forward.argtypes = [I, L, I, P, P, P, P, L, P, L, P, L, I]
    D = ctypes.c_double
    lib.oprl_linear_adam_steps.restype = I
    lib.oprl_linear_adam_steps.argtypes = [I, I, I, I, P, P, P, P, P, P, P, P, P, P, D, D, D,
                                           D, D, F, F, P]
    lib.oprl_iql_step.restype = I
    lib.oprl_iql_step.argtypes = [I, I, I, I, P, P, P, P, P, P, P, I, P, P, P, I, P, P, P, P,
                                  P, I, P, P, P, P, P, P, P, P, P, P, P, P, P]
    lib.oprl_cql_workspace_floats.restype = L
    lib.oprl_cql_workspace_floats.argtypes = [I, I, I, I, I, P, I, P, I]
    lib.oprl_cql_step.restype = I
    lib.oprl_cql_step.argtypes = [I, I, I, I, I, P, P, P, P, P, P, P, I, P, P, P, P, P, P, P,
                                  I, P, P, P, P, P, P, P, P, P, P, P, P, P, P, P, P]
    lib.oprl_bcq_workspace_floats.restype = L
    lib.oprl_bcq_workspace_floats.argtypes = [I, I, I, I, I, I, P, I, P, I, P, I, P]
    lib.oprl_bcq_step.restype = I
    lib.oprl_bcq_step.argtypes = [I, I, I, I, I, I, P, P, P, I, P, P, P, I, P, P, P, P, I, P,
                                  P, P, P, P, P, P, I, P, P, P, P, P, P, P, P, P, P, P, P, P,
                                  P, P, P]
    return lib


def library(required: bool | None = None) -> ctypes.CDLL | None:
    """The loaded library, or None when OPRL_ENGINE=torch or (auto) it cannot be built; with
    OPRL_ENGINE=compiled (or ``required``) a failure is an OprlError."""
    global _lib, _why_not, _warned
    choice = engine_choice()
    if choice == "torch" and not required:
        return None
    need = required or choice == "compiled"
    with _lock:
        if _lib is None and _why_not is None:
            try:
                _lib = _load()
            except (OprlError, OSError, subprocess.SubprocessError) as e:
                _why_not = str(e)
        if _lib is not None:
            return _lib
        if need:
            raise OprlError(f"OPRL_ENGINE=compiled but the compiled step loop is unavailable: "
                            f"{_why_not}")
        if not _warned:
            _warned = True
            warnings.warn(f"the compiled step loop is unavailable ({_why_not}); training uses "
                          f"the pure-torch loop (slower; set OPRL_ENGINE=torch to silence)",
                          stacklevel=2)
        return None


def reset() -> None:
    """Forget the loaded library and why it was unavailable (tests)."""
    global _lib, _why_not, _warned
    with _lock:
        _lib, _why_not, _warned = None, None, False


def engine_name() -> str:
    """'compiled' or 'torch': the step loop a training started now would use."""
    return "compiled" if library() is not None else "torch"


# ---- typed wrappers --------------------------------------------------------------------------

def _ptrs(ts: list[torch.Tensor]):
    return (ctypes.c_void_p * len(ts))(*[t.data_ptr() for t in ts])


def _dims(W: list[torch.Tensor]):
    dims = [W[0].shape[1]] + [w.shape[2] for w in W]
    return (ctypes.c_int * len(dims))(*dims), dims


def _contiguous_f32(ts, what: str) -> None:
    for t in ts:
        if t is not None and (t.dtype != torch.float32 or not t.is_contiguous()
                              or t.device.type != "cpu"):
            raise OprlError(f"compiled step loop: {what} must be contiguous CPU float32 tensors")


def _linears(net: nn.Module) -> list[nn.Linear]:
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


def _flat(lin: list[nn.Linear]) -> list[torch.Tensor]:
    """The layers' parameters in fused_steps.c's torch.nn.Linear order: weight, bias, ..."""
    return [t for m in lin for t in (m.weight, m.bias)]


def _stepped(obj, rc: int, states: list[dict], what: str, names: tuple[str, ...] | None = None):
    """After a compiled step's C call: raise on a failure code (-2: an action index out of
    range), count the step, advance Adam's step counts; with ``names``, the metrics by name."""
    if rc != 0:
        raise OprlError(f"compiled {what} step failed (code {rc}): "
                        + ("an action index out of range" if rc == -2 else "bad arguments"))
    obj.calls += 1
    for st in states:
        st["step"] += 1
    if names is not None:
        return dict(zip(names, obj.metrics.tolist()))
    return None


def sgd_steps(lib: ctypes.CDLL, W: list[torch.Tensor], b: list[torch.Tensor],
              bufs: list[torch.Tensor] | None, mode: str, X: torch.Tensor, *, lr: float,
              momentum: float, inv_b: float, Y: torch.Tensor | None = None,
              Wt: torch.Tensor | None = None, R: torch.Tensor | None = None,
              V: torch.Tensor | None = None, acc: torch.Tensor | None = None,
              inv_var: float = 0.0, lam: float = 0.0) -> None:
    """``X.shape[0]`` SGD steps of the K stacked MLPs ``W`` / ``b`` (``(K, in, out)`` /
    ``(K, 1, out)``) with momentum buffers ``bufs`` (the order of ``params``: W0, b0, W1, ...;
    None when momentum is 0). ``mode``: ``critic`` / ``gaussian`` / ``discrete`` (see
    fused_steps.c for what each computes and the arrays' shapes)."""
    n, K, B = X.shape[:3]
    if W[0].shape[0] != K:
        raise OprlError(f"compiled step loop: a block of {K} runs for {W[0].shape[0]} networks")
    if bufs is None:  # no momentum: the buffers only hold each step's gradient
        if momentum != 0.0:
            raise OprlError("compiled step loop: momentum without momentum buffers")
        bufs = [torch.empty_like(t) for pair in zip(W, b) for t in pair]
    discrete = mode == "discrete"
    _contiguous_f32([*W, *b, *bufs, X, None if discrete else Y, Wt, R, V, acc],
                    "weights, buffers and a block's arrays")
    if discrete and (Y is None or Y.dtype != torch.int64 or not Y.is_contiguous()):
        raise OprlError("compiled step loop: discrete actions must be contiguous int64")
    cdims, dims = _dims(W)
    work = torch.empty(int(lib.oprl_workspace_floats(len(W), cdims, B)))
    p = lambda t: None if t is None else t.data_ptr()  # noqa: E731
    rc = lib.oprl_mlp_sgd_steps(
        MODES[mode], n, K, B, len(W), cdims, _ptrs(W), _ptrs(b), _ptrs(bufs[0::2]),
        _ptrs(bufs[1::2]), p(X), None if discrete else p(Y), p(Y) if discrete else None, p(Wt),
        p(R), p(V), p(acc), lr, momentum, inv_b, inv_var, lam, work.data_ptr())
    if rc != 0:
        raise OprlError(f"compiled step loop failed (code {rc}): "
                        + ("an action index out of range" if rc == -2 else "bad arguments"))


def forward_into(lib: ctypes.CDLL, W: list[torch.Tensor], b: list[torch.Tensor],
                 x: torch.Tensor, out: torch.Tensor, work: list, chunk: int = 4096,
                 threads: int = 1) -> None:
    """out (K, n, d_out) = the K stacked MLPs on x: (n, d) shared by every run, or (K, n, d);
    each run's rows contiguous (slices along n of a contiguous array are). ``work``: a list
    this function keeps its scratch buffer in between calls. ``threads``: OpenMP threads
    sharing the (run, chunk) tasks, each running the BLAS single-threaded."""
    K = W[0].shape[0]
    n = x.shape[-2]
    if x.dim() == 2:
        xs, ok = 0, x.is_contiguous()
    else:
        xs, ok = x.stride(0), x.shape[0] == K and x[0].is_contiguous()
    cdims, dims = _dims(W)
    if not (ok and tuple(out.shape) == (K, n, dims[-1]) and out[0].is_contiguous()
            and x.dtype == out.dtype == torch.float32):
        raise OprlError("compiled forward pass: the rows of each run must be contiguous float32")
    _contiguous_f32([*W, *b], "weights")
    rows = max(1, min(int(chunk), n))
    threads = max(1, int(threads))
    need = threads * 2 * rows * max(dims[1:-1] or [1])
    if not work or work[0].numel() < need:
        work[:] = [torch.empty(need)]
    rc = lib.oprl_mlp_forward(K, n, len(W), cdims, _ptrs(W), _ptrs(b), x.data_ptr(), xs,
                              out.data_ptr(), out.stride(0), work[0].data_ptr(), rows, threads)
    if rc != 0:
        raise OprlError(f"compiled forward pass failed (code {rc})")


def forward_numpy(lib: ctypes.CDLL, W: list, b: list, x, out, work: list, chunk: int = 4096,
                  threads: int = 1) -> None:
    """:func:`forward_into` over numpy arrays, without torch: W[i] (K, in, out) and b[i]
    (K, 1, out) C-contiguous float32, x (n, d) C-contiguous float32 shared by every run, out
    (K, n, d_out) float32 whose rows of each run are contiguous (a slice along n of a
    C-contiguous (K, T, d_out) array is). Same arithmetic, same results."""
    import numpy as np

    K, n = W[0].shape[0], x.shape[0]
    dims = [W[0].shape[1]] + [w.shape[2] for w in W]
    ok = all(a.dtype == np.float32 and a.flags.c_contiguous for a in (*W, *b, x)) and \
        out.dtype == np.float32 and out.shape == (K, n, dims[-1]) and \
        out.strides[1:] == (4 * dims[-1], 4) and x.shape[1] == dims[0]
    if not ok:
        raise OprlError("compiled forward pass: contiguous float32 arrays of matching shapes "
                        "expected")
    cdims = (ctypes.c_int * len(dims))(*dims)
    ptrs = lambda arrs: (ctypes.c_void_p * len(arrs))(*[a.ctypes.data for a in arrs])  # noqa
    rows = max(1, min(int(chunk), n))
    threads = max(1, int(threads))
    need = threads * 2 * rows * max(dims[1:-1] or [1])
    if not work or work[0].size < need:
        work[:] = [np.empty(need, np.float32)]
    rc = lib.oprl_mlp_forward(K, n, len(W), cdims, ptrs(W), ptrs(b), x.ctypes.data, 0,
                              out.ctypes.data, out.strides[0] // 4, work[0].ctypes.data, rows,
                              threads)
    if rc != 0:
        raise OprlError(f"compiled forward pass failed (code {rc})")


def _cached_usable(obj) -> bool:
    """``obj._check()`` once per optimiser state: the check walks every parameter's state, so a
    step reuses its answer until ``load_state_dict`` replaces the state or its groups."""
    opt = obj.opt
    key = (id(opt.state), id(opt.param_groups), len(opt.state))
    if getattr(obj, "_usable_key", None) == key:
        return True
    ok = obj._check()
    obj._usable_key = key if ok else None
    return ok


class LinearAdam:
    """Adam steps of one ``nn.Sequential`` MLP of ``nn.Linear`` + ReLU layers (the policy
    network of behaviour cloning), through ``oprl_linear_adam_steps``: the modules' own
    parameters and the ``torch.optim.Adam`` state's own moment tensors, updated in place, and
    the state's step counts advanced, so that what torch would save is what this saves.
    :meth:`usable` says when the optimiser is one this reproduces (plain Adam, float lr, state
    initialised by a first torch step)."""

    def __init__(self, lib: ctypes.CDLL, net: nn.Module, opt: torch.optim.Optimizer,
                 batch: int):
        self.lib = lib
        self.linears = _linears(net)
        self.params = _flat(self.linears)
        self.opt = opt
        dims = [self.linears[0].in_features] + [m.out_features for m in self.linears]
        self.dims = dims
        self.cdims = (ctypes.c_int * len(dims))(*dims)
        self.B = int(batch)
        self.grads = [torch.empty_like(p) for p in self.params]
        self.work = torch.empty(int(lib.oprl_workspace_floats(len(self.linears), self.cdims,
                                                               self.B)))
        self.loss = torch.empty(1, dtype=torch.float64)
        self.calls = 0  # compiled steps taken

    def usable(self) -> bool:
        return _cached_usable(self)

    def _check(self) -> bool:
        groups = self.opt.param_groups
        ids = {id(p) for g in groups for p in g["params"]}
        if ids != {id(p) for p in self.params} or len(groups) != 1:
            return False
        g = groups[0]
        if (g.get("amsgrad") or g.get("maximize") or g.get("weight_decay", 0) != 0
                or torch.is_tensor(g["lr"]) or g.get("decoupled_weight_decay", False)):
            return False
        for p in self.params:
            st = self.opt.state.get(p)
            if not st or "exp_avg" not in st or p.dtype != torch.float32:
                return False
        return True

    def step(self, mode: str, X: torch.Tensor, Y: torch.Tensor, inv_var: float = 1.0,
             Wt: torch.Tensor | None = None) -> float:
        """One step on a batch: X (B, d) inputs, Y (B, A) actions (gaussian) or (B,) int64
        choices (discrete). Returns the batch's sum of |mu - a|^2 (gaussian) or of
        -log pi(a|s) (discrete)."""
        discrete = mode == "discrete"
        X = X.contiguous()
        Y = Y.contiguous()
        if X.dtype != torch.float32 or X.shape[0] != self.B:
            raise OprlError(f"compiled BC step: a batch of {X.shape[0]} float32 rows, "
                            f"expected {self.B}")
        if discrete != (Y.dtype == torch.int64):
            raise OprlError("compiled BC step: discrete actions must be int64, others float32")
        g = self.opt.param_groups[0]
        st = [self.opt.state[p] for p in self.params]
        step = float(st[0]["step"]) + 1.0
        P = self.params
        rc = self.lib.oprl_linear_adam_steps(
            MODES[mode], 1, self.B, len(self.linears), self.cdims, _ptrs(P), _ptrs(self.grads),
            _ptrs([s["exp_avg"] for s in st]), _ptrs([s["exp_avg_sq"] for s in st]),
            X.data_ptr(), None if discrete else Y.data_ptr(), Y.data_ptr() if discrete else None,
            None if Wt is None else Wt.contiguous().data_ptr(), self.loss.data_ptr(),
            float(g["lr"]), float(g["betas"][0]), float(g["betas"][1]), float(g["eps"]), step,
            1.0 / self.B, float(inv_var), self.work.data_ptr())
        _stepped(self, rc, st, "BC")
        return float(self.loss[0])


def _adam_state_ready(opt: torch.optim.Optimizer, params: list[torch.Tensor],
                      all_params: list[torch.Tensor] | None = None) -> bool:
    """Adam's state made (by a first torch step) for every tensor of ``params``, all at the
    same step count, and every parameter (``all_params``, default ``params``) a contiguous
    float32 CPU tensor: what a compiled step can update in place."""
    sts = [opt.state.get(p) for p in params]
    if any(not st or "exp_avg" not in st for st in sts):
        return False
    step = float(sts[0]["step"])
    return all(float(st["step"]) == step for st in sts) and all(
        p.dtype == torch.float32 and p.device.type == "cpu" and p.is_contiguous()
        for p in (params if all_params is None else all_params))


def _batch_arrays(batch, B: int, what: str) -> list[torch.Tensor]:
    """The batch's obs, act, next_obs, rew, done as contiguous float32 (a compiled step's)."""
    ts = [batch.obs, batch.act, batch.next_obs, batch.rew, batch.done]
    ts = [t.contiguous() if t.dtype == torch.float32 else t.float().contiguous() for t in ts]
    if ts[0].shape[0] != B:
        raise OprlError(f"compiled {what} step: a batch of {ts[0].shape[0]}, expected {B}")
    return ts


def _adam_groups_plain(opt: torch.optim.Optimizer) -> bool:
    """Every group plain Adam (float lr, no weight decay, amsgrad or maximize) with the first
    group's betas and eps: what the compiled steps' one Adam call reproduces."""
    g0 = opt.param_groups[0]
    for g in opt.param_groups:
        if (g.get("amsgrad") or g.get("maximize") or g.get("weight_decay", 0) != 0
                or torch.is_tensor(g["lr"]) or g.get("decoupled_weight_decay", False)
                or tuple(g["betas"]) != tuple(g0["betas"]) or g["eps"] != g0["eps"]):
            return False
    return True


class IQLStep:
    """IQL's update (:class:`oprl_cli.rl.iql.IQL`, continuous actions, float32) through
    ``oprl_iql_step``: the modules' own parameters, the Adam state's own moments (steps
    advanced), the target critics' Polyak update; see fused_steps.c."""

    def __init__(self, lib: ctypes.CDLL, algo):
        self.lib, self.algo = lib, algo
        c = algo.config
        self.q_layers = list(algo.q.layers)
        self.qt_layers = list(algo.q_target.layers)
        self.v_lin = _linears(algo.v)
        self.a_lin = _linears(algo.actor.net)
        self.opt = algo.opt
        self.params = [p for g in self.opt.param_groups for p in g["params"]]
        self.grad = {id(p): torch.zeros_like(p) for p in self.params}
        self.B = int(c.batch_size)
        sp = algo.spaces
        self.dobs, self.dact = sp.obs_dim, sp.act_dim
        dq = [self.q_layers[0].weight.shape[1]] + [m.weight.shape[2] for m in self.q_layers]
        dv = [self.v_lin[0].in_features] + [m.out_features for m in self.v_lin]
        da = [self.a_lin[0].in_features] + [m.out_features for m in self.a_lin]
        self.cd = [(ctypes.c_int * len(d))(*d) for d in (dq, dv, da)]
        n = self.B * (self.dobs + self.dact) + 3 * self.B + sum(
            int(lib.oprl_workspace_floats(len(d) - 1, cd, self.B))
            for d, cd in zip((dq, dv, da), self.cd))
        self.work = torch.empty(n)
        self.metrics = torch.empty(4, dtype=torch.float64)
        self.sizes = (ctypes.c_int64 * len(self.params))(*[p.numel() for p in self.params])
        self.calls = 0  # compiled steps taken

    def usable(self) -> bool:
        return _cached_usable(self)

    def _check(self) -> bool:
        a = self.algo
        c = a.config
        if a.discrete or c.precision != "float32" or a.actor.cfg.std is not None or \
                not a.actor.cfg.tanh_mean or len(self.q_layers[0].weight) != 2:
            return False
        g0 = self.opt.param_groups[0]
        if not _adam_groups_plain(self.opt) or \
                any(g["lr"] != g0["lr"] for g in self.opt.param_groups):
            return False
        return _adam_state_ready(self.opt, self.params)

    def step(self, batch) -> dict[str, float]:
        a = self.algo
        c = a.config
        g0 = self.opt.param_groups[0]
        sts = [self.opt.state[p] for p in self.params]
        G = self.grad
        ql, qtl = self.q_layers, self.qt_layers
        vp, ap = _flat(self.v_lin), _flat(self.a_lin)
        cfg = a.actor.cfg
        hp = (ctypes.c_double * 13)(c.discount, c.reward_scale, c.expectile, c.beta,
                                    c.exp_adv_max, cfg.log_std_min, cfg.log_std_max, c.tau,
                                    float(g0["lr"]), float(g0["betas"][0]),
                                    float(g0["betas"][1]), float(g0["eps"]),
                                    float(sts[0]["step"]) + 1.0)
        ts = _batch_arrays(batch, self.B, "IQL")
        rc = self.lib.oprl_iql_step(
            self.B, self.dobs, self.dact, len(ql), self.cd[0],
            _ptrs([m.weight for m in ql]), _ptrs([m.bias for m in ql]),
            _ptrs([m.weight for m in qtl]), _ptrs([m.bias for m in qtl]),
            _ptrs([G[id(m.weight)] for m in ql]), _ptrs([G[id(m.bias)] for m in ql]),
            len(self.v_lin), self.cd[1], _ptrs(vp), _ptrs([G[id(t)] for t in vp]),
            len(self.a_lin), self.cd[2], _ptrs(ap), _ptrs([G[id(t)] for t in ap]),
            a.actor.log_std.data_ptr(), G[id(a.actor.log_std)].data_ptr(),
            len(self.params), _ptrs(self.params), _ptrs([G[id(p)] for p in self.params]),
            _ptrs([s["exp_avg"] for s in sts]), _ptrs([s["exp_avg_sq"] for s in sts]),
            self.sizes, *[t.data_ptr() for t in ts], hp, self.metrics.data_ptr(),
            self.work.data_ptr())
        return _stepped(self, rc, sts, "IQL", ("v_loss", "q_loss", "actor_loss", "q"))


class CQLStep:
    """CQL's update (:class:`oprl_cli.rl.cql.CQL`, continuous actions, float32, twin critics)
    through ``oprl_cql_step``: the modules' own parameters, the Adam state's own moments (steps
    advanced) with each parameter group's learning rate, the target critics' Polyak update. The
    step's random draws are made here, on the CPU generator, in the order and shapes of the
    torch step's (the actor's noise, then the uniform actions), so that both steps see the same
    numbers; see fused_steps.c."""

    def __init__(self, lib: ctypes.CDLL, algo, chunk_rows: int):
        self.lib, self.algo = lib, algo
        c = algo.config
        self.chunk_rows = int(chunk_rows)
        self.q_layers = list(algo.q.layers)
        self.qt_layers = list(algo.q_target.layers)
        self.a_lin = _linears(algo.actor.net)
        self.opt = algo.opt
        lagrange = c.lagrange_threshold >= 0
        # the tensors the torch step gives a gradient (the others' Adam state is not touched)
        skip = set() if c.auto_alpha else {id(algo.log_alpha)}
        if not lagrange:
            skip.add(id(algo.log_alpha_prime))
        self.params, lrs = [], []
        for g in self.opt.param_groups:
            for p in g["params"]:
                if id(p) not in skip:
                    self.params.append(p)
                    lrs.append(float(g["lr"]) if not torch.is_tensor(g["lr"]) else 0.0)
        self.lrs = (ctypes.c_double * len(lrs))(*lrs)
        self.group_lrs = [g["lr"] for g in self.opt.param_groups]
        self.grad = {id(p): torch.zeros_like(p) for g in self.opt.param_groups
                     for p in g["params"]}
        self.B = int(c.batch_size)
        sp = algo.spaces
        self.dobs, self.dact, self.N = sp.obs_dim, sp.act_dim, int(c.n_actions)
        dq = [self.q_layers[0].weight.shape[1]] + [m.weight.shape[2] for m in self.q_layers]
        da = [self.a_lin[0].in_features] + [m.out_features for m in self.a_lin]
        self.cd = [(ctypes.c_int * len(d))(*d) for d in (dq, da)]
        self.work = torch.empty(int(lib.oprl_cql_workspace_floats(
            self.B, self.dobs, self.dact, self.N, len(dq) - 1, self.cd[0], len(da) - 1,
            self.cd[1], self.chunk_rows)))
        self.metrics = torch.empty(5, dtype=torch.float64)
        self.sizes = (ctypes.c_int64 * len(self.params))(*[p.numel() for p in self.params])
        self.calls = 0  # compiled steps taken

    def usable(self) -> bool:
        return _cached_usable(self) and \
            [g["lr"] for g in self.opt.param_groups] == self.group_lrs

    def _check(self) -> bool:
        a = self.algo
        c = a.config
        if (c.precision != "float32" or a.spaces.discrete or len(self.q_layers[0].weight) != 2
                or a.actor.cfg.kind != "tanh-gaussian" or not c.cql_temperature > 0
                or c.n_actions < 1 or not _adam_groups_plain(self.opt)):
            return False
        return _adam_state_ready(self.opt, self.params,
                                 [p for g in self.opt.param_groups for p in g["params"]])

    def step(self, batch) -> dict[str, float]:
        a = self.algo
        c = a.config
        g0 = self.opt.param_groups[0]
        sts = [self.opt.state[p] for p in self.params]
        G = self.grad
        ql, qtl = self.q_layers, self.qt_layers
        ap = _flat(self.a_lin)
        cfg = a.actor.cfg
        ts = _batch_arrays(batch, self.B, "CQL")
        B, N, A = self.B, self.N, self.dact
        # the torch step's draws, in its order: Actor.rsample's noise, then the uniform actions
        eps = torch.randn((N + 1, 2 * B, A), dtype=torch.float32)
        urand = torch.rand(N, B, A) * 2.0 - 1.0
        hp = (ctypes.c_double * 16)(c.discount, c.reward_scale, c.tau, a.target_entropy,
                                    c.min_q_weight, c.cql_temperature, c.lagrange_threshold,
                                    cfg.log_std_min, cfg.log_std_max, float(c.auto_alpha),
                                    float(c.deterministic_backup), float(g0["betas"][0]),
                                    float(g0["betas"][1]), float(g0["eps"]),
                                    float(sts[0]["step"]) + 1.0, float(self.chunk_rows))
        rc = self.lib.oprl_cql_step(
            B, self.dobs, A, N, len(ql), self.cd[0],
            _ptrs([m.weight for m in ql]), _ptrs([m.bias for m in ql]),
            _ptrs([m.weight for m in qtl]), _ptrs([m.bias for m in qtl]),
            _ptrs([G[id(m.weight)] for m in ql]), _ptrs([G[id(m.bias)] for m in ql]),
            len(self.a_lin), self.cd[1], _ptrs(ap), _ptrs([G[id(t)] for t in ap]),
            a.log_alpha.data_ptr(), G[id(a.log_alpha)].data_ptr(),
            a.log_alpha_prime.data_ptr(), G[id(a.log_alpha_prime)].data_ptr(),
            len(self.params), _ptrs(self.params), _ptrs([G[id(p)] for p in self.params]),
            _ptrs([s["exp_avg"] for s in sts]), _ptrs([s["exp_avg_sq"] for s in sts]),
            self.sizes, self.lrs, *[t.data_ptr() for t in ts], eps.data_ptr(), urand.data_ptr(),
            hp, self.metrics.data_ptr(), self.work.data_ptr())
        return _stepped(self, rc, sts, "CQL", ("q_loss", "cql_gap", "actor_loss", "alpha", "q"))


def _linear_dims(lin: list[nn.Linear]):
    d = [lin[0].in_features] + [m.out_features for m in lin]
    return (ctypes.c_int * len(d))(*d), len(lin)


class BCQStep:
    """BCQ's update (:class:`oprl_cli.rl.bcq.BCQ`, float32, one learning rate) through
    ``oprl_bcq_step``: the modules' own parameters, the Adam state's own moments (steps
    advanced), the target critics' and target perturbation network's Polyak updates. The
    step's random draws are made here, on the CPU generator, in the torch step's order and
    shapes (the VAE's noise, the latents decoded at s', those at s); see fused_steps.c."""

    def __init__(self, lib: ctypes.CDLL, algo):
        self.lib, self.algo = lib, algo
        c = algo.config
        pol = algo.actor
        self.enc, self.dec = _linears(algo.encoder), _linears(pol.decoder.net)
        self.pert, self.pert_t = _linears(pol.perturb.net), _linears(algo.perturb_target.net)
        self.q_layers, self.qt_layers = list(pol.q.layers), list(algo.q_target.layers)
        self.opt = algo.opt
        self.params = [p for g in self.opt.param_groups for p in g["params"]]
        self.grad = {id(p): torch.zeros_like(p) for p in self.params}
        self.B, self.n, self.Lz = int(c.batch_size), int(c.n_samples), int(algo.latent)
        sp = algo.spaces
        self.dobs, self.dact = sp.obs_dim, sp.act_dim
        dq = [self.q_layers[0].weight.shape[1]] + [m.weight.shape[2] for m in self.q_layers]
        self.cdq = (ctypes.c_int * len(dq))(*dq)
        self.cd = [_linear_dims(x) for x in (self.enc, self.dec, self.pert)]
        (de, le), (dg, lg), (dp, lp) = self.cd
        self.work = torch.empty(int(lib.oprl_bcq_workspace_floats(
            self.B, self.dobs, self.dact, self.Lz, self.n, le, de, lg, dg, lp, dp,
            len(self.q_layers), self.cdq)))
        self.metrics = torch.empty(4, dtype=torch.float64)
        self.sizes = (ctypes.c_int64 * len(self.params))(*[p.numel() for p in self.params])
        self.calls = 0  # compiled steps taken

    def usable(self) -> bool:
        return _cached_usable(self)

    def _check(self) -> bool:
        g0 = self.opt.param_groups[0]
        if (self.algo.spaces.discrete or len(self.q_layers[0].weight) != 2
                or not _adam_groups_plain(self.opt)
                or any(g["lr"] != g0["lr"] for g in self.opt.param_groups)):
            return False
        return _adam_state_ready(self.opt, self.params)

    def step(self, batch) -> dict[str, float]:
        c = self.algo.config
        g0 = self.opt.param_groups[0]
        sts = [self.opt.state[p] for p in self.params]
        G = self.grad
        ts = _batch_arrays(batch, self.B, "BCQ")
        B, n, Lz = self.B, self.n, self.Lz
        # the torch step's draws, in its order: the VAE's noise, the decoder's latents at s'
        # (B n rows), then at s
        n1 = torch.randn((B, Lz), dtype=torch.float32)
        n2 = torch.randn(B * n, Lz)
        n3 = torch.randn(B, Lz)
        hp = (ctypes.c_double * 10)(c.discount, c.tau, c.lmbda, c.phi, c.kl_weight,
                                    float(g0["lr"]), float(g0["betas"][0]),
                                    float(g0["betas"][1]), float(g0["eps"]),
                                    float(sts[0]["step"]) + 1.0)
        (de, le), (dg, lg), (dp, lp) = self.cd
        ep, gp_, pp, ptp = _flat(self.enc), _flat(self.dec), _flat(self.pert), _flat(self.pert_t)
        ql, qtl = self.q_layers, self.qt_layers
        rc = self.lib.oprl_bcq_step(
            B, self.dobs, self.dact, Lz, n, le, de, _ptrs(ep), _ptrs([G[id(t)] for t in ep]),
            lg, dg, _ptrs(gp_), _ptrs([G[id(t)] for t in gp_]),
            lp, dp, _ptrs(pp), _ptrs([G[id(t)] for t in pp]), _ptrs(ptp),
            len(ql), self.cdq, _ptrs([m.weight for m in ql]), _ptrs([m.bias for m in ql]),
            _ptrs([m.weight for m in qtl]), _ptrs([m.bias for m in qtl]),
            _ptrs([G[id(m.weight)] for m in ql]), _ptrs([G[id(m.bias)] for m in ql]),
            len(self.params), _ptrs(self.params), _ptrs([G[id(p)] for p in self.params]),
            _ptrs([s["exp_avg"] for s in sts]), _ptrs([s["exp_avg_sq"] for s in sts]),
            self.sizes, *[t.data_ptr() for t in ts], n1.data_ptr(), n2.data_ptr(),
            n3.data_ptr(), hp, self.metrics.data_ptr(), self.work.data_ptr())
        return _stepped(self, rc, sts, "BCQ", ("vae_loss", "q_loss", "actor_loss", "q"))


def main(argv: list[str] | None = None) -> int:
    """``python -m oprl_cli.fused --build``: build the library now (make does, at install);
    prints its path, or says why it cannot be built (exit 0: training falls back)."""
    args = sys.argv[1:] if argv is None else argv
    if args not in (["--build"], []):
        print("usage: python -m oprl_cli.fused [--build]", file=sys.stderr)
        return 2
    try:
        print(build(verbose=True))
    except OprlError as e:
        print(f"oprl: the compiled step loop was not built ({e}); training will use the "
              f"pure-torch loop", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
