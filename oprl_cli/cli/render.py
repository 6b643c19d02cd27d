"""`oprl render QUERIES -o DIR`: one GIF per query (A | B side by side, in step)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from oprl_cli.cli.app import app
from oprl_cli.cli.common import (ForceOpt, InputArg, JsonOpt, emit, log, progress,
                                 read_input_path)

DEFAULT_SIZE = 240
DEFAULT_FPS = 12.0


def pairs_of(path: str):
    """(dataset ref, dataset sha256, start_a, start_b, length, pair_index) of a queries or labels
    file."""
    from oprl_cli.errors import FormatError
    from oprl_cli.formats.common import peek_kind

    p = Path(path)
    if not p.is_file():
        raise FormatError(p, "no such file" if not p.exists() else "is not a file",
                          "pass a queries file (`oprl query`) or a labels file (`oprl label`)")
    kind = peek_kind(p)
    if kind == "queries":
        from oprl_cli.formats.queries import read_queries

        q = read_queries(p)
        return q.dataset, q.dataset_sha256, q.start_a, q.start_b, q.length, q.pair_index
    if kind == "labels":
        from oprl_cli.formats.labels import read_labels

        lab = read_labels(p)
        return lab.dataset, lab.dataset_sha256, lab.start_a, lab.start_b, lab.length, \
            lab.pair_index
    raise FormatError(p, f"is {'an oprl ' + repr(kind) if kind else 'not an oprl'} file",
                      "pass a queries file (`oprl query`) or a labels file (`oprl label`)")


def _out_dir(out: Optional[Path], src: str) -> Path:
    if out is not None:
        return Path(out)
    p = Path(src)
    stem = p.name[:-3] if p.name.endswith(".h5") else p.stem
    return p.parent / f"{stem}.gifs"


@app.command("render")
def render_cmd(
    queries: InputArg = None,
    output: Annotated[Optional[Path], typer.Option(
        "-o", "--output", help="Folder for the files [default: <queries>.gifs beside the "
        "input]. Existing files there are not overwritten without --force.")] = None,
    png: Annotated[bool, typer.Option("--png", help="Also write a static PNG summary per query "
                                      "(both snippets overlaid), for viewers that cannot "
                                      "animate.")] = False,
    size: Annotated[int, typer.Option("--size", help="Width of each snippet's panel in pixels "
                                      "(the GIF is two panels wide).")] = DEFAULT_SIZE,
    fps: Annotated[float, typer.Option("--fps", help="Frames (dataset steps) per second.")]
    = DEFAULT_FPS,
    renderer: Annotated[Optional[str], typer.Option(
        "--renderer", help="Force a renderer: maze, cartpole, mujoco or plot [default: from the "
        "dataset's task].", show_default=False)] = None,
    limit: Annotated[Optional[int], typer.Option(
        "--limit", "-n", help="Render only the first N queries.", show_default=False)] = None,
    force: ForceOpt = False,
    json_: JsonOpt = False,
) -> None:
    """Render each query (or label) as a GIF: snippet A left, snippet B right, labelled A and B,
    animated in step, one frame per dataset step.

    maze2d is drawn top-down (walls, the path so far, start, current position, target);
    cartpole is drawn (the pole may swing below the track, an arrow shows a cart that left the
    view); MuJoCo tasks are replayed offscreen from the stored qpos/qvel (MUJOCO_GL=egl by
    default). Files are named qNNN-pairP.gif (and .png with --png). Prints the folder.
    """
    from oprl_cli.cli.common import check_positive
    from oprl_cli.errors import OprlError
    from oprl_cli.render import RENDERERS, render_pair, renderer_for
    from oprl_cli.render.compose import write_bytes, write_png
    from oprl_cli.reward.pool import load_dataset_checked

    check_positive(size, "--size")
    check_positive(fps, "--fps")
    if size < 32 or size > 2048:
        raise OprlError(f"--size must be between 32 and 2048 pixels, got {size}")
    if renderer is not None and renderer not in RENDERERS:
        raise OprlError(f"unknown --renderer '{renderer}'; use one of {', '.join(RENDERERS)}")
    src = read_input_path(queries, "queries file")
    ds_ref, ds_sha, sa, sb, ln, pi = pairs_of(src)
    K = len(sa) if limit is None else min(len(sa), limit)
    if limit is not None:
        check_positive(limit, "--limit")
    if K == 0:
        raise OprlError(f"{src}: holds no queries; nothing to render")
    out = _out_dir(output, src)
    if out.exists() and not out.is_dir():
        raise OprlError(f"{out}: exists and is not a folder; choose another -o")
    names = [f"q{i:03d}-pair{int(pi[i])}" if pi[i] >= 0 else f"q{i:03d}" for i in range(K)]
    targets = [out / f"{n}.{ext}" for n in names for ext in (("gif", "png") if png else ("gif",))]
    clash = [t for t in targets if t.exists()]
    if clash and not force:
        raise OprlError(f"{clash[0]}: already exists ({len(clash)} of the files would be "
                        "overwritten); pass --force or choose another -o")
    ds, _ = load_dataset_checked(ds_ref, ds_sha, near=src)
    for i in range(K):
        if sa[i] + ln[i] > len(ds) or sb[i] + ln[i] > len(ds):
            raise OprlError(f"{src}: query {i} reaches past the end of the dataset "
                            f"({len(ds)} rows); the file is for another dataset")
    r = renderer_for(ds, size, renderer)
    out.mkdir(parents=True, exist_ok=True)
    files: list[str] = []
    with progress() as p:
        task = p.add_task(f"render ({r.name})", total=K, info="")
        for i in range(K):
            pr = render_pair(ds, int(sa[i]), int(sb[i]), int(ln[i]), size, fps, summary=png,
                             renderer=r)
            files.append(str(write_bytes(out / f"{names[i]}.gif", pr.gif)))
            if png:
                files.append(str(write_png(pr.summary, out / f"{names[i]}.png")))
            p.update(task, advance=1)
    log(f"render: {K} GIF{'s' if K != 1 else ''}{' and PNG summaries' if png else ''} "
        f"({r.name}, {r.size[0]}x{r.size[1]} per snippet) -> {out}")
    emit(out, json_, files=files, renderer=r.name)
