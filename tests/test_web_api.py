"""`oprl label --serve`'s HTTP API: bad input gets the right 4xx, random requests change
nothing, kill -9 loses no acknowledged answer and the session resumes, one server per labels
file, tokens off loopback, --force under the lock, and a labels file begun at the terminal
continues on the page (and the other way round)."""

from __future__ import annotations

import json
import signal
import subprocess

import numpy as np
import pytest

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

from conftest import run_cli  # noqa: E402
from oprl_cli.formats.labels import read_labels  # noqa: E402
from web_helpers import PY, Server, api, make_setup, request  # noqa: E402


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return make_setup(tmp_path_factory.mktemp("webapi"))


def _token(link: str) -> str:
    return link.split("token=", 1)[1]


def test_bad_input_gets_the_right_4xx(setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out, "--annotators", "alice,bob") as s:
        assert s.url, s.err
        tok = _token(s.link("alice"))
        s.link("bob")
        assert set(s.links) == {"alice", "bob"}, s.err
        # no token, a wrong token (also on the page and its assets): 403
        for path in ("api/state", "", "static/app.js", "api/health", "media/q0/a.jpg"):
            code, body = api(s.url, path)
            assert code == 403, (path, code, body)
            code, body = api(s.url, path, token=tok[:-1] + ("x" if tok[-1] != "x" else "y"))
            assert code == 403 and "token" in body["error"], (path, body)
        code, st = api(s.url, "api/state", token=tok)
        assert code == 200 and st["annotator"] == "alice"
        pid = st["pair"]["id"]
        # path traversal: nothing outside the served assets and the pair's media
        for path in ("static/..%2f..%2fapi.py", "static/../../pyproject.toml",
                     "static/%2e%2e/app.py", f"media/{pid}/..%2f..%2f..%2fetc%2fpasswd",
                     "media/..%2f..%2fq.h5/a.jpg", "static/index.html%00.js", "../../etc/passwd"):
            code, body = api(s.url, path, token=tok)
            assert code == 404, (path, code)
            assert isinstance(body, dict) and "error" in body
        # a 1 MB body, malformed JSON, a non-object, wrong fields
        code, body = api(s.url, "api/answer", token=tok, method="POST", raw=b"x" * 1_000_000)
        assert code == 413, body
        code, body = api(s.url, "api/answer", token=tok, method="POST", raw=b"{\"pair\": ")
        assert code == 400 and "JSON" in body["error"]
        code, body = api(s.url, "api/answer", token=tok, method="POST", raw=b"[1, 2]")
        assert code == 400
        code, body = api(s.url, "api/answer", token=tok, method="POST", raw=b"[" * 16000)
        assert code == 400 and "JSON" in body["error"]  # nesting deeper than the parser goes
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": pid, "label": "C"})
        assert code == 400 and "label" in body["error"]
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": pid, "label": "A", "watch_s": -1})
        assert code == 400
        # an unknown pair: 404; not the caller's pair: 409
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": "q999", "label": "A"})
        assert code == 404, body
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": "q3" if pid != "q3" else "q2", "label": "A"})
        assert code == 409, body
        # answered, then answered again: 409, and the saved answer stays
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": pid, "label": "B", "watch_s": 2.5})
        assert code == 200, body
        before = out.read_bytes()
        code, body = api(s.url, "api/answer", token=tok, method="POST",
                         body={"pair": pid, "label": "A"})
        assert code == 409, body
        assert out.read_bytes() == before
        lab = read_labels(out)
        assert lab.annotator == ["alice"] and lab.label.tolist() == [1]
        assert lab.watch_s.tolist() == [2.5] and lab.teacher == ["human:alice"]
        # bob, with his own token, is never given alice's pair at the same time
        code, sa = api(s.url, "api/state", token=tok)
        code, sb = api(s.url, "api/state", token=_token(s.link("bob")))
        assert sb["annotator"] == "bob" and sa["pair"]["id"] != sb["pair"]["id"]
        code, stdout = s.stop()  # Ctrl-C: the labels path on stdout, as when done
        assert code == 0 and stdout.strip() == str(out), s.err


def test_off_loopback_needs_the_token(setup, tmp_path):
    from oprl_cli.web.server import is_loopback

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    with Server(setup["q"], "-o", tmp_path / "l.h5", "--host", "0.0.0.0") as s:
        assert s.url and "token=" in s.url, s.err
        base = s.url.split("?")[0].replace("0.0.0.0", "127.0.0.1")
        tok = _token(s.url)
        assert api(base, "api/state", annotator="carol")[0] == 403
        assert api(base, "", annotator="carol")[0] == 403
        code, st = api(base, "api/state", annotator="carol", token=tok)
        assert code == 200 and st["annotator"] == "carol"
        code, _ = request(base + "?token=" + tok)
        assert code == 200
        s.stop()


def _random_request(rng, pid):
    methods = ["GET", "POST", "PUT", "DELETE", "PATCH", "HEAD", "OPTIONS"]
    paths = ["api/state", "api/answer", "api/undo", "media/x/a.jpg", f"media/{pid}/zz.png",
             "static/x.js", "static/%2e%2e%2fapp.py", "", "api/health", "nope/../../etc/passwd",
             "api/answer?annotator=%00", "api/state?annotator=" + "z" * 300]
    path = paths[rng.integers(len(paths))]
    # random names: never the one that holds the pair on screen, so nothing is answered
    q = {"annotator": "".join(rng.choice(list("abcdef!?/%"), rng.integers(0, 6)))}
    kind = rng.integers(5)
    if kind == 0:
        raw = rng.bytes(int(rng.integers(0, 3000)))
    elif kind == 1:
        raw = json.dumps({"pair": str(rng.integers(-5, 100)),
                          "label": ["A", "B", "equal", "skip", "x", 3][rng.integers(6)],
                          "watch_s": [1.0, -3, "x", None, 1e308][rng.integers(5)]}).encode()
    elif kind == 2:
        raw = json.dumps({"pair": f"q{rng.integers(0, 4)}", "label": "A",
                          "annotator": "mallory"}).encode()  # mallory holds no pair: 409
    elif kind == 3:
        raw = (b"[" if rng.random() < 0.5 else b"{") * int(rng.integers(1, 16000))
    else:
        raw = None
    sep = "&" if "?" in path else "?"
    return methods[rng.integers(len(methods))], path + sep + "annotator=" + q["annotator"], raw


def test_1000_random_requests_leave_the_server_serving_and_the_file_unchanged(setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        assert s.url, s.err
        code, st = api(s.url, "api/state", annotator="alice")
        pid = st["pair"]["id"]
        assert api(s.url, "api/answer", annotator="alice", method="POST",
                   body={"pair": pid, "label": "A"})[0] == 200
        code, st = api(s.url, "api/state", annotator="alice")  # alice now holds a second pair
        before = out.read_bytes()
        rng = np.random.default_rng(7)
        codes = []
        for _ in range(1000):
            m, path, raw = _random_request(rng, st["pair"]["id"])
            try:
                code, _ = request(s.url + path, method=m, raw=raw, timeout=30)
            except Exception as e:  # noqa: BLE001 - a dropped connection is a failure here
                pytest.fail(f"{m} {path}: {e!r}")
            codes.append(code)
        assert s.proc.poll() is None, s.err
        assert all(c < 500 for c in codes), sorted(set(codes))
        assert out.read_bytes() == before
        assert api(s.url, "api/health")[0] == 200
        code, st2 = api(s.url, "api/state", annotator="alice")
        assert code == 200 and st2["pair"]["id"] == st["pair"]["id"]
        assert api(s.url, "api/answer", annotator="alice", method="POST",
                   body={"pair": st2["pair"]["id"], "label": "B"})[0] == 200
        assert len(read_labels(out)) == 2
        s.stop()


def test_kill_9_loses_no_acknowledged_answer_and_resumes(setup, tmp_path):
    out = tmp_path / "live.h5"
    args = ["--active", setup["pool"], "--acq", "ensem-dis", "-n", "5", "-o", out, "--seed", "3"]
    acked = []
    with Server(*args) as s:
        assert s.url, s.err
        for who in ("alice", "bob", "alice"):
            code, st = api(s.url, "api/state", annotator=who)
            assert code == 200 and st["pair"], st
            code, body = api(s.url, "api/answer", annotator=who, method="POST",
                             body={"pair": st["pair"]["id"], "label": "A"})
            assert code == 200, body
            acked.append((who, st["pair"]["start_a"], st["pair"]["start_b"]))
        code, held = api(s.url, "api/state", annotator="bob")  # bob holds a pair, unanswered
        s.proc.send_signal(signal.SIGKILL)
        s.proc.wait(10)
    lab = read_labels(out)
    got = [(lab.annotator[i], int(lab.start_a[i]), int(lab.start_b[i])) for i in range(len(lab))]
    assert got == acked
    with Server(*args) as s2:
        assert s2.url, s2.err
        assert "resuming" in s2.err
        seen = {(a, b) for _, a, b in acked}
        for _ in range(2):  # two more pairs: never one answered before
            code, st = api(s2.url, "api/state", annotator="bob")
            p = st["pair"]
            assert (p["start_a"], p["start_b"]) not in seen
            seen.add((p["start_a"], p["start_b"]))
            assert api(s2.url, "api/answer", annotator="bob", method="POST",
                       body={"pair": p["id"], "label": "B"})[0] == 200
        code, st = api(s2.url, "api/state", annotator="carol")
        assert st["status"]["done"] and st["progress"]["done"] == 5
        code, stdout = s2.wait(60)  # every pair answered: the server ends by itself
        assert code == 0 and stdout.strip() == str(out), s2.err
    lab = read_labels(out)
    assert len(lab) == 5 and lab.annotator[:3] == ["alice", "bob", "alice"]


def test_two_servers_on_one_labels_file_the_second_exits_2(setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        assert s.url, s.err
        r = subprocess.run([PY, "-m", "oprl_cli", "label", str(setup["q"]), "-o", str(out),
                            "--serve"], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "another oprl session" in lines[0] and str(out) in lines[0]
        assert r.stdout == ""
        assert s.proc.poll() is None
        s.stop()


def test_force_takes_the_lock_before_replacing(setup, tmp_path):
    """The old code deleted the file, then found the lock taken: the answers were gone."""
    from oprl_cli.locking import labels_lock

    out = tmp_path / "l.h5"
    out.write_bytes(setup["lab0"].read_bytes())
    before = out.read_bytes()
    with labels_lock(out):  # another session holds it
        for extra in ([], ["--interactive"]):
            r = run_cli("label", "--oracle", *extra, setup["q"], "-o", out, "--force",
                        env={"OPRL_TTY": "none"})
            assert r.code == 2, r.err
            assert "another oprl session" in r.err
            assert out.exists() and out.read_bytes() == before
    r = run_cli("label", "--oracle", setup["q"], "-o", out, "--force")
    assert r.code == 0, r.err
    assert len(read_labels(out)) == 4  # replaced, not appended to the 3 of lab0


def test_a_file_begun_on_the_page_continues_at_the_terminal_and_back(setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        for _ in range(2):
            code, st = api(s.url, "api/state", annotator="bob")
            assert api(s.url, "api/answer", annotator="bob", method="POST",
                       body={"pair": st["pair"]["id"], "label": "equal"})[0] == 200
        s.stop()
    r = run_cli("label", "--interactive", "--oracle", setup["q"], "-o", out,
                env={"OPRL_TTY": "none"})
    assert r.code == 0, r.err
    assert "2 of 4 pairs already answered" in " ".join(r.err.split())
    lab = read_labels(out)
    assert len(lab) == 4 and lab.annotator[:2] == ["bob", "bob"]
    assert lab.label[:2].tolist() == [2, 2]
    assert lab.annotator[2].startswith("oracle:")
    # and back: the page finds every pair answered and ends at once with the path
    r = run_cli("label", setup["q"], "-o", out, "--serve", timeout=60)
    assert r.code == 0 and r.out.strip() == str(out), r.err
    assert "answered already" in r.err and "url:" not in r.err


def test_remote_oracles_per_pair_and_gold(setup, tmp_path):
    """Three simulated annotators through the HTTP API, K = 2, gold pairs mixed in."""
    out = tmp_path / "crowd.h5"
    s = Server(setup["q"], "-o", out, "--per-pair", "2", "--gold", setup["lab0"],
               "--gold-rate", "0.3", "--seed", "1")
    with s:
        assert s.url, s.err
        procs = [subprocess.Popen([PY, "-m", "oprl_cli", "label", "--oracle", "--remote", s.url,
                                   "--annotator", name, "--mistake", m, "--seed", str(i),
                                   "--latency-log", str(tmp_path / f"{name}.json")],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                 for i, (name, m) in enumerate((("ann", "0"), ("ben", "0.2"), ("cat", "0.4")))]
        for p in procs:
            o, e = p.communicate(timeout=120)
            assert p.returncode == 0, e
            assert o.strip() == str(out.resolve())
        code, stdout = s.wait(60)
        assert code == 0 and stdout.strip() == str(out)
    lab = read_labels(out)
    gold = lab.gold != -2
    keys = [(int(lab.start_a[i]), int(lab.start_b[i])) for i in range(len(lab)) if not gold[i]]
    assert len(keys) == 8 and len(set(keys)) == 4  # each pair exactly K = 2 times
    for k in set(keys):
        who = [lab.annotator[i] for i in range(len(lab)) if not gold[i] and
               (int(lab.start_a[i]), int(lab.start_b[i])) == k]
        assert len(set(who)) == 2  # by two different annotators
    acked = sum(json.load(open(tmp_path / f"{n}.json"))["answers"] for n in ("ann", "ben", "cat"))
    assert acked == len(lab)
    g0 = read_labels(setup["lab0"])
    gold_of = {(int(g0.start_a[i]), int(g0.start_b[i])): int(g0.label[i]) for i in range(len(g0))}
    for i in np.flatnonzero(gold):
        assert gold_of[(int(lab.start_a[i]), int(lab.start_b[i]))] == int(lab.gold[i])
    assert set(lab.annotator) <= {"ann", "ben", "cat"}
    assert all(t.startswith("oracle:gt") for t in lab.teacher)
    assert np.isfinite(lab.watch_s).all()


def test_bad_serve_options(setup, tmp_path):
    cases = [
        (["--per-pair", "0"], "--per-pair"),
        (["--gold-rate", "0.5"], "--gold"),
        (["--annotators", "al ice"], "plain name"),
        (["--annotators", "a,a"], "twice"),
        (["--port", "70000"], "--port"),
        (["--instructions", str(tmp_path / "missing.md")], "instructions"),
    ]
    for extra, what in cases:
        r = run_cli("label", setup["q"], "-o", tmp_path / "x.h5", "--serve", *extra)
        assert r.code == 2, (extra, r.err)
        assert what in r.err and len(r.err.strip().splitlines()) == 1, r.err
    r = run_cli("label", "--remote", "http://127.0.0.1:1/", "--annotator", "x")
    assert r.code == 2 and "--oracle" in r.err
    r = run_cli("label", "--oracle", setup["q"], "-o", tmp_path / "y.h5", "--per-pair", "2")
    assert r.code == 2 and "--serve" in r.err and not (tmp_path / "y.h5").exists()
    r = run_cli("label", "--oracle", setup["q"], "-o", tmp_path / "y.h5", "--annotator", "x")
    assert r.code == 2 and "--remote" in r.err
    r = run_cli("label", "--oracle", "--remote", "http://127.0.0.1:1/", "--annotator", "x")
    assert r.code == 2 and "cannot reach" in r.err


@pytest.fixture(scope="module")
def model(setup):
    m = setup["dir"] / "reward.h5"
    r = run_cli("fit-reward", setup["lab0"], "-o", m, "--members", "3", "--hidden", "32,32",
                "--epochs", "3", "--lr", "1e-3")
    assert r.code == 0, r.err
    return m


def _check_sequential(setup, model, rows):
    """Every row's pair is what a sequential refit-and-pick from the rows before it picks."""
    from oprl_cli.formats.pool import read_pool
    from oprl_cli.interactive.live import LiveLearner, labels_slice
    from oprl_cli.reward.model import load_reward_model
    from oprl_cli.reward.pool import load_dataset_checked

    pool = read_pool(setup["pool"])
    ds, _ = load_dataset_checked(pool.dataset, pool.dataset_sha256, near=setup["pool"])
    ref = LiveLearner(ds, pool, "ensem-dis", load_reward_model(model), seed=5, epochs=1)
    base = labels_slice(rows, slice(0, 0))
    for j in range(len(rows)):
        st = ref.replay(base, labels_slice(rows, slice(0, j)))
        assert st.pair == int(rows.pair_index[j]), f"answer {j}: another pair was shown"


def test_one_annotator_live_on_the_page_is_the_terminal_sequence(setup, model, tmp_path):
    """--serve --active with one named annotator runs the prompt's own live core: every pair
    shown (with an undo on the way) is what a sequential refit-and-pick from the answers
    before it chooses."""
    out = tmp_path / "live.h5"
    with Server("--active", setup["pool"], "--model", model, "--acq", "ensem-dis", "-n", "4",
                "--seed", "5", "-o", out, "--annotators", "solo") as s:
        assert s.url, s.err
        tok = _token(s.link("solo"))
        shown = []
        for lab in ["A", "B", "undo", "equal", "skip", "A", "B"]:
            code, st = api(s.url, "api/state", token=tok)
            assert code == 200
            if st["status"]["done"]:
                break
            shown.append(st["pair"]["id"])
            if lab == "undo":
                code, body = api(s.url, "api/undo", token=tok, method="POST", body={})
                assert code == 200, body
                continue
            code, body = api(s.url, "api/answer", token=tok, method="POST",
                             body={"pair": st["pair"]["id"], "label": lab})
            assert code == 200, body
        code, stdout = s.wait(120)
        assert code == 0 and stdout.strip() == str(out), s.err
    rows = read_labels(out)
    assert rows.label.tolist() == [0, 2, -1, 0, 1]  # B undone; skip does not count toward -n
    assert shown[3] == shown[1] == f"p{int(rows.pair_index[1])}"  # after undo: asked again
    _check_sequential(setup, model, rows)


def test_a_live_session_begun_at_the_terminal_continues_on_the_page(setup, model, tmp_path):
    out = tmp_path / "live.h5"
    common = ["--active", setup["pool"], "--model", model, "--acq", "ensem-dis", "--seed", "5",
              "-o", out]
    r = run_cli("label", "--interactive", "--oracle", *common, "-n", "2",
                env={"OPRL_TTY": "none"})
    assert r.code == 0, r.err
    assert len(read_labels(out)) == 2
    with Server(*common, "-n", "4", "--annotators", "solo") as s:
        assert s.url, s.err
        assert "resum" in s.err
        tok = _token(s.link("solo"))
        for k, lab in enumerate(("B", "A")):
            code, st = api(s.url, "api/state", token=tok)
            assert code == 200 and st["progress"]["done"] == 2 + k
            assert st["progress"]["total"] == 4
            assert api(s.url, "api/answer", token=tok, method="POST",
                       body={"pair": st["pair"]["id"], "label": lab})[0] == 200
        code, stdout = s.wait(120)
        assert code == 0 and stdout.strip() == str(out), s.err
    rows = read_labels(out)
    assert len(rows) == 4 and rows.annotator[2:] == ["solo", "solo"]
    _check_sequential(setup, model, rows)  # one sequence across the two faces


def test_a_remote_annotator_who_stops_gives_back_its_pair(setup, tmp_path):
    """--max-answers: the pair the server handed out after the last answer goes back, so the
    others can finish (it used to stay held and the crowd waited for ever)."""
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        r = run_cli("label", "--oracle", "--remote", s.url, "--annotator", "ann",
                    "--max-answers", "1", timeout=120)
        assert r.code == 0, r.err
        r = run_cli("label", "--oracle", "--remote", s.url, "--annotator", "ben", timeout=120)
        assert r.code == 0, r.err
        code, stdout = s.wait(60)
        assert code == 0 and stdout.strip() == str(out)
    assert read_labels(out).annotator == ["ann", "ben", "ben", "ben"]
