"""The generated C step (chairpilot.design.codegen.drive_step, chairpilot codegen): compiles warning-free, replays the
Python runtime's vectors to 1e-12 relative, and covers saturation, rate limits, anti-windup and
the PID fallback."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

from chairpilot.design.codegen import drive_step as codegen  # noqa: E402
from chairpilot.runtime.artefact import dump_artefact, load_design  # noqa: E402
from chairpilot.runtime.cengine import STEP_IN_EXTRA, STEP_OUT_EXTRA, load_engine  # noqa: E402

# columns of the step's inputs and outputs (chairpilot.runtime.cengine's layout)
SCALE, MEAS_V, MEAS_W, LEARN = 8, 9, 10, 11
V_T, V_C, U_CHAIR, U_LOOP = 0, 2, slice(4, 6), slice(6, 8)
LIMITER = slice(STEP_OUT_EXTRA, STEP_OUT_EXTRA + 4)
DRIVE = STEP_OUT_EXTRA + 4  # the drive state in the outputs

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on the PATH")
RTOL = 1e-12
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]


def _loop_fixtures():
    path = Path(__file__).resolve().parents[1] / "runtime" / "loop_fixtures.py"
    spec = importlib.util.spec_from_file_location("codegen_loop_fixtures", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def codegen_design_doc(model) -> dict:
    """A valid design with a two-state compensator and a small weight bound (so the neural
    pair reaches the bound and the PID fallback is exercised)."""
    doc = _loop_fixtures().minimal_design_doc(model)
    K = np.array(doc["compensator"]["D"])
    doc["compensator"] = {"method": "tustin", "A": [[0.9, 0.05], [0.0, 0.8]],
                          "B": [[0.1, 0.0], [0.02, 0.1]], "C": [[0.3, 0.1], [0.05, 0.2]],
                          "D": K.tolist()}
    doc["nn"]["weight_bound"] = 3.0
    return doc


@pytest.fixture(scope="module")
def design(paper_model, tmp_path_factory):
    return dump_artefact(tmp_path_factory.mktemp("cg") / "design.json",
                         codegen_design_doc(paper_model))


@pytest.fixture(scope="module")
def generated(design, tmp_path_factory):
    out = {}
    for ctl in ("nn", "pid"):
        d = tmp_path_factory.mktemp(f"gen_{ctl}")
        codegen.generate(design, ctl, d, n_vectors=1500)
        out[ctl] = d
    return out


def _rel(got, want) -> np.ndarray:
    """|got - want| relative to the largest |want| of each output over the run (as the C
    harness measures it; element by element the ratio is meaningless at a zero crossing)."""
    got, want = np.atleast_2d(np.asarray(got, float)), np.atleast_2d(np.asarray(want, float))
    scale = np.max(np.abs(want), axis=0)
    d = np.abs(got - want)
    return np.where(d == 0.0, 0.0, d / np.where(scale == 0.0, 1e-300, scale))


def test_quiet_unused_marks_only_unused_parameters():
    code = "static int f(const double** arg, double* w, int mem) {\n  return arg[0][0] > 0;\n}\n"
    out = codegen.quiet_unused(code)
    assert "(void)w;" in out and "(void)mem;" in out and "(void)arg;" not in out


@needs_cc
@pytest.mark.parametrize("ctl", ["nn", "pid"])
def test_sources_compile_warning_free_and_the_harness_replays_the_vectors(generated, ctl,
                                                                           tmp_path):
    d = generated[ctl]
    exe = tmp_path / "harness"
    proc = subprocess.run([CC, *STRICT, "-o", str(exe), str(d / "harness.c"),
                           str(d / "chairpilot_step.c"), str(d / "chairpilot_api.c"), "-lm"],
                          capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    run = subprocess.run([str(exe), str(d / "vectors.bin")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    worst = float(run.stdout.split("max_rel_diff")[1].split()[0])
    assert worst <= RTOL


@needs_cc
def test_the_harness_fails_on_a_wrong_vector(generated, tmp_path):
    d = generated["pid"]
    x0, ext, outs = codegen.read_vectors(d / "vectors.bin")
    outs[700, 4] *= 1.0 + 1e-9  # one chair input off by 1e-9 relative
    codegen.write_vectors(tmp_path / "bad.bin", x0, ext, outs)
    exe = tmp_path / "harness"
    subprocess.run([CC, *STRICT, "-o", str(exe), str(d / "harness.c"),
                    str(d / "chairpilot_step.c"), str(d / "chairpilot_api.c"), "-lm"],
                   check=True)
    run = subprocess.run([str(exe), str(tmp_path / "bad.bin")], capture_output=True, text=True)
    assert run.returncode == 1 and "at_step 700 output 4" in run.stdout


def test_vectors_cover_saturation_rate_limits_anti_windup_and_the_fallback(design, generated):
    spec = codegen.step_spec(design, "nn")
    x0, ext, outs = codegen.read_vectors(generated["nn"] / "vectors.bin")
    lim = spec.limits
    o = spec.layout.offsets()
    v_t, v_c, a = outs[:, V_T], outs[:, V_C], outs[:, LIMITER][:, 2]
    assert np.any(np.abs(v_t) > lim.v_max)  # targets beyond the speed limit ...
    assert np.max(np.abs(v_c)) <= lim.v_max * (1 + 1e-12)  # ... limited
    assert np.any(np.isclose(np.abs(a), lim.a_max))  # acceleration limit active
    u_max = np.asarray(spec.coeffs.u_max)
    u_chair = outs[:, U_CHAIR]
    assert np.any(np.isclose(np.abs(u_chair), u_max))  # chair inputs saturated
    u_loop = outs[:, U_LOOP]
    # anti-windup: a loop output held at its limit for several steps, not beyond it
    at_limit = np.isclose(np.abs(u_loop), u_max).all(axis=1) | np.isclose(
        np.abs(u_chair), u_max).any(axis=1)
    assert at_limit.sum() > 10 and np.all(np.abs(u_loop) <= u_max)
    fb = outs[:, DRIVE + o["fallback"][0]]
    assert fb[0] == 0.0 and fb[-1] == 1.0  # the neural pair fell back to the PID, latched
    assert np.all(np.diff(fb) >= 0)
    assert np.any(np.isnan(ext[:, MEAS_V])) and np.any(np.isinf(ext[:, MEAS_W]))
    assert np.any(ext[:, SCALE] == 0.5) and np.any(ext[:, LEARN] == 0.0)


@pytest.mark.parametrize("ctl", ["nn", "pid"])
def test_vectors_cover_the_v_outputs_bleed_at_rest(design, generated, ctl):
    """A stop with a turn on the spot, the chair measured at rest: the v output bleeds in the
    vectors the C replays (the same inputs with the bleed off give other v outputs there, the
    omega outputs before the first bleeding period alike)."""
    import dataclasses

    spec = codegen.step_spec(design, ctl)
    x0, ext, outs = codegen.read_vectors(generated[ctl] / "vectors.bin")
    held = dataclasses.replace(spec, coeffs=dataclasses.replace(spec.coeffs,
                                                                rest_tau=float("inf")))
    _, _, plain = codegen.reference_vectors(held, len(ext))
    differ = outs[:, U_LOOP.start] != plain[:, U_LOOP.start]
    assert differ.sum() > 20
    first = int(np.argmax(differ))
    assert ext[first, SCALE] == 0.5  # in the stop-and-turn phase
    np.testing.assert_array_equal(outs[:first], plain[:first])
    assert np.any(np.abs(outs[ext[:, SCALE] == 0.5, U_LOOP.start + 1]) > 0.05)  # turning


def _replay_ctypes(engine, x0, ext):
    a_in, a_out, call = engine.step_flat()
    n_ext = STEP_IN_EXTRA
    a_in[n_ext:] = x0
    got = np.zeros((ext.shape[0], a_out.size))
    for k in range(ext.shape[0]):
        a_in[:n_ext] = ext[k]
        call()
        got[k] = a_out
        a_in[n_ext:] = a_out[STEP_OUT_EXTRA:]
    return got


@needs_cc
@pytest.mark.parametrize("ctl", ["nn", "pid"])
def test_python_and_c_agree_through_ctypes(generated, ctl, tmp_path):
    engine = load_engine(generated[ctl], cache=tmp_path)
    x0, ext, outs = codegen.read_vectors(generated[ctl] / "vectors.bin")
    got = _replay_ctypes(engine, x0, ext)
    assert np.max(_rel(got, outs)) <= RTOL
    # the same through the stepper (the state alternating between two arrays, no copy)
    inp, out, call, current = engine.stepper(x0)
    got = np.zeros_like(outs)
    for k in range(ext.shape[0]):
        inp[:] = ext[k]
        call()
        got[k, :STEP_OUT_EXTRA] = out
        got[k, STEP_OUT_EXTRA:] = current()
    assert np.max(_rel(got, outs)) <= RTOL
    # the pieces alone, on the same inputs
    spec = codegen.step_spec(engine_design(generated[ctl]), ctl)
    rng = np.random.default_rng(1)
    rows = rng.choice(ext.shape[0], 50, replace=False)
    for name, inputs in (("track", [ext[k, :8] for k in rows]),
                         ("limit", [np.concatenate([outs[k - 1, LIMITER], outs[k, 0:2],
                                                    ext[k, SCALE:SCALE + 1]]) for k in rows])):
        c = [engine.eval(name, x) for x in inputs]
        p = [codegen.reference_eval(spec, name, x) for x in inputs]
        assert np.max(_rel(c, p)) <= RTOL


def engine_design(directory: Path):
    import json

    return load_design(json.loads((directory / "chairpilot_codegen.json").read_text())["design"])


@needs_cc
@pytest.mark.slow
def test_python_and_c_agree_over_1e5_steps(design, tmp_path):
    spec = codegen.step_spec(design, "nn")
    x0, ext, outs = codegen.reference_vectors(spec, 100_000, seed=3)
    codegen.generate(design, "nn", tmp_path / "g", n_vectors=10)
    engine = load_engine(tmp_path / "g", cache=tmp_path / "cache")
    got = _replay_ctypes(engine, x0, ext)
    assert np.max(_rel(got, outs)) <= RTOL


def test_codegen_command_writes_the_directory_and_refuses_bad_input(design, tmp_path,
                                                                      capsys):
    from chairpilot.cli import main

    out = tmp_path / "c"
    assert main(["codegen", "--design", str(design.source), "--controller", "pid",
                 "--vectors", "50", "--out", str(out)]) == 0
    assert (out / "chairpilot_codegen.json").is_file() and (out / "Makefile").is_file()
    capsys.readouterr()
    # a regular file as --out, a design without the neural pair, a bad --vectors: exit 2
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["codegen", "--design", str(design.source), "--out", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and len(err.strip().splitlines()) == 1
    assert main(["codegen", "--design", str(tmp_path / "missing.json"),
                 "--out", str(tmp_path / "d")]) == 2
    assert "missing.json" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
    with pytest.raises(SystemExit) as e:
        main(["codegen", "--design", str(design.source), "--vectors", "0", "--out",
              str(tmp_path / "d")])
    assert e.value.code == 2


def test_a_symlink_in_the_output_directory_is_never_replaced(design, tmp_path):
    out = tmp_path / "c"
    out.mkdir()
    target = tmp_path / "elsewhere"
    target.write_text("keep")
    (out / "harness.c").symlink_to(target)
    from chairpilot.runtime.atomicfile import OutputError

    with pytest.raises(OutputError, match="harness.c"):
        codegen.generate(design, "pid", out, n_vectors=10)
    assert target.read_text() == "keep" and (out / "harness.c").is_symlink()
    assert sorted(p.name for p in out.iterdir()) == ["harness.c"]  # nothing else written


def test_a_design_without_the_neural_pair_is_refused_in_one_line(paper_model, tmp_path,
                                                                  capsys):
    from chairpilot.cli import main

    doc = codegen_design_doc(paper_model)
    del doc["nn"]
    path = tmp_path / "pid_only.json"
    dump_artefact(path, doc)
    assert main(["codegen", "--design", str(path), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nn" in err and str(path) in err and len(err.splitlines()) == 1
    assert not (tmp_path / "c").exists()
    assert main(["codegen", "--design", str(path), "--controller", "pid", "--vectors", "20",
                 "--out", str(tmp_path / "c")]) == 0


def test_vectors_exercise_the_limiters_bisection(design, generated):
    """The generated C runs the limiter's bisection only when the preferred accelerations are
    infeasible: the vectors must contain such periods (and the equality tests cover them)."""
    spec = codegen.step_spec(design, "nn")
    x0, ext, outs = codegen.read_vectors(generated["nn"] / "vectors.bin")
    with codegen._sx_logic():
        front, _ = codegen._limiter_pieces(spec, codegen.casadi_ops())
    prev = np.zeros(4)
    infeasible = 0
    for k in range(ext.shape[0]):
        r = np.asarray(front(np.concatenate([prev, outs[k, 0:2],
                                             ext[k, SCALE:SCALE + 1]]))).ravel()
        infeasible += r[2] == 0.0
        prev = outs[k, LIMITER]
    assert 0 < infeasible < ext.shape[0]


@needs_cc
def test_simulate_with_the_c_engine(design, generated, tmp_path, monkeypatch, capsys):
    """On the short waypoint path (a start, a bend, an end): the same run from either engine
    shows on any path."""
    from chairpilot.cli import main

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    path = Path(__file__).resolve().parents[1] / "data" / "hw_io" / "short_path.csv"
    common = ["simulate", "--design", str(design.source), "--path", str(path)]
    out_py, out_c = tmp_path / "py.json", tmp_path / "c.json"
    assert main([*common, "--controller", "pid", "--out", str(out_py)]) == 0
    assert main([*common, "--controller", "pid", "--engine", "c", "--c-sources",
                 str(generated["pid"]), "--out", str(out_c)]) == 0
    import json

    a, b = json.loads(out_py.read_text()), json.loads(out_c.read_text())
    assert a["completed"] and b["completed"]
    assert abs(a["rms_cross_track_m"] - b["rms_cross_track_m"]) <= 1e-9 * a["rms_cross_track_m"]
    capsys.readouterr()
    # sources of the other controller; --c-sources without --engine c: one line, exit 2
    assert main([*common, "--controller", "pid", "--engine", "c", "--c-sources",
                 str(generated["nn"]), "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert "controller" in err and len(err.splitlines()) == 1
    assert main([*common, "--c-sources", str(generated["nn"]), "--out",
                 str(tmp_path / "y.json")]) == 2
    assert "--c-sources is only used with --engine c" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists() and not (tmp_path / "y.json").exists()
