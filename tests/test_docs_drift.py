"""formats/ documents and man/ pages must equal what the code generates."""

from __future__ import annotations

from oprl_cli.cli import manpage
from oprl_cli.formats import KIND_MODULES, docs


def test_format_documents_match_schemas():
    problems = docs.check()
    assert not problems, "run `python -m oprl_cli.formats.docs --write`:\n" + "\n".join(problems)


def test_every_kind_has_a_document():
    for kind in KIND_MODULES:
        assert docs.doc_path(kind).exists(), kind


def test_doc_check_detects_drift(tmp_path):
    for kind in ("dataset",):
        src = docs.doc_path(kind).read_text()
        (tmp_path / f"{kind}.md").write_text(src.replace("| `rewards` |", "| `reward` |"))
    assert docs.check(["dataset"], docs_dir=tmp_path)


def test_man_pages_current():
    problems = manpage.check()
    assert not problems, "run `python -m oprl_cli.cli.manpage man/`:\n" + "\n".join(problems)


def test_man_pages_cover_every_command():
    pages = manpage.render_all()
    group = manpage._root_group()
    for name in group.commands:
        assert f"oprl-{name}.1" in pages
        assert ".SH OPTIONS" in pages[f"oprl-{name}.1"] or not group.commands[name].params


def test_man_check_detects_drift(tmp_path):
    manpage.write(tmp_path)
    assert manpage.check(tmp_path) == []
    p = tmp_path / "oprl-info.1"
    p.write_text(p.read_text().replace("json", "jsn"))
    assert manpage.check(tmp_path)
