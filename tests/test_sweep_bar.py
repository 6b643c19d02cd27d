"""`oprl degradation`'s live progress: a bar per training with its rate, and one for the whole
sweep whose ETA counts only the units this run trains."""

from __future__ import annotations

from rich.progress import Progress, TextColumn

from oprl_cli.cli.degradation import SweepBar


def _bar(clock, interactive=True, every_s=60.0):
    p = Progress(TextColumn("{task.fields[info]}"), get_time=lambda: clock[0], disable=True)
    bar = SweepBar(p, jobs=3, length=100, unit="iteration",
                   format_metrics=lambda m: " ".join(f"{k}={v}" for k, v in m.items()),
                   every_s=every_s)
    bar.interactive = interactive
    return p, bar


def _task(p, name):
    return next(t for t in p.tasks if t.description == name)


def test_rates_eta_and_what_counts_towards_the_sweep():
    clock = [0.0]
    p, bar = _bar(clock)
    # a job resumed at 60: its first 60 iterations are not this run's work
    bar("zero-s0", 60, 100, {})
    bar("gt-s0", 0, 100, {})
    whole = _task(p, "all trainings")
    assert (whole.completed, whole.total) == (0, 240)
    clock[0] = 10.0
    bar("gt-s0", 50, 100, {"loss": 1.0})
    clock[0] = 20.0
    bar("gt-s0", 100, 100, {"loss": 0.5})
    assert _task(p, "gt-s0").fields["info"] == "5 it/s  loss=0.5"
    bar("gt-s0", 1, 1, {"return": 12.5})  # evaluated
    assert _task(p, "gt-s0").fields["info"] == "return 12.5"
    assert _task(p, "gt-s0").completed == 100
    whole = _task(p, "all trainings")
    assert (whole.completed, whole.total) == (100, 240)
    assert whole.fields["info"] == "1/3 trainings done"
    # 50 iterations in the last 10 s, 140 to go: 28 s
    assert whole.time_remaining == 28
    # a job reported only when finished (reused, or run on Ray) counts all its units
    bar("avg-s0", 1, 1, {"return": 3.0})
    whole = _task(p, "all trainings")
    assert (whole.completed, whole.total) == (200, 240)
    assert whole.fields["info"] == "2/3 trainings done"


def test_lines_off_a_terminal(capsys):
    """A line per training at most every ``every_s`` seconds (none at its start), and one
    when it is evaluated."""
    clock = [0.0]
    p, bar = _bar(clock, interactive=False, every_s=15.0)
    bar("gt-s0", 0, 100, {})
    clock[0] = 10.0
    bar("gt-s0", 40, 100, {"loss": 1.0})
    clock[0] = 20.0
    bar("gt-s0", 80, 100, {"loss": 0.5})
    clock[0] = 25.0
    bar("gt-s0", 100, 100, {"loss": 0.25})
    bar("gt-s0", 1, 1, {"return": 7.0})
    err = capsys.readouterr().err.splitlines()
    # 40 iterations in the last 10 s; 220 iterations to go at 4 it/s: 55 s
    assert err == ["gt-s0: it 80/100 4 it/s  loss=0.5 (0/3 trainings done, ETA 55 s)",
                   "gt-s0: return 7 (1/3 trainings done, ETA 50 s)"]
