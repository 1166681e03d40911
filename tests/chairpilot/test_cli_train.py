"""``chairpilot train``: plumbing, S9 refusal, bad input (the full default run is marked slow)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from chairpilot.cli import main
from conftest import paper_design_document
from chairpilot.design.control.training import NeuralTrainer
from chairpilot.runtime.artefact import dump_artefact, load_design

# a design trained by the default episode method under the design bounds (seed 0): its networks
# meet Ms <= 1.8 at their operating points and the comfort bounds, so the gate accepts them
TRAINED = Path(__file__).resolve().parents[1] / "data" / "designs" / "trained.json"
# an earlier training, before the design bounds (Ms 2.3, overshoot above 10 %)
UNBOUNDED = Path(__file__).resolve().parents[1] / "data" / "drive" / "trained_design.json"


@pytest.fixture(scope="module")
def design_doc():
    """The paper's design (16 corners, 8 samples: stored, tests/conftest.py) with the tracking
    gains that training designed for it (stored, as the weights are: keeps the CLI test fast;
    the optimisation is tested on its own)."""
    doc = paper_design_document()
    stored = load_design(TRAINED)
    doc["tracker"] = stored.tracker.to_dict()
    doc["tracker_design"] = {"method": "model file", "why": "stored gains of the test"}
    if stored.limits.task_speed_scale is not None:  # and the tasks' speed designed with them
        doc["limits"]["task_speed_scale"] = stored.limits.task_speed_scale
    return doc


@pytest.fixture(autouse=True)
def _small_acceptance(monkeypatch):
    """The acceptance on the tasks over a smaller family (the full one runs in train)."""
    import chairpilot.design.control.task_acceptance as ta

    monkeypatch.setattr(ta, "MC_CORNERS", 8)
    monkeypatch.setattr(ta, "MC_SAMPLES", 16)


@pytest.fixture(autouse=True)
def _small_family(monkeypatch, request):
    """The PID synthesis and the S9 gate over 16 corners and 8 samples of the family (the
    command's 64 and 32 run in the slow tests)."""
    import functools

    import chairpilot.design.control.acceptance as acc

    # the slow tests, and the refusal whose message names the peak over the command's family
    full = {"test_gate_refuses_a_network_outside_the_comfort_bounds"}
    if request.node.get_closest_marker("slow") is None and request.function.__name__ not in full:
        monkeypatch.setattr(acc, "train_design", functools.partial(
            acc.train_design, n_corners=16, n_samples=8))


#: the PID pairs this module's commands synthesised, by (design, sizes): see _pid_pair_once
_PID_PAIRS: dict = {}


@pytest.fixture(autouse=True)
def _pid_pair_once(monkeypatch):
    """The PID synthesis of one design at one family size runs once in this module: every
    command here trains the same stored design, and what the tests tell apart comes after the
    synthesis (the stored networks, the gate, the acceptance). Each call gets its own copy
    (a test may change it); the synthesis itself is tested in tests/design/test_pid*.py."""
    import copy

    import chairpilot.design.control.pid as pid

    real = pid.design_pids

    def once(design, **kw):
        if design.sha256 is None:
            return real(design, **kw)
        key = (design.sha256, tuple(sorted(kw.items())))
        if key not in _PID_PAIRS:
            _PID_PAIRS[key] = real(design, **kw)
        return copy.deepcopy(_PID_PAIRS[key])

    monkeypatch.setattr(pid, "design_pids", once)


#: the evaluations this module's commands ran, by (trained design, sizes): see one_evaluation
_EVALUATIONS: dict = {}


@pytest.fixture
def one_evaluation(monkeypatch):
    """The S9 evaluation of one trained design at one family size runs once for the tests
    that take this fixture: they train the same stored design with the same stored networks,
    and what they tell apart comes after it (the acceptance on the tasks, where the command
    writes). Each call gets its own copy (train adds the acceptance to it); the evaluation
    itself is tested in tests/design/test_evaluation.py."""
    import copy

    import chairpilot.design.control.evaluation as ev

    real = ev.evaluate

    def once(design, **kw):
        doc = {k: v for k, v in design.to_dict().items() if k != "provenance"}
        key = (json.dumps(doc, sort_keys=True, default=repr), tuple(sorted(kw.items())))
        if key not in _EVALUATIONS:
            _EVALUATIONS[key] = real(design, **kw)
        return copy.deepcopy(_EVALUATIONS[key])

    monkeypatch.setattr(ev, "evaluate", once)


@pytest.fixture
def design_file(tmp_path, design_doc):
    p = tmp_path / "design.json"
    dump_artefact(p, design_doc)
    return p


class _Stored(NeuralTrainer):
    """A trainer whose fit() takes the stored trained weights (keeps the CLI test fast)."""

    def __init__(self, *, seed: int = 0, **kw):
        super().__init__(seed=seed, progress=False)

    def fit(self, design):
        nn = load_design(TRAINED).nn
        self.weights_ = {"v": (np.array(nn.v.hidden), np.array(nn.v.output)),
                         "w": (np.array(nn.w.hidden), np.array(nn.w.output))}
        self.input_scale_ = {"v": np.array(nn.v.input_scale), "w": np.array(nn.w.input_scale)}
        self.history_ = [{"epoch": 1, "iae_v": 0.0, "iae_w": 0.0, "weight_change": 0.0,
                          "weight_norm_v": 0.0, "weight_norm_w": 0.0}]
        self.converged_, self.epochs_, self.time_s_, self.cpu_s_ = True, 1, 0.0, 0.0
        self.status_, self.hf_bound_ = "stored weights", {}
        return self


def test_train_writes_nn_pid_provenance_and_prints_the_table(monkeypatch, design_file,
                                                              tmp_path, capsys, one_evaluation):
    import chairpilot.workflow.design as wf

    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Stored)
    trained = {}

    def recorded(design, **kw):
        trained["doc, res"] = real(design, **kw)
        return trained["doc, res"]

    real = wf.train_document
    monkeypatch.setattr(wf, "train_document", recorded)
    out = tmp_path / "trained.json"
    rc = main(["train", "--design", str(design_file), "--out", str(out), "--seed", "0"])
    assert rc == 0
    d = load_design(out)
    assert d.nn is not None and d.pid is not None
    assert d.pid.method == "robust_cvxpy"
    raw = json.loads(out.read_text())
    assert raw["provenance"]["training"]["converged"] is True
    assert {"root_locus", "robust_cvxpy"} <= set(raw["pid"]["designs"])
    assert all(s["stable_all"] for s in raw["evaluation"]["stability"].values())
    text = capsys.readouterr().out
    assert "pid_root_locus" in text and "wrote" in text and "target: nominal <=" in text
    # the comfort figures, the network's operating-point margins and the bounds are printed
    assert "comfort on velocity steps" in text and "NN margins away from zero error" in text
    assert "design bounds (Ms <= 1.8" in text
    b = raw["evaluation"]["bounds"]
    assert b["nn"]["passed"] and b["pid_robust_cvxpy"]["passed"]
    assert not raw["evaluation"]["comfort"]["pid_root_locus"]["passed"]
    # the measured ratios are stored with the training provenance
    meas = raw["provenance"]["training"]["measured"]
    assert set(meas["nn_vs_best_pid"]) == {"step_v", "ramp_v", "step_w", "ramp_w"}
    assert meas["nn_vs_best_pid"] == raw["evaluation"]["nn_vs_best_pid"]
    assert meas["target"]["met"] is (not meas["target"]["failing"])
    assert meas["nn_stability"]["stable_all"] is True
    # --out defaults to overwriting --design (the training above, not run again: this checks
    # where the command writes)
    monkeypatch.setattr(wf, "train_document", lambda design, **kw: trained["doc, res"])
    rc = main(["train", "--design", str(design_file)])
    assert rc == 0 and load_design(design_file).nn is not None


def test_unstable_controller_is_refused_and_nothing_written(monkeypatch, design_file,
                                                            tmp_path, capsys):
    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Stored)
    import chairpilot.design.control.pid as pid

    real = pid.design_pids

    def wild(design, **kw):
        sec = real(design, **kw)
        sec["v"] = {"kp": 80.0, "ki": 300.0, "kd": 0.0}
        sec["designs"]["robust_cvxpy"]["v"].update(sec["v"])
        return sec

    monkeypatch.setattr(pid, "design_pids", wild)
    out = tmp_path / "trained.json"
    rc = main(["train", "--design", str(design_file), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "not stable" in err and "S9" in err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


def test_controller_below_the_margins_is_refused(monkeypatch, design_file, tmp_path, capsys):
    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Stored)
    monkeypatch.setattr("chairpilot.design.control.evaluation.MIN_PHASE_MARGIN_DEG", 89.0)
    out = tmp_path / "trained.json"
    rc = main(["train", "--design", str(design_file), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "below the margins" in err and "phase margin" in err
    assert len(err.splitlines()) == 1 and not out.exists()


def test_non_converged_training_is_refused(monkeypatch, design_file, tmp_path, capsys):
    class _Never(_Stored):
        def fit(self, design):
            super().fit(design)
            self.converged_ = False
            self.status_ = "v#0: plateau after 3 iterations, guard failed"
            return self

    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Never)
    out = tmp_path / "t.json"
    assert main(["train", "--design", str(design_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "did not converge" in err and "guard failed" in err and not out.exists()


def test_bad_design_file_is_one_line_and_exit_2(tmp_path, capsys):
    rc = main(["train", "--design", str(tmp_path / "missing.json")])
    err = capsys.readouterr().err
    assert rc == 2 and "missing.json" in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["train", "--design", str(bad)]) == 2


@pytest.mark.slow
def test_full_default_train(design_file, tmp_path):
    out = tmp_path / "trained.json"
    assert main(["train", "--design", str(design_file), "--out", str(out)]) == 0
    d = load_design(out)
    raw = json.loads(out.read_text())
    assert raw["provenance"]["training"]["converged"] is True
    assert d.nn is not None


def test_paper_method_runs_the_papers_online_rule_and_reports_no_convergence(
        monkeypatch, design_file, tmp_path, capsys):
    """``--method paper``: the paper's online rule through the plant Jacobian, lr 0.015.

    Its closed-loop cost does not reach a plateau (it rises epoch after epoch on this chair):
    refused as not converged, one line with the costs, nothing written. The measured ratios
    are regenerated by benchmarks/bench_training.py. (Shortened: 3 epochs of 5 s.)
    """
    from chairpilot.design.control.acceptance import TRAINING_METHODS

    seen = {}

    class _Recorded(NeuralTrainer):
        def fit(self, design):
            seen["method"], seen["gradient"] = self.method, self.gradient
            seen["rate"], seen["decay"] = self.learning_rate, self.decay
            return super().fit(design)

    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Recorded)
    monkeypatch.setitem(TRAINING_METHODS, "paper", {**TRAINING_METHODS["paper"],
                                                    "epoch_s": 5.0, "max_epochs": 3,
                                                    "patience": 2, "tol": 1e-4,
                                                    "progress": False})
    out = tmp_path / "paper.json"
    rc = main(["train", "--design", str(design_file), "--out", str(out), "--method", "paper"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and not out.exists()
    assert seen == {"method": "online", "gradient": "paper", "rate": pytest.approx(0.015),
                    "decay": 1.0}
    assert len(err.splitlines()) == 1 and "did not converge" in err
    assert "closed-loop cost" in err and "epoch cap (3)" in err


def test_gate_refuses_a_network_outside_the_comfort_bounds(monkeypatch, design_file, tmp_path,
                                                           capsys):
    """The networks of the earlier training (Ms 1.9 at zero error, 22 % step overshoot): the
    same bounds as the PID pair refuse them, naming the bound."""

    class _Unbounded(_Stored):
        def fit(self, design):
            super().fit(design)
            nn = load_design(UNBOUNDED).nn
            self.weights_ = {"v": (np.array(nn.v.hidden), np.array(nn.v.output)),
                             "w": (np.array(nn.w.hidden), np.array(nn.w.output))}
            return self

    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Unbounded)
    out = tmp_path / "t.json"
    assert main(["train", "--design", str(design_file), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "outside the design bounds" in err
    assert "nn: sensitivity peak Ms 2.3" in err and "nn: comfort: step_v overshoot" in err
    assert "S9" in err and not out.exists() and len(err) < 400  # short, each bound with its value


def test_unknown_method_is_one_line(design_file, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--design", str(design_file), "--method", "magic"])
    assert exc.value.code == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_a_design_not_accepted_on_the_tasks_is_written_and_train_exits_1(
        monkeypatch, design_file, tmp_path, capsys, one_evaluation):
    import chairpilot.design.control.task_acceptance as ta

    monkeypatch.setattr("chairpilot.design.control.training.NeuralTrainer", _Stored)
    monkeypatch.setattr(ta, "MC_CORNERS", 2)
    monkeypatch.setattr(ta, "MC_SAMPLES", 2)
    monkeypatch.setitem(ta.TASKS, "square", ("max_cross_track_m", 0.001, True))  # 1 mm
    out = tmp_path / "trained.json"
    rc = main(["train", "--design", str(design_file), "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 1
    (line,) = cap.err.strip().splitlines()
    assert line.startswith("chairpilot train: not accepted: ") and "square with nn: max " \
        "cross-track" in line and "needed <= 0.1 cm" in line
    d = load_design(out)  # written all the same, with its verdict
    assert d.acceptance is not None and d.acceptance.accepted is False
    assert d.acceptance.tasks["square/nn"].passed is False and d.acceptance.tasks["door/pid"].passed
    assert d.tracker_design["method"] == "model file"  # given: not optimised
    assert "acceptance on the tasks" in cap.out and "NOT accepted" in cap.out
