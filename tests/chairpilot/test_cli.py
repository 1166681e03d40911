"""chairpilot.cli: the dispatcher turns every user error into one line and a non-zero exit."""

import subprocess
import sys

import pytest

from chairpilot import cli


def _run(*args):
    return subprocess.run([sys.executable, "-m", "chairpilot.cli", *args], capture_output=True,
                          text=True, timeout=120)


def test_every_subcommand_of_the_spec_exists():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("design", "calibrate", "check", "train", "simulate", "emulate", "run", "report"):
        assert name in sub.choices
        assert callable(sub.choices[name].get_default("handler"))


def test_help_shows_the_defaults():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    text = sub.choices["bsp"].format_help()
    assert "(default: 8.0)" in text and "(default: build/runs.csv)" in text
    assert "(default: None)" not in text and "(default: 0)" in text


def test_unknown_option_is_one_line_and_exit_2():
    r = _run("design", "--no-such-option")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert "unrecognized arguments: --no-such-option" in r.stderr


def test_unknown_command_is_one_line():
    r = _run("fly")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0


def test_check_missing_file_is_one_line(tmp_path):
    r = _run("check", str(tmp_path / "nope.json"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "nope.json" in r.stderr
    assert "Traceback" not in r.stderr


def test_check_names_each_artefact_kind_and_its_seal(tmp_path, capsys):
    """A design prints its seal; learned weights load as their unsealed nn section."""
    from pathlib import Path

    from chairpilot.runtime.artefact import WeightsArtefact, dump_artefact, load_design

    src = Path(__file__).resolve().parents[1] / "data" / "drive" / "trained_design.json"
    d = load_design(src)
    assert cli.main(["check", str(src)]) == 0
    assert capsys.readouterr().out.strip() == f"{src}: valid (DriveDesign, sha256 {d.sha256[:12]})"
    w = tmp_path / "weights.json"
    dump_artefact(w, WeightsArtefact(sha256=None, provenance=d.provenance, nn=d.nn))
    assert cli.main(["check", str(w)]) == 0
    assert capsys.readouterr().out.strip() == f"{w}: valid (NeuralWeights)"


def test_unexpected_exception_becomes_one_line(monkeypatch, capsys):
    def boom(args):
        raise ZeroDivisionError("oops")

    import chairpilot.commands.check as check

    monkeypatch.setattr(check, "command", boom)
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    assert cli.main(["check", "x.json"]) == 70
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "ZeroDivisionError" in err


@pytest.mark.parametrize("name", ["run", "simulate", "emulate", "check"])
def test_chair_side_commands_load_neither_the_design_stage_nor_its_libraries(name):
    """Building the parser and the chair-side handler's help loads no design module and none of
    the design stage's heavy libraries."""
    code = (
        "import sys\n"
        "from chairpilot import cli\n"
        "p = cli.build_parser()\n"
        "sub = next(a for a in p._actions if a.dest == 'command')\n"
        f"h = sub.choices[{name!r}].get_default('handler')\n"
        "bad = [n for n in ('casadi', 'cvxpy', 'scipy', 'control', 'matplotlib', 'design')\n"
        "       if n in sys.modules]\n"
        "bad += [n for n in sys.modules if n.startswith('chairpilot.design.')]\n"
        "print(','.join(bad))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


# --------------------------------------------------------------------------- outputs (D4)
import os  # noqa: E402
import shutil  # noqa: E402
import stat  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "data"
DESIGN = DATA / "sim" / "design_minimal.json"
RUNS = DATA / "runs" / "good.csv"


def _argv(command, tmp):
    """A valid command line of ``command`` (inputs copied into ``tmp``), without --out."""
    design = tmp / "in" / "design.json"
    if not design.exists():
        design.parent.mkdir(exist_ok=True)
        shutil.copy(DESIGN, design)
        shutil.copy(RUNS, tmp / "in" / "runs.csv")
    return {"design": ["design"],
            "train": ["train", "--design", str(design)],
            "simulate": ["simulate", "--design", str(design), "--path", "square",
                         "--controller", "pid"],
            "bsp": ["bsp"],
            "calibrate": ["calibrate", "--runs", str(tmp / "in" / "runs.csv")]}[command]


def _target(kind, tmp):
    """An output path of the given kind under ``tmp``; and a check that it is untouched."""
    keep = tmp / "keep.txt"
    keep.write_text("keep")
    t = tmp / "out.json"
    if kind == "symlink":
        t.symlink_to(keep)
        return t, lambda: t.is_symlink() and keep.read_text() == "keep"
    if kind == "fifo":
        os.mkfifo(t)
        return t, lambda: stat.S_ISFIFO(os.lstat(t).st_mode)
    if kind == "directory":
        t.mkdir()
        return t, lambda: t.is_dir() and not any(t.iterdir())
    if kind == "device":
        try:
            os.mknod(t, stat.S_IFCHR | 0o666, os.makedev(1, 3))  # the numbers of /dev/null
        except OSError as exc:
            pytest.skip(f"cannot create a device node here ({exc})")
        return t, lambda: stat.S_ISCHR(os.lstat(t).st_mode)
    if kind == "read_only_dir":  # root ignores permission bits: refused by the directory's mode
        d = tmp / "ro"
        d.mkdir()
        d.chmod(0o555)
        return d / "out.json", lambda: not any(d.iterdir())
    if kind == "under_a_file":
        return keep / "out.json", lambda: keep.read_text() == "keep"
    raise AssertionError(kind)


def _tree(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


@pytest.fixture
def no_work(monkeypatch):
    """Every handler replaced by a recorder: proves the refusal came before the work."""
    calls = []
    build = cli.build_parser

    def build_parser():
        p = build()
        sub = next(a for a in p._actions if a.dest == "command")
        for name, sp in sub.choices.items():
            sp.set_defaults(handler=lambda args, name=name: calls.append(name) or 0)
        return p

    monkeypatch.setattr(cli, "build_parser", build_parser)
    return calls


KINDS = ["symlink", "fifo", "directory", "device", "read_only_dir", "under_a_file"]


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("command", ["design", "train", "simulate", "bsp", "calibrate"])
def test_a_bad_out_is_refused_before_the_work(tmp_path, capsys, no_work, command, kind):
    argv = _argv(command, tmp_path)
    target, untouched = _target(kind, tmp_path)
    before = _tree(tmp_path)
    try:
        assert cli.main(argv + ["--out", str(target)]) == 2
        assert no_work == []  # the handler never ran
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"chairpilot {command}: error: --out "
                                                       f"{target}: ")
        assert ".tmp" not in err and "Traceback" not in err
        assert untouched() and _tree(tmp_path) == before  # nothing replaced, nothing left
    finally:
        if (tmp_path / "ro").exists():
            (tmp_path / "ro").chmod(0o755)
    assert cli.main(argv + ["--out", str(tmp_path / "new" / "ok.json")]) == 0
    assert no_work == [command]  # a good path passes the check (the directory may be created)


@pytest.mark.parametrize("kind", ["symlink", "fifo", "directory", "under_a_file"])
def test_a_bad_log_is_refused_before_the_work(tmp_path, capsys, no_work, kind):
    target, untouched = _target(kind, tmp_path)
    before = _tree(tmp_path)
    argv = _argv("simulate", tmp_path) + ["--log", str(target), "--out", str(tmp_path / "m.j")]
    before = _tree(tmp_path)
    assert cli.main(argv) == 2 and no_work == []
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"error: --log {target}: " in err
    assert untouched() and _tree(tmp_path) == before


def test_rewritten_inputs_and_report_directories_are_checked(tmp_path, capsys, no_work):
    argv = _argv("train", tmp_path)
    link = tmp_path / "link.json"
    link.symlink_to(tmp_path / "in" / "design.json")
    cases = [
        (["train", "--design", str(link)], f"--design {link}: is a symbolic link"),  # no --out
        (_argv("calibrate", tmp_path) + ["--design", str(link), "--out", str(tmp_path / "c")],
         f"--design {link}: is a symbolic link"),
        (["report", "--out", str(tmp_path / "keep.txt")], "is a regular file, not a directory"),
        (["report", "--out", str(tmp_path / "keep.txt" / "r")], "is not a directory"),
        (argv + ["--out", argv[2]], None),  # train --out = --design: its default, allowed
        (_argv("simulate", tmp_path) + ["--out", argv[2]], "is the input --design"),
        (_argv("simulate", tmp_path) + ["--out", str(tmp_path / "a"), "--log",
                                        str(tmp_path / "a")], "is also --out"),
    ]
    (tmp_path / "keep.txt").write_text("keep")
    for args, message in cases:
        rc = cli.main(args)
        err = capsys.readouterr().err
        if message is None:
            assert rc == 0 and err == ""
        else:
            assert rc == 2 and err.count("\n") == 1 and message in err, err
    assert no_work == ["train"]
    assert (tmp_path / "keep.txt").read_text() == "keep" and link.is_symlink()


def test_declared_outputs_override_the_table():
    import argparse

    ns = argparse.Namespace(command="plot", log="run.csv", out=None,
                            output_options={"out": "file"})
    assert cli.output_options(ns) == []  # plot's positional LOG is read, not written
    ns = argparse.Namespace(command="report", out="reports/x", log=None)
    assert cli.output_options(ns) == [("out", "reports/x", "dir")]
    ns = argparse.Namespace(command="train", design="d.json", out=None)
    assert cli.output_options(ns) == [("design", "d.json", "file")]


def _console_script() -> list[str]:
    """The installed ``chairpilot`` script beside this interpreter (else ``-m chairpilot.cli``)."""
    script = Path(sys.executable).with_name("chairpilot")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "chairpilot.cli"]


def _children_cpu_s() -> float:
    """CPU seconds of this process's finished children (not the wall clock: a loaded machine
    stretches that)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def test_the_real_commands_refuse_before_any_work(tmp_path):
    """Console script: nothing on stdout, no progress line, well before the work would end."""
    os.mkfifo(tmp_path / "fifo.json")
    link = tmp_path / "link.json"
    link.symlink_to(DESIGN)
    for argv, target in ((_argv("train", tmp_path) + ["--out", str(link)], link),
                         (_argv("simulate", tmp_path) + ["--out", str(tmp_path / "fifo.json")],
                          tmp_path / "fifo.json")):
        cpu0 = _children_cpu_s()
        r = subprocess.run([*_console_script(), *argv], capture_output=True, text=True,
                           timeout=120)
        elapsed = _children_cpu_s() - cpu0  # CPU time: the same on a busy machine
        assert r.returncode == 2 and r.stdout == "", r.stderr
        assert r.stderr.count("\n") == 1 and f"--out {target}: " in r.stderr
        assert "done in" not in r.stderr and elapsed < 8.0  # training alone takes ~10 s
    assert link.is_symlink() and stat.S_ISFIFO(os.lstat(tmp_path / "fifo.json").st_mode)


def test_logs_and_metrics_get_the_users_umask(tmp_path, capsys):
    argv = _argv("simulate", tmp_path) + ["--path", str(tmp_path / "p.csv")]
    (tmp_path / "p.csv").write_text("x,y\n0,0\n1,0\n")
    old = os.umask(0o002)
    try:
        rc = cli.main(argv + ["--log", str(tmp_path / "o" / "log.csv"),
                              "--out", str(tmp_path / "o" / "m.json")])
    finally:
        os.umask(old)
    assert rc == 0, capsys.readouterr().err
    for name in ("log.csv", "m.json"):
        assert stat.S_IMODE(os.stat(tmp_path / "o" / name).st_mode) == 0o664
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["log.csv", "m.json"]


def test_a_writer_left_open_by_a_failing_command_leaves_no_temporary(tmp_path, capsys,
                                                                      monkeypatch):
    from chairpilot.runtime.atomicfile import AtomicFile
    from chairpilot.runtime.errors import ChairpilotError

    def handler(args):
        f = AtomicFile(args.out)
        f.file.write("half")
        raise ChairpilotError("the work failed after the output was opened")

    import chairpilot.commands.design as design

    monkeypatch.setattr(design, "command", handler)
    assert cli.main(["design", "--out", str(tmp_path / "d.json")]) == 2
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- seeds
def _required_options(parser, tmp):
    """Values for the required options and positionals of a subcommand (a choice, or a path)."""
    argv = []
    for a in parser._actions:
        if a.option_strings and not a.required:
            continue
        if not a.option_strings and a.nargs in ("?", "*"):
            continue
        value = str(next(iter(a.choices))) if a.choices else str(tmp / f"x_{a.dest}")
        argv += [a.option_strings[0], value] if a.option_strings else [value]
    return argv


@pytest.mark.parametrize("seed", ["-1", "-99999", "4294967296", str(10**30)])
def test_a_seed_out_of_range_is_one_line_for_every_command_that_takes_one(capsys, no_work,
                                                                          tmp_path, seed):
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    with_seed = sorted(name for name, sp in sub.choices.items()
                       if any(a.dest == "seed" for a in sp._actions))
    assert {"train", "simulate", "bsp", "report", "emulate"} <= set(with_seed)
    for name in with_seed:
        argv = (_argv(name, tmp_path) if name in ("train", "simulate") else
                [name, *_required_options(sub.choices[name], tmp_path)])
        try:
            rc = cli.main([*argv, "--seed", seed])
        except SystemExit as exc:  # a command's own argparse type refused it while parsing
            rc = exc.code
        assert rc == 2, name
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"chairpilot {name}: error: ")
        assert "--seed" in err and seed in err, err
    assert no_work == []
    assert cli.main(["bsp", "--seed", "4294967295", "--out", str(tmp_path / "r.csv")]) == 0
    assert capsys.readouterr().err == "" and no_work == ["bsp"]


# --------------------------------------------------------------------------- stderr
def test_library_warnings_do_not_reach_the_user(capsys, monkeypatch):
    import logging

    def handler(args):
        import numpy as np

        warnings.warn_explicit("the scipy kind", RuntimeWarning, "scipy/signal/_x.py", 1,
                               module="scipy.signal._x")
        warnings.warn("cvxpy: Solution may be inaccurate.", UserWarning)
        np.log(np.zeros(1))  # numpy's divide-by-zero RuntimeWarning
        logging.getLogger("a_library").warning("a library's log record")
        own = logging.getLogger("a_library_with_its_own_handler")  # as cvxpy's logger is
        own.propagate = False
        own.handlers = [logging.StreamHandler(sys.stderr)]
        own.warning("its own handler's record")
        print("ok")
        return 0

    import chairpilot.commands.check as check

    monkeypatch.setattr(check, "command", handler)
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    assert cli.main(["check", "x.json"]) == 0
    out, err = capsys.readouterr()
    assert out == "ok\n" and err == ""
    monkeypatch.setenv("CHAIRPILOT_DEBUG", "1")  # developers see them
    assert cli.main(["check", "x.json"]) == 0
    out, err = capsys.readouterr()
    assert "the scipy kind" in err and "Solution may be inaccurate" in err
    assert "divide by zero" in err and "a library's log record" in err
    assert "its own handler's record" in err


def test_library_warnings_do_not_break_the_one_line_error(capsys, monkeypatch):
    def handler(args):
        warnings.warn("scipy.optimize: Values in x were outside bounds", RuntimeWarning)
        raise cli.ChairpilotError("the input was bad")

    import chairpilot.commands.check as check

    monkeypatch.setattr(check, "command", handler)
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    assert cli.main(["check", "x.json"]) == 2
    assert capsys.readouterr().err == "chairpilot check: error: the input was bad\n"


def test_chairpilot_warnings_are_one_line_each_once(capsys, monkeypatch):
    from chairpilot.runtime.errors import ModelWarning

    def handler(args):
        for _ in range(3):
            warnings.warn("m.toml: [limits] v_max = 3 m/s is unusual\n(second line)",
                          ModelWarning)
        return 0

    import chairpilot.commands.check as check

    monkeypatch.setattr(check, "command", handler)
    assert cli.main(["check", "x.json"]) == 0
    assert capsys.readouterr().err == ("chairpilot check: warning: m.toml: [limits] v_max = 3 "
                                       "m/s is unusual (second line)\n")


def test_an_unusual_model_warns_through_the_real_command(tmp_path):
    model = tmp_path / "m.toml"
    model.write_text("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\n"
                     "[limits]\nv_max = 3.0\nwheel_speed_max = 3.0\n")
    r = _run("bsp", "--model", str(model), "--runs", "1", "--out", str(tmp_path / "r.csv"))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("chairpilot bsp: warning: ")]
    assert len(lines) == 2 and all(str(model) in ln for ln in lines)
    assert "v_max = 3 m/s is unusual" in lines[0] and "controlled stop" in lines[1]


def test_environment_errors_are_one_line(capsys, monkeypatch):
    import errno as errno_

    def handler(args):
        raise OSError(errno_.ENOSPC, "No space left on device")

    import chairpilot.commands.check as check

    monkeypatch.setattr(check, "command", handler)
    assert cli.main(["check", "x.json"]) == 2
    assert capsys.readouterr().err == "chairpilot check: error: No space left on device\n"
