// oprl label --serve: the labelling page. No framework, no CDN: served by oprl itself.
// The two snippets are frame strips (JPEG grids) drawn on two canvases from one clock, so
// they play exactly in step, pause, scrub and change speed frame-accurately.
"use strict";
(function () {
  const $ = (id) => document.getElementById(id);
  const params = new URLSearchParams(location.search);
  const keep = new URLSearchParams();
  for (const k of ["token", "annotator"]) if (params.has(k)) keep.set(k, params.get(k));
  const qs = keep.toString() ? "?" + keep.toString() : "";
  const headers = { "Content-Type": "application/json" };
  if (params.has("token")) headers["X-Oprl-Token"] = params.get("token");

  const player = { frames: 0, cols: 1, w: 0, h: 0, fps: 12, frame: 0, playing: true,
                   speed: 1, imgA: null, imgB: null, last: null, ready: false };
  let current = null;     // the pair on screen
  let shownAt = 0;        // when it became visible (performance.now())
  let busy = false;       // a request is in flight: answers are not taken twice
  let pollTimer = null;

  function setStatus(text, cls) {
    const s = $("status");
    s.textContent = text;
    s.className = cls || "";
    s.dataset.state = cls || "";
  }
  function showOnly(id) {
    for (const x of ["login", "main", "done", "error"]) $(x).hidden = (x !== id);
  }
  function setBusy(b) {
    busy = b;
    for (const el of document.querySelectorAll("#answers button")) el.disabled = b;
  }

  async function api(method, path, body) {
    const opt = { method, headers };
    if (body !== undefined) opt.body = JSON.stringify(body);
    const r = await fetch(path + qs, opt);
    let data = null;
    try { data = await r.json(); } catch (e) { data = { error: "bad response" }; }
    return { status: r.status, data };
  }

  function draw() {
    if (!player.ready) return;
    const i = Math.min(player.frames - 1, Math.floor(player.frame));
    const sx = (i % player.cols) * player.w, sy = Math.floor(i / player.cols) * player.h;
    for (const [c, img] of [[$("canvas-a"), player.imgA], [$("canvas-b"), player.imgB]]) {
      const ctx = c.getContext("2d");
      ctx.drawImage(img, sx, sy, player.w, player.h, 0, 0, c.width, c.height);
    }
    $("scrub").value = String(i);
    $("frame-text").textContent = (i + 1) + " / " + player.frames;
  }
  function tick(t) {
    if (player.last === null) player.last = t;
    const dt = (t - player.last) / 1000;
    player.last = t;
    if (player.ready && player.playing) {
      player.frame += dt * player.fps * player.speed;
      if (player.frame >= player.frames) player.frame = 0;  // loops, like a GIF
      draw();
    }
    requestAnimationFrame(tick);
  }
  function setPlaying(p) {
    player.playing = p;
    $("play").textContent = p ? "Pause" : "Play";
    $("play").dataset.playing = p ? "1" : "0";
  }

  function loadImage(src) {
    return new Promise((ok, bad) => {
      const im = new Image();
      im.onload = () => ok(im);
      im.onerror = () => bad(new Error("could not load " + src));
      im.src = src;
    });
  }

  async function show(state) {
    $("title").textContent = state.title || "oprl label";
    $("who").textContent = "annotator: " + state.annotator;
    const p = state.progress;
    $("progress").max = Math.max(1, p.total);
    $("progress").value = p.done;
    $("progress-text").textContent = p.done + " of " + p.total + " answers \u00b7 yours: " + p.mine;
    $("model-state").textContent = state.status.refitting ? "\u21bb model refitting with the latest answers" : "";
    if (state.instructions_html) {
      $("instructions").innerHTML = state.instructions_html;  // rendered server-side, HTML escaped
      $("instructions-box").hidden = false;
    }
    if (state.status.done) {
      showOnly("done");
      $("done-text").textContent = p.done + " answers saved in " + state.labels + ".";
      current = null;
      return;
    }
    showOnly("main");
    const pair = state.pair;
    if (!pair) {
      current = null;
      player.ready = false;
      setStatus(state.status.refitting ? "refitting / choosing the next pair\u2026"
                                       : "waiting for the other annotators\u2026", "busy");
      clearTimeout(pollTimer);
      pollTimer = setTimeout(refresh, 500);
      return;
    }
    if (current && current.id === pair.id && player.ready) return;  // same pair: keep playing
    current = pair;
    player.ready = false;
    const strip = pair.strip || {};
    let a, b;
    try {
      [a, b] = await Promise.all([loadImage(pair.media.a), loadImage(pair.media.b)]);
    } catch (e) {
      setStatus("could not load this pair's pictures: " + e.message + "; reload the page", "error");
      return;
    }
    if (current !== pair) return;
    const rows = Math.ceil(strip.frames / strip.cols);
    const w = Math.floor(a.naturalWidth / strip.cols), h = Math.floor(a.naturalHeight / rows);
    Object.assign(player, { frames: strip.frames, cols: strip.cols, w, h, fps: pair.fps,
                            frame: 0, imgA: a, imgB: b });
    for (const c of [$("canvas-a"), $("canvas-b")]) { c.width = w; c.height = h; }
    $("scrub").max = String(strip.frames - 1);
    $("summary").src = pair.media.summary;
    player.ready = true;
    setPlaying(true);
    draw();
    shownAt = performance.now();
    document.body.dataset.pair = pair.id;
    setBusy(false);
  }

  async function refresh() {
    clearTimeout(pollTimer);
    const r = await api("GET", "api/state");
    if (r.status === 400 && !keep.has("annotator") && !keep.has("token")) { showOnly("login"); return; }
    if (r.status !== 200) { showOnly("error"); $("error-text").textContent = r.data.error || ("error " + r.status); return; }
    await show(r.data);
  }

  async function answer(label) {
    if (busy || !current || !player.ready) return;
    setBusy(true);
    const pair = current;
    const watch = Math.max(0, (performance.now() - shownAt) / 1000);
    setStatus("saving\u2026", "saving");
    let r;
    try {
      r = await api("POST", "api/answer", { pair: pair.id, label, watch_s: watch });
    } catch (e) {
      setStatus("not saved: the server cannot be reached; try again", "error");
      setBusy(false);
      return;
    }
    if (r.status !== 200) {
      setStatus("not saved: " + (r.data.error || r.status), "error");
      setBusy(false);
      if (r.status === 409) await refresh();
      return;
    }
    setStatus("saved \u2713 " + r.data.saved.text + " \u00b7 choosing the next pair\u2026", "saved");
    current = null;
    await refresh();
    if ($("status").dataset.state === "saved") setStatus("saved \u2713 " + r.data.saved.text, "saved");
  }

  async function undo() {
    if (busy) return;
    setBusy(true);
    const r = await api("POST", "api/undo", {});
    if (r.status !== 200) {
      setStatus(r.data.error || ("error " + r.status), r.status === 409 ? "" : "error");
      setBusy(false);
      return;
    }
    current = null;
    await refresh();
    setStatus("undone: " + r.data.undone.text + "; asking again", "saved");
  }

  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.target && (e.target.tagName === "INPUT" && e.target.type !== "range" || e.target.tagName === "SELECT")) return;
    const k = e.key;
    const map = { "1": "A", "a": "A", "ArrowLeft": "A", "2": "B", "b": "B", "ArrowRight": "B",
                  "=": "equal", "s": "skip" };
    if (k in map) { e.preventDefault(); answer(map[k]); }
    else if (k === "u" || k === "Backspace") { e.preventDefault(); undo(); }
    else if (k === " ") { e.preventDefault(); setPlaying(!player.playing); }
    else if (k === "r") { player.frame = 0; setPlaying(true); draw(); }
    else if (k === "," || k === ".") {
      setPlaying(false);
      player.frame = Math.max(0, Math.min(player.frames - 1, Math.floor(player.frame) + (k === "." ? 1 : -1)));
      draw();
    }
  });
  for (const b of document.querySelectorAll("button.answer")) b.addEventListener("click", () => answer(b.dataset.label));
  $("btn-undo").addEventListener("click", undo);
  $("play").addEventListener("click", () => setPlaying(!player.playing));
  $("replay").addEventListener("click", () => { player.frame = 0; setPlaying(true); draw(); });
  $("scrub").addEventListener("input", () => { setPlaying(false); player.frame = Number($("scrub").value); draw(); });
  $("speed").addEventListener("change", () => { player.speed = Number($("speed").value); });
  $("login-form").addEventListener("submit", (e) => {
    e.preventDefault();
    const u = new URL(location.href);
    u.searchParams.set("annotator", $("login-name").value.trim());
    location.href = u.toString();
  });
  window.oprlPage = { player, current: () => current };
  requestAnimationFrame(tick);
  refresh();
})();
