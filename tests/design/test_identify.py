"""chairpilot.design.identification.identifier: the chair's 2x2 model from experiments on the simulated chair.

The logs come from the real runner (chairpilot.runtime.excite) on the simulated chair (encoder
quantisation; 1 % measurement noise on each wheel's increment; for the chair that is not the
paper's, a load that varies by +-5 % between experiments). Measured on this machine (seed 0):

* the paper's chair (4.1), 3 logs of 30 s: every entry's frequency response within 0.1 % over
  0.1-10 rad/s; d12, c within 0.5 %, the discrete models' coefficients within 0.02 %;
* the other chair, 4 logs of 40 s, load +-5 %: g11, g22 within 1.2 % of the mean of the
  experiments' chairs (within 2.5 % of the chair's nominal model), g12, g21 within 0.3 % of
  the diagonal's scale; validation fit (another chair of the same load range) v 94 %, w 92 %;
  the family (about +-7 % gain, +-9 % time constants) holds every experiment's chair;
* ignoring the period mean (predicting v(t_k)) biases g22 by 5-6 % at 10 rad/s.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.excitation import excitation_signal
from chairpilot.runtime.excite import excite_config, plan_excitation, run_excitation
from chairpilot.runtime.lti import TransferFunction, c2d_zoh, tf_to_ss
from chairpilot.runtime.model import Plant, Uncertainty, load_model, parse_model
from chairpilot.simulation.family import PlantFamily
from chairpilot.simulation.sim_chair import SimChair

import chairpilot.design.identification.identifier as identify
from chairpilot.design.identification.identifier import (ChairIdentifier, IdentificationError, family_covers, fit_percent,
                             parse_experiment, period_mean_filter, read_experiment,
                             sample_filter, simulate)

ROOT = Path(__file__).resolve().parents[2]
TRUE_CHAIR = ROOT / "tests" / "data" / "models" / "valid" / "identify_true_chair.toml"
TS = 0.02
W_BAND = np.geomspace(0.1, 10.0, 200)
NOISE = 0.01  # relative noise of each wheel's increment per period
LOAD = 0.05  # the load's variation between experiments (gains, time constants)


def experiments(out: Path, true, plants, *, duration: float, seed: int) -> list[Path]:
    """One excite log per plant: the runner on the simulated chair (true geometry), the
    signals ``chairpilot excite`` plans with the paper's model (the default base)."""
    out.mkdir(parents=True, exist_ok=True)
    base = load_model()
    cfg = excite_config(base)
    plan = plan_excitation(base, kind="prbs", duration=duration, repeats=len(plants),
                           seed=seed)
    logs = []
    for r, (plant, sig) in enumerate(zip(plants, plan.signals)):
        chair = SimChair(plant=plant, geometry=true.geometry, ts=true.ts, limits=true.limits,
                         seed=seed + r, slip=NOISE)
        res = run_excitation(chair, sig, cfg, clock=SimClock(true.ts),
                             log=out / f"log_{seed + r}.csv")
        assert res.completed, res
        logs.append(out / f"log_{seed + r}.csv")
    return logs


def load_plants(true, n: int, seed: int) -> list[Plant]:
    fam = PlantFamily(true.plant, Uncertainty(LOAD, LOAD))
    return [fam.plant_at(x) for x in fam.sample_parameters(n, seed=seed)]


def response_errors(plant: Plant, truths: list[Plant]) -> dict[str, float]:
    """Largest error over 0.1-10 rad/s against the mean response of ``truths``: relative for
    g11, g22; for g12, g21 relative to the diagonal entry of the same output."""
    out = {}
    for name in ("g11", "g12", "g21", "g22"):
        h0 = np.mean([getattr(q, name)(1j * W_BAND) for q in truths], axis=0)
        scale = np.abs(np.mean([getattr(q, "g11" if name[1] == "1" else "g22")(1j * W_BAND)
                                for q in truths], axis=0))
        err = np.abs(getattr(plant, name)(1j * W_BAND) - h0)
        out[name] = float(np.max(err / (np.abs(h0) if name in ("g11", "g22") else scale)))
    return out


@pytest.fixture(scope="module")
def paper_logs(tmp_path_factory, paper_model):
    out = tmp_path_factory.mktemp("paper")
    return experiments(out, paper_model, [paper_model.plant] * 3, duration=30.0, seed=0)


@pytest.fixture(scope="module")
def paper_fit(paper_logs, paper_model):
    return ChairIdentifier(base=paper_model).fit([read_experiment(p) for p in paper_logs])


@pytest.fixture(scope="module")
def true_chair():
    return load_model(TRUE_CHAIR)


@pytest.fixture(scope="module")
def loaded(tmp_path_factory, true_chair):
    """4 estimation experiments of 40 s, each with its own load, and 2 validation experiments
    (other signals and noise) with the loads of the first two."""
    out = tmp_path_factory.mktemp("true")
    plants = load_plants(true_chair, 4, seed=0)
    logs = experiments(out, true_chair, plants, duration=40.0, seed=0)
    logs += experiments(out, true_chair, plants[:2], duration=40.0, seed=10)
    return plants, logs


@pytest.fixture(scope="module")
def loaded_fit(loaded):
    plants, logs = loaded
    return ChairIdentifier().fit([read_experiment(p) for p in logs[:4]])


# --------------------------------------------------------------------------- the data

def _log_text(rows: list[str]) -> str:
    t = np.arange(200) * TS
    body = [f"{x!r},0.1,0.2,0.0,0.0" for x in t]
    return "\n".join(rows[:1] + (rows[1:] if len(rows) > 1 else body)) + "\n"


GOOD_HEADER = "t,u1,u2,v,w"


@pytest.mark.parametrize("text, words", [
    ("", "line 1: missing header"),
    ("t,u1,u2,v\n0,0,0,0\n", "line 1: missing column 'w'"),
    ("t,u1,u2,v,w,v\n", "line 1: column 'v' appears twice"),
    ("t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,0,0\n", "line 3: 4 cells, expected 5"),
    ("t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,abc,0,0\n", "line 3: column 'u2': 'abc' is not a number"),
    ("t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,0,nan,0\n", "line 3: column 'v': nan is not finite"),
    ("t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,0,0,inf\n", "line 3: column 'w': inf is not finite"),
    ("t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,0,0,0\n0.02,0,0,0,0\n0.04,0,0,0,0\n",
     "non-uniform sampling"),
    ("t,u1,u2,v,w\n" + "".join(f"{0.02 * k!r},0,0,0,0\n" for k in range(50)),
     "1.00 s of data (50 samples); at least 2 s"),
    ("t,u1,u2,v,w\n" + "".join(f"{0.02 * k + (0.005 if k == 70 else 0)!r},0,0,0,0\n"
                               for k in range(150)), "line 72: time step"),
])
def test_malformed_logs_are_refused_in_one_line(text, words):
    with pytest.raises(IdentificationError) as exc:
        parse_experiment(text, source="bad.csv")
    msg = str(exc.value)
    assert msg.startswith("bad.csv: ") and words in msg and "\n" not in msg, msg


def test_extra_columns_and_blank_lines_are_ignored():
    text = "x,t,u1,u2,v,w,note\n" + "".join(
        f"9,{0.02 * k!r},{k % 3},{k % 5},{0.1 * k},{-0.1 * k},hello\n\n" for k in range(120))
    e = parse_experiment(text, source="ok.csv")
    assert e.n == 120 and e.ts == pytest.approx(TS) and e.u[4].tolist() == [1.0, 4.0]
    assert e.y[10].tolist() == [1.0, -1.0]


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(IdentificationError, match="nope.csv: log file not found"):
        read_experiment(tmp_path / "nope.csv")


def _exp(u: np.ndarray, source: str = "x.csv") -> identify.Experiment:
    return identify.Experiment(source=source, t=np.arange(u.shape[0]) * TS, u=u,
                               y=np.zeros_like(u), ts=TS)


@pytest.mark.parametrize("make, words", [
    (lambda u: np.column_stack((u[:, 0], np.zeros(len(u)))), "input u2 is not excited"),
    (lambda u: np.column_stack((np.full(len(u), 0.3), u[:, 1])), "input u1 is not excited"),
    (lambda u: np.column_stack((u[:, 0], 0.5 * u[:, 0])), "u1 and u2 move together"),
    (lambda u: np.column_stack((u[:, 0], np.roll(u[:, 0], 1))), "u1 and u2 move together"),
    (lambda u: np.column_stack((u[:, 0], np.sin(0.5 * np.arange(len(u)) * TS))),
     "input u2 does not excite a model with 2 poles"),  # one sine: two parameters at most
])
def test_an_input_that_is_not_excited_is_refused(make, words):
    u = np.asarray(excitation_signal("prbs", duration=20.0, ts=TS, amplitude=(0.3, 0.3)).u)
    with pytest.raises(IdentificationError, match=words):
        identify.check_excitation(_exp(make(u)), order=2)
    identify.check_excitation(_exp(u), order=2)  # the designed signal passes


# --------------------------------------------------------------------------- the model

def test_the_period_mean_filter_is_the_exact_mean():
    """Against a fine integration of the continuous system (1000 sub-steps a period)."""
    den = (1.0, 0.7, 0.1)  # (1 + 0.5 s)(1 + 0.2 s)
    from scipy import signal

    b, a = period_mean_filter(den, TS)
    assert b.sum() / a.sum() == pytest.approx(1.0, rel=1e-12) and b[0] == 0.0
    u = np.asarray(excitation_signal("prbs", duration=20.0, ts=TS, amplitude=(1, 1)).u)[:, 0]
    ss = c2d_zoh(tf_to_ss(TransferFunction.from_coeffs([1.0], den[::-1])), TS / 1000)
    # the 1000 sub-steps of a period at its held input, x_j = P_j x + Q_j u, and their
    # trapezoid sum, as matrices once (the same integration, not run again every period)
    step, into = np.eye(2), np.zeros(2)
    sum_x, sum_u = np.zeros((2, 2)), np.zeros(2)
    for _ in range(1000):
        step1, into1 = ss.A @ step, ss.A @ into + ss.B[:, 0]
        sum_x += 0.5 * (step + step1)
        sum_u += 0.5 * (into + into1)
        step, into = step1, into1
    x = np.zeros(2)
    mean = np.zeros(201)
    for k in range(1, 201):
        mean[k] = float(ss.C[0] @ (sum_x @ x + sum_u * u[k - 1])) / 1000
        x = step @ x + into * u[k - 1]
    ybar = signal.lfilter(b, a, u)[:201]
    assert np.max(np.abs(ybar - mean[:201])) < 1e-6
    b2, a2 = sample_filter(den, TS)  # the sample-instant output is something else
    assert np.max(np.abs(signal.lfilter(b2, a2, u)[:201] - mean[:201])) > 1e-2


def test_simulate_takes_any_strictly_proper_entry(paper_model):
    zero = TransferFunction.from_coeffs([0.0], [1.0])
    lead = TransferFunction.from_coeffs([0.5, 1.0], [0.1, 0.7, 1.0])  # a finite zero
    u = np.asarray(excitation_signal("steps", duration=20.0, ts=TS, amplitude=(1, 1)).u)
    y = simulate(Plant(lead, zero, zero, paper_model.plant.g22), u, TS)
    assert np.all(y[:, 0] == simulate(Plant(lead, zero, zero, zero), u, TS)[:, 0])
    k = int(19.0 / TS)  # the tail of the signal: back at rest, as the DC gain says
    assert abs(y[k, 0]) < 1e-2 and np.max(np.abs(y[:, 1])) > 0.5


def test_fit_percent_is_matlabs_compare():
    y = np.array([[1.0, 2.0], [3.0, 2.0], [5.0, 2.0]])
    f = fit_percent(y, np.array([[1.0, 2.0], [3.0, 2.0], [4.0, 2.0]]))
    assert f[0] == pytest.approx(100 * (1 - 1 / math.sqrt(8))) and math.isnan(f[1])


# --------------------------------------------------------------------------- the paper's chair

def test_the_paper_chair_is_recovered(paper_fit, paper_model):
    err = response_errors(paper_fit.plant_, [paper_model.plant])
    assert err["g11"] < 0.005 and err["g22"] < 0.005, err  # measured 0.0001-0.0004
    assert err["g12"] < 0.002 and err["g21"] < 0.002, err
    assert paper_fit.starts_ == {"v": (5, 5), "w": (5, 5)}  # every start, the same optimum
    g = paper_fit.entries_["g11"]
    assert abs(g.gain - 1.4) < 4 * g.gain_std  # the standard deviations are honest
    assert np.all(np.abs(np.asarray(g.taus) - (0.8, 0.225)) < 4 * np.asarray(g.tau_std))


def test_the_paper_round_trip_gives_the_same_decoupler_and_discrete_models(paper_fit,
                                                                           paper_model):
    """d12 = -g12/g11 within 1 % and c = -P0_21/P0_22 = -g21 g11/det G within 2.5 % from 3
    logs of 30 s (measured 0.5 %, 1.3 %: c follows g21, the smallest entry), and the ZOH
    discrete v loop within 0.05 % (4 logs of 60 s and the full design: the slow test)."""
    def d12(p):
        return -p.g12(1j * W_BAND) / p.g11(1j * W_BAND)

    def c(p):
        s = 1j * W_BAND
        det = p.g11(s) * p.g22(s) - p.g12(s) * p.g21(s)
        return -p.g21(s) * p.g11(s) / det
    a, b = paper_model.plant, paper_fit.plant_
    assert np.max(np.abs(d12(b) / d12(a) - 1)) < 0.01
    assert np.max(np.abs(c(b) / c(a) - 1)) < 0.025
    da, db = (c2d_zoh(tf_to_ss(p.g11), TS) for p in (a, b))  # the v loop p11 = g11
    ha = [(da.C @ np.linalg.matrix_power(da.A, k) @ da.B).item() for k in range(50)]
    hb = [(db.C @ np.linalg.matrix_power(db.A, k) @ db.B).item() for k in range(50)]
    assert np.max(np.abs(np.subtract(hb, ha))) < 5e-4 * np.max(np.abs(ha))


def test_the_starts_do_not_depend_on_the_base_model(paper_logs):
    """A base model far from the chair (time constants x 3, gains / 2) changes one of the
    starts only: the same fit."""
    far = parse_model(
        "[plant]\n"
        "g11 = { num = [0.7], den = [1.62, 3.075, 1.0] }\n"
        "g12 = { num = [0.06], den = [0.54, 1.65, 1.0] }\n"
        "g21 = { num = [0.05], den = [0.63, 1.65, 1.0] }\n"
        "g22 = { num = [0.9], den = [0.9, 2.1, 1.0] }\n", source="far.toml")
    exps = [read_experiment(p) for p in paper_logs]
    a = ChairIdentifier(base=far).fit(exps)
    b = ChairIdentifier(seed=7).fit(exps)
    for name in ("g11", "g12", "g21", "g22"):
        ea, eb = a.entries_[name], b.entries_[name]
        assert ea.gain == pytest.approx(eb.gain, rel=1e-5)
        assert np.allclose(ea.taus, eb.taus, rtol=1e-4)


def test_ignoring_the_period_mean_biases_the_fast_entries(paper_logs, paper_fit, paper_model,
                                                          monkeypatch):
    """Predicting v(t_k) instead of the mean over [t(k-1), t(k)]: g22 off by 5 % at 10 rad/s
    (measured 5.8 %; g11 5.0 %) where the right model is within 0.1 %."""
    exps = [read_experiment(p) for p in paper_logs]
    w = np.array([10.0j])
    right = paper_fit  # the paper's model is the default base
    monkeypatch.setattr(identify, "period_mean_filter", sample_filter)
    wrong = ChairIdentifier().fit(exps)
    g = paper_model.plant.g22(w)
    assert abs(right.plant_.g22(w) / g - 1)[0] < 0.003
    assert abs(wrong.plant_.g22(w) / g - 1)[0] > 0.04


def test_the_std_of_one_fit_is_far_below_the_spread_across_experiments(loaded, loaded_fit):
    g = loaded_fit.per_experiment_[0]["g11"]
    gains = [pe["g11"].gain for pe in loaded_fit.per_experiment_]
    assert np.ptp(gains) > 5 * g.gain_std  # a single fit's covariance: far too optimistic


# --------------------------------------------------------------------------- another chair

def test_another_chair_with_a_varying_load(loaded, loaded_fit, true_chair):
    """The targets: g11, g22 within 3 % over 0.1-10 rad/s, g12, g21 within 1.5 % of the
    diagonal's scale (against the mean of the experiments' chairs: the model of a chair whose
    load varies); validation fit >= 90 % on v and w (other experiments with the loads of two
    of them; on a chair whose load lies 6 % beyond theirs the fit on v is 89.5 %); the family
    holds every experiment's chair."""
    plants, logs = loaded
    ident = loaded_fit
    err = response_errors(ident.plant_, plants)
    assert err["g11"] < 0.03 and err["g22"] < 0.03, err
    assert err["g12"] < 0.015 and err["g21"] < 0.015, err
    fits = ident.fit_percent([read_experiment(p) for p in logs[4:]])["all"]
    assert fits["v"] >= 90.0 and fits["w"] >= 90.0, fits
    unc = ident.uncertainty_
    assert unc is not None and 0.0 < unc.gain < 0.2 and 0.0 < unc.time_constant < 0.3
    for p in plants:
        assert family_covers(ident.plant_, unc, p)
    s = ident.spread_
    assert s.gain >= s.gain_seen and s.time_constant >= s.time_constant_seen
    assert s.gain_seen > 0.02  # the load's spread is seen (+-5 %)
    # a much narrower family would not hold the experiments' chairs
    narrow = Uncertainty(0.25 * unc.gain, 0.25 * unc.time_constant)
    assert not all(family_covers(ident.plant_, narrow, p) for p in plants[:4])


def test_a_base_model_s_own_tracker_is_kept(loaded_fit, tmp_path):
    """A base model file that gives its own ``[tracker]`` (the user's chair) keeps it."""
    base_file = tmp_path / "base.toml"
    paper = (ROOT / "runtime" / "data" / "paper.toml").read_text()
    assert paper.count("ky = 3.0") == 1
    base_file.write_text(paper.replace("ky = 3.0", "ky = 4.5"))
    base = load_model(base_file)
    assert base.tracker.ky == 4.5
    old = loaded_fit.base
    loaded_fit.base = base
    try:
        text = loaded_fit.model_text(validation=None, out=str(tmp_path / "chair.toml"))
    finally:
        loaded_fit.base = old
    (tmp_path / "chair.toml").write_text(text)
    m = load_model(tmp_path / "chair.toml")
    assert "[tracker]" in text and m.tracker == base.tracker and m.defaults_used == ()


def test_the_model_file_is_a_valid_model_with_the_base_sections(loaded_fit, tmp_path):
    text = loaded_fit.model_text(validation=None, out=str(tmp_path / "chair.toml"))
    (tmp_path / "chair.toml").write_text(text)
    m = load_model(tmp_path / "chair.toml")
    base = load_model()
    assert m.geometry == base.geometry and m.limits == base.limits and m.ts == base.ts
    # no [tracker]: the default model's gains are the paper's, and a model file that gave
    # them would keep them in the design (used as given) instead of a tracker designed for
    # the chair (the physics chair identified so: square 4.0 / 5.4 cm on the family with the
    # paper's gains, train refused; 0.9 / 1.0 cm with the designed tracker, accepted)
    assert m.tracker == base.tracker and m.defaults_used == ("tracker",)
    assert "[tracker]" not in text
    from chairpilot.design.control.tracker import tracker_choice

    assert tracker_choice(m.defaults_used, requested=None,
                          model_source=m.source)["method"] == "to be optimised"
    assert m.uncertainty.gain == loaded_fit.uncertainty_.gain
    for name, e in loaded_fit.entries_.items():
        g = getattr(m.plant, name)
        assert g.dcgain() == pytest.approx(e.gain, rel=1e-12)
        assert np.allclose(np.sort(1 / np.abs(g.poles()))[::-1], e.taus, rtol=1e-9)
    assert "+-" in text and "sha256" in text  # standard deviations and provenance


# --------------------------------------------------------------------------- refusals

def _synthetic(plant: Plant, seeds=(0, 1), noise=0.003) -> list[identify.Experiment]:
    rng = np.random.default_rng(0)
    out = []
    for s in seeds:
        u = np.asarray(excitation_signal("prbs", duration=30.0, ts=TS, amplitude=(0.4, 0.4),
                                         seed=s).u)
        y = simulate(plant, u, TS) + noise * rng.standard_normal(u.shape)
        out.append(identify.Experiment(source=f"s{s}.csv", t=np.arange(len(u)) * TS, u=u, y=y,
                                       ts=TS))
    return out


def test_an_integrating_or_unstable_chair_is_refused(paper_model):
    """v = 0.3 * integral of u1 (a drive that takes acceleration commands): no stable model
    with these poles; one line naming the entry."""
    zero = TransferFunction.from_coeffs([0.0], [1.0])
    p = paper_model.plant
    exps = _synthetic(Plant(zero, p.g12, p.g21, p.g22))
    for e in exps:
        integ = 0.3 * TS * np.concatenate(([0.0], np.cumsum(e.u[:-1, 0])))
        e.y[:, 0] += integ
    with pytest.raises(IdentificationError, match="g11 comes out unstable or integrating"):
        ChairIdentifier().fit(exps)


def test_an_entry_that_is_zero_is_left_out_of_the_family(paper_model):
    zero = TransferFunction.from_coeffs([0.0], [1.0])
    p = paper_model.plant
    ident = ChairIdentifier().fit(_synthetic(Plant(p.g11, zero, p.g21, p.g22)))
    assert ident.spread_.excluded == ("g12",)
    assert abs(ident.entries_["g12"].gain) < 3 * ident.entries_["g12"].gain_std
    parse_model(ident.model_text(), source="zero.toml")  # still a valid model file


def test_experiments_that_disagree_beyond_a_model_files_family_are_refused(paper_model):
    p = paper_model.plant
    tiny = Plant(*(TransferFunction.from_coeffs(0.05 * g.num_array, g.den_array)
                   for g in (p.g11, p.g12, p.g21, p.g22)))
    exps = _synthetic(p, seeds=(0,)) + _synthetic(tiny, seeds=(1,))
    with pytest.raises(IdentificationError, match="experiments disagree by"):
        ChairIdentifier().fit(exps)


@pytest.mark.parametrize("order", [0, 7, 2.5, True])
def test_the_order_is_checked(order):
    with pytest.raises(IdentificationError, match="--order"):
        ChairIdentifier(order=order)


def test_other_orders(paper_model):
    """One pole per entry fits worse than the chair's two; three give a valid model file
    with three poles per entry."""
    exps = _synthetic(paper_model.plant, seeds=(0,))
    one, two, three = (ChairIdentifier(order=n).fit(exps) for n in (1, 2, 3))
    f1, f2 = (x.fit_percent(exps)["all"]["v"] for x in (one, two))
    assert f1 < f2 - 5.0, (f1, f2)
    m = parse_model(three.model_text(), source="three.toml")
    assert all(len(g.den) == 4 and len(g.num) == 1 for row in m.plant.entries for g in row)


def test_logs_of_different_periods_are_refused(paper_model):
    a = _synthetic(paper_model.plant, seeds=(0,))[0]
    b = identify.Experiment(source="b.csv", t=a.t * 0.5, u=a.u, y=a.y, ts=TS / 2)
    with pytest.raises(IdentificationError, match="different sampling periods"):
        ChairIdentifier().fit([a, b])


# --------------------------------------------------------------------------- slow

@pytest.mark.slow
def test_slow_paper_round_trip_through_the_design(paper_model, tmp_path):
    """4 logs of 60 s of (4.1) -> identify -> design: the decoupler d12 and precompensator c
    within 1 %, the discrete v and w loops' coefficients within 0.1 %, the same reduced order
    of P_D22 (measured: 0.3 %, 0.5 %, 0.013 %; the compensator's discretisation, a tie-break on
    measured decoupling, may differ)."""
    from chairpilot.design.derivation.export import build_design

    logs = experiments(tmp_path, paper_model, [paper_model.plant] * 4, duration=60.0, seed=0)
    ident = ChairIdentifier().fit([read_experiment(p) for p in logs])
    a = build_design(paper_model)
    b = build_design(parse_model(ident.model_text(), source="chair.toml"))

    def resp(doc, key):
        num, den = np.array(doc[key]["num"]), np.array(doc[key]["den"])
        return np.polyval(num, 1j * W_BAND) / np.polyval(den, 1j * W_BAND)
    for sec, key in (("decoupler", "d12"), ("precompensator", "c"), ("decoupled", "p22")):
        ra, rb = resp(a[sec], key), resp(b[sec], key)
        assert np.max(np.abs(rb / ra - 1)) < 0.01, (sec, key)
        assert len(a[sec][key]["den"]) == len(b[sec][key]["den"])
    for loop in ("v", "w"):
        for k in ("b", "a"):
            x, y = np.array(a["discrete"][loop][k]), np.array(b["discrete"][loop][k])
            assert np.max(np.abs(y - x)) <= 1e-3 * np.max(np.abs(x)), (loop, k)


@pytest.mark.slow
def test_slow_design_from_the_identified_chair_tracks_the_square_on_the_true_chair(
        true_chair, tmp_path):
    """4 x 60 s with the load varying +-5 % -> identify -> design -> train -> the 10 m square
    on the TRUE chair (its nominal model): max cross-track <= 2.5 cm with the designed PID pair
    and with the trained neural pair (measured: the design made from the true model itself
    gives PID 1.18 cm, NN 1.39 cm; before the omega loop's training counted the heading it
    loses -- the integrated error -- the NN missed it at 3.7 cm whichever model it came from).
    """
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.derivation.export import build_design
    from chairpilot.simulation.harness import simulate_run

    plants = load_plants(true_chair, 4, seed=0)
    logs = experiments(tmp_path / "logs", true_chair, plants, duration=60.0, seed=0)
    ident = ChairIdentifier().fit([read_experiment(p) for p in logs])
    err = response_errors(ident.plant_, plants)
    assert err["g11"] < 0.03 and err["g22"] < 0.03 and max(err["g12"], err["g21"]) < 0.015
    model = tmp_path / "chair.toml"
    model.write_text(ident.model_text())
    design = dump_artefact(tmp_path / "design.json", build_design(load_model(model)))
    doc, _ = train_design(design, seed=0)
    trained = dump_artefact(tmp_path / "design.json", doc)
    result = {}
    for controller in ("pid", "nn"):
        run = simulate_run(trained, "square", controller=controller,
                           chair=SimChair.from_model(true_chair))
        assert run.metrics["completed"], run.metrics
        result[controller] = run.metrics["max_cross_track_m"]
    print(f"square on the true chair, max cross-track: PID {100 * result['pid']:.2f} cm, "
          f"NN {100 * result['nn']:.2f} cm")
    assert result["pid"] <= 0.025 and result["nn"] <= 0.025, result
