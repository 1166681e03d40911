"""``chairpilot report`` builds into a staging directory and replaces the old report only when
the new one is complete (SAFETY D6: an interrupted report never leaves a page that disagrees
with its files); the page's labels and colours."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from chairpilot.design.report import document as rp
from chairpilot.design.report import html as html_blocks
from chairpilot.runtime.atomicfile import AtomicDir, OutputError


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def _old_report(d: Path) -> dict[str, bytes]:
    d.mkdir()
    (d / "index.html").write_text("<p>the old page</p>")
    (d / "design.json").write_text("{}")
    (d / "fig_old.png").write_bytes(b"old")
    return _tree(d)


class _Job:
    """What build_report needs of the main job (the stages are stubbed)."""

    def __init__(self, out: Path):
        self.out_dir, self.timing = out, {"design": 0.1}


def _stub_job(monkeypatch, *, fail_after_files: bool):
    def run_main_job(out_dir, **kwargs):
        out = Path(out_dir)
        (out / "design.json").write_text('{"new": true}')
        (out / "fig_new.png").write_bytes(b"new")
        if fail_after_files:
            raise KeyboardInterrupt  # the user pressed Ctrl-C half-way
        return _Job(out)

    monkeypatch.setattr(rp, "run_main_job", run_main_job)
    monkeypatch.setattr(rp, "assemble", lambda job: (
        rp.ReportPage("chairpilot report", "sub", ()), {"stub": True}))


def test_an_interrupted_report_leaves_the_old_one_as_it_was(tmp_path, monkeypatch):
    out = tmp_path / "latest"
    before = _old_report(out)
    _stub_job(monkeypatch, fail_after_files=True)
    with pytest.raises(KeyboardInterrupt):
        rp.build_report(out, progress=False)
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest"]  # no staging left


def test_a_complete_report_replaces_the_old_one_whole(tmp_path, monkeypatch):
    out = tmp_path / "latest"
    _old_report(out)
    _stub_job(monkeypatch, fail_after_files=False)
    index = rp.build_report(out, progress=False)
    assert index == out / "index.html" and "chairpilot report" in index.read_text()
    assert sorted(_tree(out)) == ["design.json", "fig_new.png", "index.html", "metrics.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest"]
    mask = os.umask(0o022)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask  # the user's umask, not mkdtemp's 0700


def test_a_directory_of_other_files_is_never_replaced(tmp_path, monkeypatch, capsys):
    from chairpilot import cli

    d = tmp_path / "mine"
    d.mkdir()
    (d / "thesis.tex").write_text("keep")
    _stub_job(monkeypatch, fail_after_files=False)
    with pytest.raises(OutputError, match="holds files that are not a chairpilot report "
                                          r"\(thesis.tex\)"):
        rp.build_report(d, progress=False)
    assert cli.main(["report", "--out", str(d)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "thesis.tex" in err
    assert _tree(d) == {"thesis.tex": b"keep"}


def test_atomic_dir_keeps_a_symbolic_link_and_aborts_cleanly(tmp_path):
    real = tmp_path / "real"
    real.mkdir()
    (real / "index.html").write_text("old")
    link = tmp_path / "link"
    link.symlink_to(real)
    with AtomicDir(link) as d:
        (d.staging / "index.html").write_text("new")
        d.commit()
    assert link.is_symlink() and (link / "index.html").read_text() == "new"
    with AtomicDir(link) as d:
        (d.staging / "index.html").write_text("never")
    assert (real / "index.html").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link", "real"]


def test_labels_are_escaped_once_and_code_is_dark_on_light():
    html = rp._kpi("identified model: validation fit v / \u03c9", "90 %")
    assert "&amp;" not in html and "\u03c9" in html
    # every rule that gives code a light background also gives it a dark colour (in the dark
    # header, an inherited white would be light on light)
    for rule in re.findall(r"code\{([^}]*)\}", html_blocks.CSS):
        if "background" in rule:
            assert "color:#222" in rule, rule
