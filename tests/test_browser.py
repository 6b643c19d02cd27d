"""The labelling page in a real headless Chromium (Debian's `chromium`, driven by Playwright):
a person's flow with keys and with buttons, the player (a frame changes while playing, not
while paused; scrub; speed), undo, a reload mid-session, two annotators in two browser
contexts, a narrow window, and a screenshot kept under results/. Skipped, with the reason, when
no browser is found."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("starlette")
pytest.importorskip("uvicorn")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed "
                               "(pip install 'oprl[test]')")

from oprl_cli.formats.labels import read_labels  # noqa: E402
from web_helpers import Server, make_setup  # noqa: E402

CHROMIUM = os.environ.get("OPRL_CHROMIUM") or shutil.which("chromium") or \
    shutil.which("chromium-browser") or "/usr/bin/chromium"
RESULTS = Path(__file__).resolve().parent.parent / "results"


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium found (looked for {CHROMIUM}; apt-get install chromium)")
    pw = sync_api.sync_playwright().start()
    try:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
    except Exception as e:  # noqa: BLE001
        pw.stop()
        pytest.skip(f"Chromium at {CHROMIUM} does not start: {str(e).splitlines()[0]}")
    yield b
    b.close()
    pw.stop()


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return make_setup(tmp_path_factory.mktemp("browser"))


def _open(browser, url, annotator, width=1100, height=900):
    # bypass_csp: Playwright evaluates strings; the page itself runs under its strict CSP
    ctx = browser.new_context(viewport={"width": width, "height": height}, bypass_csp=True)
    page = ctx.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(f"{url}?annotator={annotator}")
    page.wait_for_selector("body[data-pair]", timeout=30000)
    return ctx, page, errors


def _pair(page) -> str:
    return page.evaluate("document.body.dataset.pair")


def _wait_new_pair(page, old: str):
    page.wait_for_function(f"document.body.dataset.pair !== {old!r} && "
                           "window.oprlPage.current() !== null", timeout=30000)


def _canvas(page, which="a") -> bytes:
    return page.evaluate(f"document.getElementById('canvas-{which}').toDataURL()")


def test_a_person_labels_with_keys_and_buttons_undoes_and_reloads(browser, setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        assert s.url, s.err
        ctx, page, errors = _open(browser, s.url, "alice")
        p1 = _pair(page)
        page.keyboard.press("1")  # A, by key
        _wait_new_pair(page, p1)
        assert "saved" in page.inner_text("#status")
        assert page.get_attribute("#status", "data-state") == "saved"
        p2 = _pair(page)
        page.click("#btn-B")  # B, by button
        _wait_new_pair(page, p2)
        p3 = _pair(page)
        lab = read_labels(out)
        assert lab.label.tolist() == [0, 1] and lab.annotator == ["alice", "alice"]
        assert (lab.watch_s > 0).all()  # measured in the browser
        page.keyboard.press("u")  # undo: B on p2 is removed, p2 asked again
        _wait_new_pair(page, p3)
        assert _pair(page) == p2 and "undone" in page.inner_text("#status")
        assert read_labels(out).label.tolist() == [0]
        page.click("#btn-equal")
        _wait_new_pair(page, p2)
        p3 = _pair(page)
        assert read_labels(out).label.tolist() == [0, 2]
        page.reload()  # mid-session: the same pair again, progress kept
        page.wait_for_selector("body[data-pair]", timeout=30000)
        assert _pair(page) == p3
        assert page.evaluate("document.getElementById('progress').value") == 2
        page.click("#btn-undo")  # undo by button
        _wait_new_pair(page, p3)
        assert _pair(page) == p2
        page.keyboard.press("=")
        _wait_new_pair(page, p2)
        assert _pair(page) == p3
        page.keyboard.press("s")  # skip
        _wait_new_pair(page, p3)
        p4 = _pair(page)
        page.keyboard.press("ArrowRight")
        page.wait_for_selector("#done:not([hidden])", timeout=30000)
        assert p4 not in (p1, p2)
        lab = read_labels(out)
        assert sorted(lab.label.tolist()) == sorted([0, 2, -1, 1])
        assert errors == []
        code, stdout = s.wait(60)
        assert code == 0 and stdout.strip() == str(out)
        ctx.close()


def test_player_plays_pauses_scrubs_and_changes_speed(browser, setup, tmp_path):
    with Server(setup["q"], "-o", tmp_path / "l.h5", "--fps", "10") as s:
        ctx, page, errors = _open(browser, s.url, "alice")
        page.wait_for_function("window.oprlPage.player.ready")
        a0 = _canvas(page)
        page.wait_for_timeout(500)
        a1 = _canvas(page)
        assert a0 != a1  # playing: another frame after 0.5 s
        page.keyboard.press(" ")  # pause
        assert page.get_attribute("#play", "data-playing") == "0"
        p0, b0 = _canvas(page), _canvas(page, "b")
        page.wait_for_timeout(500)
        assert _canvas(page) == p0 and _canvas(page, "b") == b0  # paused: nothing moves
        page.fill("#scrub", "12")  # scrub to frame 13 of 20
        page.dispatch_event("#scrub", "input")
        assert page.inner_text("#frame-text").startswith("13 /")
        assert _canvas(page) != p0
        page.click("#replay")  # replay: from the first frame, playing
        assert page.get_attribute("#play", "data-playing") == "1"
        f = page.evaluate("window.oprlPage.player.frame")
        assert f < 5
        page.select_option("#speed", "0.25")
        page.wait_for_timeout(100)
        f0 = page.evaluate("window.oprlPage.player.frame")
        page.wait_for_timeout(800)
        slow = page.evaluate("window.oprlPage.player.frame") - f0
        page.select_option("#speed", "2")
        f0 = page.evaluate("window.oprlPage.player.frame")
        page.wait_for_timeout(800)
        fast = page.evaluate("window.oprlPage.player.frame") - f0
        fast = fast if fast > 0 else fast + 20  # it may have looped
        assert 0 < slow < fast
        assert errors == []
        ctx.close()
        s.stop()


def test_two_annotators_in_two_browser_contexts(browser, setup, tmp_path):
    out = tmp_path / "l.h5"
    with Server(setup["q"], "-o", out) as s:
        ca, pa, ea = _open(browser, s.url, "alice")
        cb, pb, eb = _open(browser, s.url, "bob")
        assert _pair(pa) != _pair(pb)  # never the same pair at the same time (K = 1)
        x, y = _pair(pa), _pair(pb)
        pa.keyboard.press("1")
        pb.keyboard.press("2")
        _wait_new_pair(pa, x)
        _wait_new_pair(pb, y)
        assert _pair(pa) != _pair(pb) and {_pair(pa), _pair(pb)}.isdisjoint({x, y})
        lab = read_labels(out)
        assert sorted(zip(lab.annotator, lab.label.tolist())) == [("alice", 0), ("bob", 1)]
        assert "yours: 1" in pa.inner_text("#progress-text")
        assert ea == [] and eb == []
        ca.close()
        cb.close()
        s.stop()


def _nonblank(png: bytes) -> tuple[float, int]:
    import io

    from PIL import Image

    im = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    return float(im.std()), len(np.unique(im.reshape(-1, 3), axis=0))


def test_screenshot_wide_and_narrow(browser, setup, tmp_path):
    md = tmp_path / "instructions.md"
    md.write_text("# Which ball reaches the goal?\n\nPrefer the snippet that ends **closer to "
                  "the goal** (top left).\n\n<script>alert(1)</script>\n")
    with Server(setup["q"], "-o", tmp_path / "l.h5", "--instructions", md) as s:
        ctx, page, errors = _open(browser, s.url, "alice")
        page.wait_for_function("window.oprlPage.player.ready && "
                               "document.getElementById('summary').complete")
        assert "closer to the goal" in page.inner_text("#instructions")
        assert page.query_selector("#instructions script") is None
        assert "<script>" in page.inner_text("#instructions")  # escaped, shown as text
        page.keyboard.press(" ")
        png = page.screenshot(full_page=True)
        std, colours = _nonblank(png)
        assert std > 20 and colours > 100, (std, colours)
        RESULTS.mkdir(exist_ok=True)
        (RESULTS / "web-label-page.png").write_bytes(png)
        ctx.close()
        ctx, page, errors = _open(browser, s.url, "bob", width=380, height=800)
        page.wait_for_function("window.oprlPage.player.ready")
        # narrow: the two snippets stack, nothing sticks out sideways
        assert page.evaluate("document.documentElement.scrollWidth") <= 380 + 1
        ba = page.query_selector("#canvas-a").bounding_box()
        bb = page.query_selector("#canvas-b").bounding_box()
        assert bb["y"] > ba["y"] + ba["height"] - 1
        assert page.is_visible("#btn-A") and page.is_visible("#btn-B")
        png = page.screenshot(full_page=True)
        assert _nonblank(png)[1] > 100
        (RESULTS / "web-label-page-narrow.png").write_bytes(png)
        assert errors == []
        ctx.close()
        s.stop()
