"""`chairpilot design`: audit printed, artefact written, one-line errors, --quiet."""

import subprocess
import sys
from pathlib import Path

from chairpilot.cli import main
from chairpilot.runtime.artefact import load_design

DATA = Path(__file__).resolve().parents[1] / "data" / "design"
ROOT = Path(__file__).resolve().parents[2]


def test_design_prints_audit_and_writes(tmp_path, capsys):
    out = tmp_path / "build" / "design.json"
    assert main(["design", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "quantity" in text and "inconsistent" in text and "12332" in text
    assert "SPEC" not in text and "section 10" not in text  # the output speaks of the project
    assert text.strip().splitlines()[-1].startswith(f"{out}: design for paper.toml verified")
    assert load_design(out).compensator.method in ("zoh", "foh", "tustin", "matched")


def test_quiet_prints_nothing(tmp_path, capsys):
    out = tmp_path / "d.json"
    assert main(["design", "--quiet", "--out", str(out),
                 "--model", str(DATA / "other.toml")]) == 0
    assert capsys.readouterr().out == "" and out.exists()


def test_refusal_is_one_line_exit_2_and_no_file(tmp_path):
    out = tmp_path / "d.json"
    r = subprocess.run([sys.executable, "-m", "chairpilot.cli", "design", "--model",
                        str(DATA / "g11_rhp_zero.toml"), "--out", str(out)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "right-half-plane zero at s = 0.8" in lines[0]
    assert "g11_rhp_zero.toml" in lines[0] and "Traceback" not in r.stderr
    assert not out.exists()


def test_missing_model_file_is_one_line(tmp_path, capsys):
    assert main(["design", "--model", str(tmp_path / "nope.toml"),
                 "--out", str(tmp_path / "d.json")]) == 2
    err = capsys.readouterr().err
    assert "nope.toml: model file not found" in err and not (tmp_path / "d.json").exists()
