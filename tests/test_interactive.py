"""`oprl label --interactive`: the real prompt through a pseudo-terminal, crash safety, resume,
image protocols, and live active learning (speculative next queries == sequential reference)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time

import numpy as np
import pytest

pexpect = pytest.importorskip("pexpect")

from conftest import run_cli  # noqa: E402
from web_helpers import make_setup  # noqa: E402
from oprl_cli.formats.labels import (LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_SKIP,  # noqa: E402
                                     read_labels)

PY = sys.executable


# ---- fixtures -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A small maze2d-umaze dataset, a pool, 4 random queries, and a tiny 3-member reward model
    fitted on 3 oracle labels."""
    d = tmp_path_factory.mktemp("interactive")
    data = make_setup(d, length=25)
    lab0 = data["lab0"]
    model = d / "reward.h5"
    r = run_cli("fit-reward", lab0, "-o", model, "--members", "3", "--hidden", "32,32",
                "--epochs", "3", "--lr", "1e-3")
    assert r.code == 0, r.err
    return {**data, "model": model}


def spawn(args, cwd, **env_extra):
    env = dict(os.environ, TERM="dumb", OPRL_IMAGES="none", PYTHONUNBUFFERED="1")
    for k in ("KITTY_WINDOW_ID", "TERM_PROGRAM", "LC_TERMINAL", "COLORTERM", "TMUX",
              "WEZTERM_EXECUTABLE", "OPRL_TTY"):
        env.pop(k, None)
    env.update(env_extra)
    # the default SIGINT disposition in the child, as under an interactive shell: a test run
    # started in the background of a non-interactive shell inherits SIGINT ignored, and Python
    # then installs no KeyboardInterrupt handler, so Ctrl-C on the pty would do nothing
    return pexpect.spawn(PY, ["-m", "oprl_cli", *map(str, args)], cwd=str(cwd), env=env,
                         encoding="utf-8", timeout=60, dimensions=(40, 160),
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def answer(c, pair: int, total: int, key: str):
    c.expect(f"pair {pair} of {total}")
    c.expect("answer \\[")
    c.send(key)


def queries(setup):
    from oprl_cli.formats.queries import read_queries

    return read_queries(setup["q"])


# ---- the prompt through a pty -------------------------------------------------------------------

def test_prompt_answers_undo_skip_equal_quit_then_resume(setup, tmp_path):
    q = queries(setup)
    lab = tmp_path / "labels.h5"
    c = spawn(["label", "--interactive", setup["q"], "-o", lab], setup["dir"])
    answer(c, 1, 4, "1")            # A
    answer(c, 2, 4, "=")            # equal ...
    answer(c, 3, 4, "u")            # ... undone: pair 2 is asked again
    c.expect("pair 2 of 4")
    c.expect("undone: equal")
    c.expect("answer \\[")
    c.send("b")                     # B
    answer(c, 3, 4, "s")            # skip
    c.expect("pair 4 of 4")
    c.expect("answer \\[")
    c.send("?")
    c.expect("keys: 1 or a")
    c.send("r")
    c.expect("replaying")
    c.send("x")
    c.expect("unknown key")
    c.send("q")
    c.expect(str(lab))
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 0
    got = read_labels(lab)
    assert got.label.tolist() == [LABEL_A, LABEL_B, LABEL_SKIP]
    assert got.start_a.tolist() == q.start_a[:3].tolist()
    assert got.start_b.tolist() == q.start_b[:3].tolist()
    assert got.pair_index.tolist() == q.pair_index[:3].tolist()
    assert all(t.startswith("human:") for t in got.teacher)
    assert np.all(np.diff(got.time) >= 0)
    # resume: only the unanswered pair is asked
    c = spawn(["label", "--interactive", setup["q"], "-o", lab], setup["dir"])
    c.expect("resuming")
    answer(c, 4, 4, "2")
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 0
    got = read_labels(lab)
    assert got.label.tolist() == [LABEL_A, LABEL_B, LABEL_SKIP, LABEL_B]
    assert got.start_a.tolist() == q.start_a.tolist()
    # all answered: a re-run asks nothing (needs no terminal) and prints the path
    r = run_cli("label", "--interactive", setup["q"], "-o", lab, env={"OPRL_TTY": "none"})
    assert r.code == 0 and r.out == f"{lab}\n" and "answered already" in r.err
    assert len(read_labels(lab)) == 4


def test_keys_come_from_the_tty_when_stdin_is_a_pipe(setup, tmp_path):
    lab = tmp_path / "piped.h5"
    out = tmp_path / "stdout.txt"
    cmd = f"echo {setup['q']} | {PY} -m oprl_cli label --interactive -o {lab} > {out}"
    env = dict(os.environ, TERM="dumb", OPRL_IMAGES="none")
    c = pexpect.spawn("bash", ["-c", cmd], cwd=str(setup["dir"]), env=env, encoding="utf-8",
                      timeout=60)
    for k, key in enumerate(["1", "2", "=", "a"]):
        answer(c, k + 1, 4, key)
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 0
    assert out.read_text() == f"{lab}\n"  # stdout carries only the labels path
    assert read_labels(lab).label.tolist() == [LABEL_A, LABEL_B, LABEL_EQUAL, LABEL_A]


def test_sigkill_mid_session_loses_no_answer(setup, tmp_path):
    lab = tmp_path / "killed.h5"
    c = spawn(["label", "--interactive", setup["q"], "-o", lab], setup["dir"])
    answer(c, 1, 4, "2")
    answer(c, 2, 4, "1")
    answer(c, 3, 4, "=")
    c.expect("pair 4 of 4")  # shown only after answer 3 is on disk
    c.kill(signal.SIGKILL)
    c.close(force=True)
    got = read_labels(lab)  # valid file
    assert got.label.tolist() == [LABEL_B, LABEL_A, LABEL_EQUAL]
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".tmp")]
    # Ctrl-C: exit 130, the terminal restored, the answers kept
    c = spawn(["label", "--interactive", setup["q"], "-o", lab], setup["dir"])
    answer(c, 4, 4, "\x03")
    c.expect("interrupted")
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 130
    assert read_labels(lab).label.tolist() == [LABEL_B, LABEL_A, LABEL_EQUAL]
    c = spawn(["label", "--interactive", setup["q"], "-o", lab], setup["dir"])
    answer(c, 4, 4, "s")
    c.expect(pexpect.EOF)
    c.close()
    assert read_labels(lab).label.tolist() == [LABEL_B, LABEL_A, LABEL_EQUAL, LABEL_SKIP]


@pytest.mark.parametrize("env, reply, marker", [
    ({"TERM": "xterm-kitty", "KITTY_WINDOW_ID": "1"}, None, "\x1b_Ga=T"),
    ({"TERM": "xterm-256color", "TERM_PROGRAM": "iTerm.app"}, None, "\x1b]1337;File="),
    ({"TERM": "xterm-256color"}, "\x1b[?62;4;22c", "\x1bP0;1;0q"),  # sixel via DA1
    ({"TERM": "xterm-256color", "COLORTERM": "truecolor"}, "\x1b[?62;22c", "\u2580"),
])
def test_inline_image_protocols(setup, tmp_path, env, reply, marker):
    c = spawn(["label", "--interactive", setup["q"], "-o", tmp_path / "l.h5", "--size", "64"],
              setup["dir"], OPRL_IMAGES="", **env)
    if reply is not None:
        c.expect_exact("\x1b[c")  # the DA1 query
        c.send(reply)
    c.expect_exact("pair 1 of 4")
    c.expect_exact(marker)
    c.send("1")
    c.expect_exact("pair 2 of 4")
    c.send("q")
    c.expect(pexpect.EOF)
    c.close()
    assert c.exitstatus == 0
    assert read_labels(tmp_path / "l.h5").label.tolist() == [LABEL_A]


def test_detect_protocol_from_environment():
    from oprl_cli.interactive.terminal import detect_protocol

    assert detect_protocol(None, {"TERM": "xterm-kitty"}) == "none"  # no tty
    assert detect_protocol(None, {"OPRL_IMAGES": "sixel"}) == "sixel"

    class NoReply:
        def query(self, *a, **k):
            return ""

    t = NoReply()
    assert detect_protocol(t, {"TERM": "xterm-kitty"}) == "kitty"
    assert detect_protocol(t, {"TERM": "xterm", "KITTY_WINDOW_ID": "3"}) == "kitty"
    assert detect_protocol(t, {"TERM": "xterm", "TERM_PROGRAM": "WezTerm"}) == "iterm"
    assert detect_protocol(t, {"TERM": "xterm", "LC_TERMINAL": "iTerm2"}) == "iterm"
    assert detect_protocol(t, {"TERM": "dumb", "KITTY_WINDOW_ID": "3"}) == "none"
    assert detect_protocol(t, {"TERM": "screen", "TMUX": "1", "KITTY_WINDOW_ID": "3",
                               "COLORTERM": "truecolor"}) == "blocks"
    assert detect_protocol(t, {"TERM": "xterm"}) == "none"


# ---- the session logic without a terminal -------------------------------------------------------

class ScriptUI:
    """A UI whose 'person' answers from a script; records what was shown."""

    def __init__(self, keys, delay=0.0):
        from oprl_cli.interactive.session import KEYMAP

        self.keys = list(keys)
        self.keymap = KEYMAP
        self.delays = list(delay) if isinstance(delay, (list, tuple)) else [delay]
        self.n = 0
        self.shown = []
        self.messages = []

    def show(self, view):
        self.shown.append(view.pair)
        if view.render is not None:
            view.render()

    def next_action(self, view):
        d = self.delays[self.n % len(self.delays)]
        self.n += 1
        if d:
            time.sleep(d)
        return self.keymap.get(self.keys.pop(0), "unknown") if self.keys else "quit"

    def message(self, text):
        self.messages.append(text)

    def replay(self, view):
        self.messages.append("replay")

    def help(self, view):
        self.messages.append("help")


def test_session_logic_and_store(setup, tmp_path):
    from oprl_cli.formats.common import Provenance
    from oprl_cli.interactive.session import (LabelStore, Pair, Session, StaticSource,
                                              run_session)

    q = queries(setup)
    pairs = [Pair(int(a), int(b), int(n), int(i)) for a, b, n, i in
             zip(q.start_a, q.start_b, q.length, q.pair_index)]
    path = tmp_path / "s.h5"

    def new():
        store = LabelStore(path, q.dataset, q.dataset_sha256, q.pool_sha256, Provenance())
        return Session(store, StaticSource(pairs), "human:test")

    s = new()
    ui = ScriptUI(["u", "a", "?", "b", "u", "u", "=", "q"])
    assert run_session(s, ui) == "quit"
    assert "nothing to undo" in ui.messages and "help" in ui.messages
    # a, b, undo (b), undo (a), = : one answer, 'equal' on the first pair
    got = read_labels(path)
    assert got.label.tolist() == [LABEL_EQUAL] and got.start_a[0] == pairs[0].start_a
    assert [p.start_a for p in ui.shown] == [pairs[i].start_a for i in (0, 1, 2, 1, 0, 1)]
    # resume: first question is the second pair; a pair given swapped counts as answered
    s = new()
    assert s.current() == pairs[1]
    swapped = Pair(pairs[1].start_b, pairs[1].start_a, pairs[1].length)
    s.store.add(swapped, LABEL_B, "human:test")
    assert s.current() == pairs[2]
    assert s.progress().done == 2 and s.progress().total == 4
    ui = ScriptUI(["1", "s"])
    assert run_session(s, ui) == "done"
    assert read_labels(path).label.tolist() == [LABEL_EQUAL, LABEL_B, LABEL_A, LABEL_SKIP]
    # labels for another dataset are refused
    from oprl_cli.errors import FormatError

    with pytest.raises(FormatError, match="another dataset"):
        LabelStore(path, "x", "0" * 64, None, Provenance())


# ---- live active learning -----------------------------------------------------------------------

def _state_dict_equal(a, b) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(np.array_equal(sa[k], sb[k]) for k in sa)


def assert_refits_are_fit_reward_chains(cli, tmp_path, model_path, base, rows, seed, final,
                                        pool=None):
    """The live session's models against the separate commands: after each answer that is not a
    skip, the model changed and equals `oprl fit-reward <labels so far> --init <previous model>
    --epochs 1 --seed <step seed>`; after a skip it is the previous model. With ``pool``, the
    pair asked before each answer is also the one `oprl query --model <model> --labels <labels
    so far> -n 1 --seed <step seed>` picks (``pool``: the pool file)."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.labels import concat_labels, write_labels
    from oprl_cli.formats.queries import read_queries
    from oprl_cli.interactive.live import labels_slice, step_seed
    from oprl_cli.reward.model import load_reward_model

    states = []
    s = final
    while s.parent is not None:
        states.append(s)
        s = s.parent
    states.reverse()
    assert len(states) == len(rows)
    prev_path, prev = model_path, load_reward_model(model_path)
    cfg = prev.config
    for j in range(len(rows)):
        so_far = tmp_path / f"chain-labels-{j}.h5"
        write_labels(concat_labels(base, labels_slice(rows, slice(0, j))), so_far,
                     Provenance.make())
        if pool is not None:
            q = tmp_path / f"chain-q-{j}.h5"
            r = cli("query", pool, "--model", prev_path, "--labels", so_far,
                    "--acq", "ensem-dis", "-n", "1", "--seed", str(step_seed(seed, j, 2)),
                    "-o", q)
            assert r.code == 0, r.err
            assert int(read_queries(q).pair_index[0]) == int(rows.pair_index[j]), j
        model = states[j].model
        if int(rows.label[j]) == LABEL_SKIP:
            assert model is states[j - 1].model if j else True
            continue
        labs = tmp_path / f"chain-labels-{j}-answered.h5"
        write_labels(concat_labels(base, labels_slice(rows, slice(0, j + 1))), labs,
                     Provenance.make())
        out = tmp_path / f"chain-model-{j}.h5"
        r = cli("fit-reward", labs, "--init", prev_path, "--epochs", "1", "--lr", str(cfg.lr),
                "--batch-size", str(cfg.batch_size), "--seed", str(step_seed(seed, j + 1, 1)),
                "-o", out)
        assert r.code == 0, r.err
        cli_model = load_reward_model(out)
        assert not _state_dict_equal(cli_model, prev), f"answer {j}: the refit changed nothing"
        sa, sb = model.state_dict(), cli_model.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            np.testing.assert_allclose(sa[k], sb[k], rtol=0, atol=1e-6, err_msg=f"answer {j}: {k}")
        prev_path, prev = out, cli_model


def test_live_speculation_equals_sequential_reference(setup, tmp_path, cli):
    """Answers (with skip, equal and undo) through the speculative session: every pair shown is
    the one a plain sequential refit-and-pick from the same labels and seeds would ask."""
    from oprl_cli.formats.common import Provenance
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.interactive.terminal import RenderCache
    from oprl_cli.interactive.live import (ActiveSource, LiveLearner, Speculator,
                                           labels_slice)
    from oprl_cli.interactive.session import LabelStore, Session, run_session
    from oprl_cli.reward.model import load_reward_model
    from oprl_cli.reward.pool import load_dataset_checked

    pool = read_pool(setup["pool"])
    ds, _ = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=setup["pool"])
    model = load_reward_model(setup["model"])
    path = tmp_path / "live.h5"
    import shutil

    shutil.copy(setup["lab0"], path)
    store = LabelStore(path, pool.dataset, pool.dataset_sha256, pool.sha256, Provenance())
    first = len(store.labels)
    base = labels_slice(store.labels, slice(0, first))
    class SlowLearner(LiveLearner):  # transitions outlast the answers: forces cancellations
        def refit(self, *a, **k):
            time.sleep(0.15)
            return super().refit(*a, **k)

    learner = SlowLearner(ds, pool, "ensem-dis", model, seed=5, epochs=1)
    cache = RenderCache(ds, 48, want_gif=False)
    spec = Speculator(learner, on_ready=lambda st: cache.prefetch([learner.pair(st.pair)]))
    source = ActiveSource(learner, spec, 6, first, learner.initial(base))
    session = Session(store, source, "human:test")
    # some answers come at once (speculation still running: cancellations), some after a
    # pause long enough for the successors to be ready (hits)
    ui = ScriptUI(["1", "2", "s", "=", "u", "2", "1", "1", "2"], delay=[1.0, 0.0])
    try:
        assert run_session(session, ui, render_for=cache.lazy) == "done"
    finally:
        source.close()
        cache.close()
    rows = labels_slice(store.labels, slice(first, None))
    assert (rows.label != LABEL_SKIP).sum() == 6
    assert rows.label.tolist() == [LABEL_A, LABEL_B, LABEL_SKIP, LABEL_B, LABEL_A, LABEL_A,
                                   LABEL_B]
    # the reference: a fresh learner, no threads, recomputing from scratch for each prefix
    ref = LiveLearner(ds, pool, "ensem-dis", model, seed=5, epochs=1)
    for j in range(len(rows)):
        st = ref.replay(base, labels_slice(rows, slice(0, j)))
        assert st.pair == int(rows.pair_index[j]), f"answer {j}: shown pair differs"
    final = ref.replay(base, rows)
    assert final.pair == source.state.pair
    assert _state_dict_equal(final.model, source.state.model)
    assert spec.hits > 0  # some successors were ready when the answer came
    assert spec.cancelled > 0  # and some speculative work was stopped when the answer came
    # shown: p0 p1 p2 p3 (answered equal) X (the pair after 'equal') p3 (asked again after undo)
    shown = [p.pair_index for p in ui.shown]
    assert shown[:4] == rows.pair_index[:4].tolist() and shown[5] == shown[3]
    assert shown[6:] == rows.pair_index[4:].tolist()
    assert_refits_are_fit_reward_chains(cli, tmp_path, setup["model"], base, rows, 5, final)


def test_cancellable_model_is_bit_identical(setup):
    from oprl_cli.interactive.live import Cancelled, CancellableModel
    from oprl_cli.reward.model import load_reward_model

    model = load_reward_model(setup["model"])
    obs = np.random.default_rng(0).normal(size=(20_000, 4)).astype(np.float32)
    wrapped = CancellableModel(model, lambda: False)
    assert np.array_equal(wrapped.state_rewards(obs, seed=3), model.state_rewards(obs, seed=3))
    assert wrapped.num_samples == model.num_samples
    calls = []

    def stop():
        calls.append(1)
        return len(calls) > 1

    with pytest.raises(Cancelled):
        CancellableModel(model, stop).state_rewards(obs)


def test_live_cli_oracle_resume_and_settings_check(setup, tmp_path, cli):
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.interactive.live import LiveLearner, labels_slice, sidecar_path
    from oprl_cli.reward.model import load_reward_model
    from oprl_cli.reward.pool import load_dataset_checked

    import shutil

    out = tmp_path / "live.h5"
    shutil.copy(setup["lab0"], out)
    env = {"OPRL_TTY": "none"}
    base_args = ["label", "--interactive", "--oracle", "--active", setup["pool"], "--model",
                 setup["model"], "--acq", "ensem-dis", "--seed", "2", "-o", out]
    r = run_cli(*base_args, "-n", "2", env=env)
    assert r.code == 0, r.err
    assert r.out.strip() == str(out)
    assert sidecar_path(out).exists()
    r = run_cli(*base_args, "-n", "4", "--latency-log", tmp_path / "lat.json", env=env)
    assert r.code == 0, r.err
    assert "resumed" in r.err
    lat = json.loads((tmp_path / "lat.json").read_text())
    assert len(lat["latencies_s"]) == 1  # 2 pairs shown in this run: one answer -> next
    lab = read_labels(out)
    n0 = len(read_labels(setup["lab0"]))
    assert len(lab) == n0 + 4 and all(t.startswith("oracle:") for t in lab.teacher[n0:])
    # same as one uninterrupted sequential run
    pool = read_pool(setup["pool"])
    ds, _ = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=setup["pool"])
    ref = LiveLearner(ds, pool, "ensem-dis", load_reward_model(setup["model"]), seed=2)
    base, rows = labels_slice(lab, slice(0, n0)), labels_slice(lab, slice(n0, None))
    for j in range(4):
        assert ref.replay(base, labels_slice(rows, slice(0, j))).pair == rows.pair_index[j]
    # ... and the same as the chain of separate `oprl query` / `oprl fit-reward --init` commands
    assert_refits_are_fit_reward_chains(cli, tmp_path, setup["model"], base, rows, 2,
                                        ref.replay(base, rows, pick=False), setup["pool"])
    # other settings on the same session: refused with one line
    r = run_cli(*[a if a != "2" else "9" for a in base_args], "-n", "5", env=env)
    assert r.code == 2 and "other settings" in r.err and len(r.err.strip().splitlines()) == 1


def test_live_without_a_model_follows_the_one_rule(setup, tmp_path):
    """No --model: instead of refusing (as before issue 12), live labelling follows
    oprl_cli.reward.loop.scorer_for like `oprl query`: random picks until an answer is usable,
    then a model fitted from the labels picks (tests/test_registry.py checks the sequence)."""
    env = {"OPRL_TTY": "none"}
    r = run_cli("label", "--interactive", "--oracle", "--active", setup["pool"], "-n", "2",
                "-o", tmp_path / "a.h5", env=env)
    assert r.code == 0, r.err
    lab = read_labels(tmp_path / "a.h5")
    assert len(lab) == 2 and all(t.startswith("oracle:") for t in lab.teacher)


def test_bad_interactive_input(setup, tmp_path):
    env = {"OPRL_TTY": "none"}
    r = run_cli("label", "--interactive", setup["q"], "--active", setup["pool"], env=env)
    assert r.code == 2 and "not both" in r.err
    r = run_cli("label", "--interactive", "--oracle", setup["q"], "--images", "png", env=env)
    assert r.code == 2 and "--images" in r.err
    r = run_cli("label", "--interactive", setup["q"], "-o", tmp_path / "b.h5", env=env)
    assert r.code == 2 and "terminal" in r.err and len(r.err.strip().splitlines()) == 1
    assert not (tmp_path / "b.h5").exists()


# ---- image encoders: decode what was emitted and compare with the picture -----------------------

def _decode_sixel(data: bytes) -> np.ndarray:
    import re

    s = data.decode()
    assert s.startswith("\x1bP0;1;0q") and s.endswith("\x1b\\")
    body = s[len("\x1bP0;1;0q"):-2]
    m = re.match(r'"1;1;(\d+);(\d+)', body)
    w, h = int(m.group(1)), int(m.group(2))
    body = body[m.end():]
    img = np.zeros((h + 6, w, 3), np.int64)
    pal = {}
    x = y = 0
    color = 0
    i = 0
    while i < len(body):
        ch = body[i]
        if ch == "#":
            m = re.match(r"#(\d+)(;2;(\d+);(\d+);(\d+))?", body[i:])
            color = int(m.group(1))
            if m.group(2):
                pal[color] = [int(m.group(k)) * 255 // 100 for k in (3, 4, 5)]
            i += m.end()
            continue
        if ch == "$":
            x = 0
        elif ch == "-":
            x, y = 0, y + 6
        elif ch == "!":
            m = re.match(r"!(\d+)(.)", body[i:])
            n, c = int(m.group(1)), m.group(2)
            for _ in range(n):
                bits = ord(c) - 63
                for k in range(6):
                    if bits >> k & 1:
                        img[y + k, x] = pal[color]
                x += 1
            i += m.end()
            continue
        else:
            bits = ord(ch) - 63
            for k in range(6):
                if bits >> k & 1:
                    img[y + k, x] = pal[color]
            x += 1
        i += 1
    return img[:h]


def test_sixel_encoding_round_trips():
    from oprl_cli.interactive.terminal import sixel_encode

    rng = np.random.default_rng(0)
    img = np.zeros((20, 30, 3), np.uint8)
    img[:, :15] = (255, 0, 0)
    img[5:13, 10:25] = (0, 0, 255)
    img[17:, :] = (0, 200, 0)
    img[0, 29] = rng.integers(0, 255, 3)
    dec = _decode_sixel(sixel_encode(img, colors=16))
    assert dec.shape == img.shape
    assert np.abs(dec - img.astype(np.int64)).max() <= 6  # sixel colours are in percent


def test_blocks_encoding_round_trips():
    import re

    from oprl_cli.interactive.terminal import blocks_encode

    img = np.zeros((8, 6, 3), np.uint8)
    img[:4] = (250, 10, 10)
    img[4:, 3:] = (10, 10, 250)
    out = blocks_encode(img, max_cols=80, max_rows=40)
    lines = out.rstrip("\r\n").split("\r\n")
    assert len(lines) == 4  # 8 pixel rows -> 4 cell rows of upper-half blocks
    dec = np.zeros((8, 6, 3), np.int64)
    for r, line in enumerate(lines):
        x = 0
        fg = bg = None
        for m in re.finditer(r"\x1b\[38;2;(\d+);(\d+);(\d+);48;2;(\d+);(\d+);(\d+)m|\u2580", line):
            if m.group(0) == "\u2580":
                dec[2 * r, x], dec[2 * r + 1, x] = fg, bg
                x += 1
            else:
                g = [int(v) for v in m.groups()]
                fg, bg = g[:3], g[3:]
        assert x == 6
    assert np.array_equal(dec, img.astype(np.int64))


def test_ctrl_c_caught_by_another_thread_still_ends_a_key_wait():
    # the kernel may deliver a process-directed SIGINT to any thread that does not block it (a
    # torch or renderer thread); that does not interrupt the main thread's select(), so a key
    # wait must wake up on its own for Python to run the handler (terminal.SIGNAL_POLL_S)
    import threading

    from oprl_cli.interactive.terminal import Tty

    master, slave = os.openpty()
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    tty = Tty(os.ttyname(slave))

    def other_thread():
        time.sleep(0.3)
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)  # to this thread, not main
        time.sleep(3.0)
        os.write(master, b"x\n")  # ends a wait that missed the signal

    th = threading.Thread(target=other_thread, daemon=True)
    try:
        with tty:
            th.start()
            t0 = time.monotonic()
            with pytest.raises(KeyboardInterrupt):
                tty.read_key(None)
            assert time.monotonic() - t0 < 2.0  # not when the key arrives at 3.3 s
    finally:
        signal.signal(signal.SIGINT, old)
        th.join()
        tty.close()
        os.close(master)
        os.close(slave)
