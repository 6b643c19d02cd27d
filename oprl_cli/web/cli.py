"""Glue for `oprl label --serve` and `oprl label --oracle --remote` (options: cli/label.py)."""

from __future__ import annotations

import json
from pathlib import Path

from oprl_cli.cli.common import emit, log
from oprl_cli.errors import OprlError
from oprl_cli.formats.labels import read_labels
from oprl_cli.interactive import queries_input
from oprl_cli.web.app import NAME_RE
from oprl_cli.web.remote import run_remote
from oprl_cli.web.server import ServeOptions, serve


def label_serve(*, queries, output, active, model, acq, n, epochs, seed, size, fps, host, port,
                annotators, per_pair, gold, gold_rate, instructions, force, as_json) -> None:
    src = queries_input(queries, active, model)
    names = [a.strip() for a in (annotators or "").split(",") if a.strip()]
    if annotators is not None and not names:
        raise OprlError("--annotators: give comma-separated names, e.g. alice,bob")
    opt = ServeOptions(queries=src, output=str(output) if output else None, active=active,
                       model=model, acq=acq, n=n, epochs=epochs, seed=seed, size=size, fps=fps,
                       host=host, port=port, annotators=names, per_pair=per_pair, gold=gold,
                       gold_rate=gold_rate, instructions=instructions, force=force)
    out = serve(opt, log)
    total = len(read_labels(out)) if Path(out).exists() else 0
    emit(out, as_json, labels=total)


def label_remote(url, annotator, teacher, *, seed, think_s, max_answers, latency_log,
                 as_json) -> None:
    if think_s < 0:
        raise OprlError(f"--think-s must be >= 0, got {think_s}")
    if annotator is not None:
        if not NAME_RE.match(annotator):
            raise OprlError(f"--annotator: '{annotator}' is not a plain name (1-40 letters, "
                            "digits or _.@+- characters)")
    res = run_remote(url, annotator, teacher, seed=seed, think_s=think_s,
                     max_answers=max_answers, log=log)
    if latency_log:
        with open(latency_log, "w") as f:
            json.dump({"latencies_s": res.latencies, "answers": res.answers,
                       "acknowledged": res.acknowledged, "conflicts": res.conflicts,
                       "annotator": annotator}, f)
    emit(res.labels_path, as_json, added=res.answers, status=res.status)
