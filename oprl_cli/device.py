"""Where torch computes: ``--device auto | cpu | cuda | cuda:N``, resolved in one place.

``auto`` is CUDA when torch sees a GPU, else the CPU. The choice is process-wide
(:func:`use_device`, called once by every command that trains, scores or relabels; it also sets
``OPRL_DEVICE`` so worker processes inherit it) and each compute path asks
:func:`current_device` (or takes an explicit ``device``). Nothing device-specific is ever
written to a file: weights are stored as CPU arrays and loaded onto the CPU, then moved to the
device the run asks for, so a file made on a GPU reads anywhere and vice versa.

The library's own default, when no command chose, is ``OPRL_DEVICE`` or the CPU (so that
importing oprl never touches a GPU by surprise).

Random numbers are drawn on the CPU, whatever the device (:func:`cpu_draw`): a CUDA generator
is another stream, so the same seed would train another model there. Drawn on the CPU and
moved, the numbers -- and so the files -- are the same on every device (and a CPU run's are
those it always drew).
"""

from __future__ import annotations

import os
import re

from oprl_cli.errors import OprlError

CHOICES = "auto, cpu, cuda or cuda:N"
_CURRENT: list = [None]  # the resolved torch.device, once chosen


def resolve_device(spec: str | None = "auto"):
    """``torch.device`` for ``spec``; :class:`OprlError` (one line, exit 2) when it names
    something this machine does not have or a name that is not a device."""
    import torch

    s = "auto" if spec is None else str(spec).strip().lower()
    if s == "auto":
        return torch.device("cuda") if torch.cuda.is_available() else torch.device("cpu")
    if s == "cpu":
        return torch.device("cpu")
    m = re.fullmatch(r"cuda(?::(\d+))?", s)
    if m is None:
        raise OprlError(f"unknown --device '{spec}'; use {CHOICES}")
    if not torch.cuda.is_available():
        why = "this torch is a CPU-only build" if torch.version.cuda is None else \
            "torch sees no CUDA GPU (driver or CUDA_VISIBLE_DEVICES)"
        raise OprlError(f"--device {spec}: {why}; use --device cpu (or auto)")
    n = torch.cuda.device_count()
    if m.group(1) is not None and int(m.group(1)) >= n:
        raise OprlError(f"--device {spec}: torch sees {n} CUDA GPU(s), numbered 0..{n - 1}")
    return torch.device(s)


def use_device(spec: str | None = "auto"):
    """Resolve ``spec`` and make it the process's device (and the inherited ``OPRL_DEVICE``)."""
    dev = resolve_device(spec)
    _CURRENT[0] = dev
    os.environ["OPRL_DEVICE"] = str(dev)
    return dev


def cpu_only_torch() -> bool:
    """Whether the installed torch is a CPU-only build, from its package version ("+cpu"),
    without importing it (so ``auto`` means the CPU)."""
    from importlib import metadata

    try:
        return "+cpu" in metadata.version("torch")
    except metadata.PackageNotFoundError:
        return False


def use_device_lazily(spec: str | None = "auto") -> bool:
    """:func:`use_device`, except that a choice which can only be the CPU (``cpu``, or ``auto``
    with a CPU-only torch) is recorded without importing torch (``OPRL_DEVICE=cpu``; resolved
    on first use). Returns whether the device is known to be the CPU this way."""
    s = "auto" if spec is None else str(spec).strip().lower()
    if s == "cpu" or (s == "auto" and cpu_only_torch()):
        _CURRENT[0] = None
        os.environ["OPRL_DEVICE"] = "cpu"
        return True
    use_device(spec)
    return False


def on_cpu() -> bool:
    """Whether the process's device is the CPU, answered without importing torch when no
    command chose another (see :func:`use_device_lazily`)."""
    if _CURRENT[0] is not None:
        return getattr(_CURRENT[0], "type", str(_CURRENT[0])) == "cpu"
    return (os.environ.get("OPRL_DEVICE") or "cpu").strip().lower() == "cpu"


def current_device(device=None):
    """``device`` resolved when given, else the process's device (see the module docstring)."""
    if device is not None:
        import torch

        return device if isinstance(device, torch.device) else resolve_device(device)
    if _CURRENT[0] is None:
        _CURRENT[0] = resolve_device(os.environ.get("OPRL_DEVICE") or "cpu")
    return _CURRENT[0]


def cpu_draw(draw, *args, device=None, **kw):
    """``draw(*args, **kw)`` (``torch.randn``, ``rand``, ``randint``...) made on the CPU's
    generator (or the ``generator=`` given, a CPU one), then moved to ``device`` (default: torch's
    default device). On the CPU the move is a no-op: the same tensor."""
    import torch

    dev = torch.get_default_device() if device is None else device
    return draw(*args, device="cpu", **kw).to(dev)


def is_cuda(device) -> bool:
    return getattr(device, "type", str(device)) == "cuda"


def describe(device=None) -> str:
    """The device in words for a header: ``cpu``, or ``cuda:0 (NVIDIA H100 80GB HBM3)``."""
    dev = current_device(device)
    if is_cuda(dev):
        import torch

        i = dev.index if dev.index is not None else torch.cuda.current_device()
        return f"cuda:{i} ({torch.cuda.get_device_name(i)})"
    return str(dev)
