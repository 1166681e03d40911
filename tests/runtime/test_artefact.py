"""S8: a valid design loads; 200 seeded mutations of it are all refused, naming file and key.

And the schema: existing artefacts give back their document; every section is a typed record;
a key that is not declared is refused (closed sections) or kept (free-form details); the
documented keys are the schema's keys."""

import copy
import json
import random
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chairpilot.cli import main
from chairpilot.runtime.artefact import (VERDICTS, AuditRow, PidGains, PidLoopDesign, artefact_schema,
                              artefact_schema_markdown, canonical_json, content_hash,
                              load_artefact, load_design, seal, validate)
from chairpilot.runtime.errors import ArtefactError

N_MUTATIONS = 200


@pytest.fixture(scope="module")
def valid(tmp_path_factory):
    from chairpilot.design.derivation.export import export_design
    from chairpilot.runtime.model import load_model

    path = tmp_path_factory.mktemp("art") / "design.json"
    export_design(load_model(), path, n_corners=4, n_samples=2)
    return path, json.loads(path.read_text())


def _numeric_leaves(doc, path=()):
    if isinstance(doc, dict):
        for k, v in doc.items():
            if k != "sha256":
                yield from _numeric_leaves(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _numeric_leaves(v, path + (i,))
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        yield path


def _set(doc, path, value):
    d = doc
    for k in path[:-1]:
        d = d[k]
    d[path[-1]] = value


def _get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


# (path, replacement, expected key in the message), each resealed (a well-formed but wrong file)
RESEALED = [
    (("schema_version",), 2, "schema_version"),
    (("schema_version",), "1", "schema_version"),
    (("kind",), "chairpilot.weights", "kind"),
    (("kind",), "something", "kind"),
    (("ts",), 0.0, "ts"),
    (("ts",), 5.0, "ts"),
    (("ts",), "0.02", "ts"),
    (("jacobian", "v"), 0.0, "jacobian.v"),
    (("jacobian", "w"), 1e9, "jacobian.w"),
    (("discrete", "v", "a"), [2.0, -1.9, 0.9], "discrete.v.a[0]"),
    (("discrete", "w", "a"), [1.0, -2.5, 1.5], "discrete.w.a"),
    (("discrete", "v", "b"), [[0.0, 0.0015, 0.0014]], "discrete.v.b"),
    (("discrete", "w", "b"), [0.0, 0.0, 0.0], "discrete.w.b"),
    (("compensator", "method"), "euler", "compensator.method"),
    (("compensator", "A"), [[0.5, 0.0]], "compensator.A"),
    (("compensator", "B"), [[1.0], [1.0], [1.0]], "compensator.B"),
    (("compensator", "C"), [[1.0, 0.0, 0.0]], "compensator.C"),
    (("compensator", "D"), [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], "compensator.D"),
    (("compensator", "A"), [[1.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]], "compensator.A"),
    (("decoupler", "d12", "num"), ["x"], "decoupler.d12.num"),
    (("decoupler", "d12", "num"), [1.0, 2.0, 3.0, 4.0], "decoupler.d12"),
    (("precompensator", "c", "den"), [0.0], "precompensator.c"),
    (("decoupled", "p22", "num"), [], "decoupled.p22"),
    (("decoupled", "p11"), [1.0], "decoupled.p11"),
    (("plant", "g21", "den"), "1, 2", "plant.g21.den"),
    (("geometry", "wheelbase"), -0.55, "geometry.wheelbase"),
    (("geometry", "counter_bits"), 24, "geometry.counter_bits"),
    (("tracker", "ky"), 0.0, "tracker.ky"),
    (("limits", "v_max"), True, "limits.v_max"),
    (("limits", "u_max"), [1.5], "limits.u_max"),
    (("verification", "passed"), False, "verification.passed"),
    (("audit",), {"rows": []}, "audit"),
    (("audit", 0, "verdict"), "maybe", "audit[0].verdict"),
    (("provenance",), "me", "provenance"),
]
REQUIRED = [("ts",), ("plant",), ("plant", "g12"), ("decoupler",), ("decoupler", "d12"),
            ("precompensator", "c"), ("decoupled", "p11"), ("decoupled", "p22"),
            ("discrete", "v"), ("discrete", "w", "a"), ("jacobian", "w"), ("compensator", "A"),
            ("compensator", "method"), ("geometry", "d_left"), ("tracker", "kx"),
            ("limits", "a_max"), ("verification", "passed"), ("audit",), ("provenance",),
            ("schema_version",), ("kind",), ("sha256",)]


def _keyname(path):
    out = ""
    for k in path:
        out += f"[{k}]" if isinstance(k, int) else (f".{k}" if out else k)
    return out


def _mutations(doc, text, seed=0):
    """Yield (label, file text, expected key) for N_MUTATIONS seeded mutations."""
    rng = random.Random(seed)
    leaves = list(_numeric_leaves(doc))
    kinds = ["number_old_hash", "nan_text", "resealed", "removed", "truncated", "tampered"]
    for i in range(N_MUTATIONS):
        kind = kinds[i % len(kinds)]
        d = copy.deepcopy(doc)
        if kind == "number_old_hash":
            p = rng.choice(leaves)
            old = _get(d, p)
            _set(d, p, old * (1 + rng.choice([-1, 1]) * rng.uniform(1e-6, 0.5)) + 1e-9)
            # a changed schema_version is refused as such, before the hash is looked at
            yield kind, json.dumps(d), "schema_version" if p == ("schema_version",) else "sha256"
        elif kind == "nan_text":
            p = rng.choice(leaves)
            _set(d, p, "@@X@@")
            token = rng.choice(["NaN", "Infinity", "-Infinity", "1e999"])
            yield kind, json.dumps(d).replace('"@@X@@"', token), _keyname(p)
        elif kind == "resealed":
            p, v, key = RESEALED[rng.randrange(len(RESEALED))]
            try:
                _set(d, p, v)
            except (KeyError, IndexError, TypeError):
                pytest.fail(f"mutation path {p} does not exist")
            yield kind, json.dumps(seal(d)), key
        elif kind == "removed":
            p = REQUIRED[rng.randrange(len(REQUIRED))]
            parent = _get(d, p[:-1])
            del parent[p[-1]]
            body = d if p == ("sha256",) else seal(d)
            yield kind, json.dumps(body), _keyname(p)
        elif kind == "truncated":
            cut = rng.randrange(1, len(text) - 2)
            yield kind, text[:cut], "invalid JSON"
        else:  # tampered: a value changed, the old hash kept (kinds of values other than numbers)
            target = rng.choice([("compensator", "method"), ("provenance", "model_source"),
                                 ("audit", 0, "verdict"), ("discrete", "method")])
            _set(d, target, rng.choice(["tustin", "zoh", "agrees", "x"]) + " ")
            yield kind, json.dumps(d), "sha256"


def test_valid_design_loads(valid):
    path, doc = valid
    d = load_design(path)
    assert d.sha256 == doc["sha256"] and d.jacobian_v > 0


def test_every_mutation_is_refused_naming_file_and_key(valid, tmp_path):
    path, doc = valid
    text = path.read_text()
    counts = {}
    for i, (kind, body, key) in enumerate(_mutations(doc, text)):
        f = tmp_path / f"m{i:03d}.json"
        f.write_text(body)
        with pytest.raises(ArtefactError) as exc:
            load_design(f)
        msg = str(exc.value)
        assert msg.startswith(f"{f}: "), (kind, msg)
        assert key in msg, (kind, key, msg)
        assert "\n" not in msg
        counts[kind] = counts.get(kind, 0) + 1
    assert sum(counts.values()) == N_MUTATIONS and len(counts) == 6


def test_check_command_exit_status(valid, tmp_path, capsys):
    path, doc = valid
    assert main(["check", str(path)]) == 0
    assert "valid" in capsys.readouterr().out
    bad = copy.deepcopy(doc)
    bad["jacobian"]["v"] *= 2  # tampered, old hash
    f = tmp_path / "tampered.json"
    f.write_text(json.dumps(bad))
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "tampered.json: sha256: does not match" in err


# --------------------------------------------------------------------------- the schema

ROOT = Path(__file__).resolve().parents[2]
#: artefacts written by earlier versions of the toolbox: they must keep loading, unchanged
EXISTING = [ROOT / "reports" / "reference" / "design.json",
            ROOT / "tests" / "data" / "drive" / "trained_design.json",
            ROOT / "tests" / "data" / "sim" / "design_minimal.json",
            ROOT / "reports" / "reference" / "calibration.json"]
SCHEMA_BEGIN = "<!-- schema chairpilot.design: generated, do not edit -->"
SCHEMA_END = "<!-- end of schema -->"


@pytest.mark.parametrize("path", EXISTING, ids=[p.parent.name + "/" + p.name for p in EXISTING])
def test_existing_artefacts_load_and_give_back_the_same_document(path):
    doc = json.loads(path.read_text())
    record = load_artefact(path)
    again = record.to_dict()
    assert again == doc
    # the same JSON, byte for byte in canonical form (floats stay floats, ints ints)
    assert canonical_json(again) == canonical_json(doc)
    assert again["sha256"] == doc["sha256"] == record.sha256
    assert validate(again, source="again").to_dict() == doc


def test_each_section_record_round_trips(valid):
    _, doc = valid
    d = validate(doc, source="d.json")
    for name in ("provenance", "plant", "uncertainty", "decoupler", "precompensator",
                 "decoupled", "discrete", "jacobian", "compensator", "feedforward", "geometry",
                 "tracker", "limits", "verification"):
        record = getattr(d, name)
        assert type(record).from_dict(doc[name], key=name).to_dict() == doc[name], name
    assert [row.to_dict() for row in d.audit] == doc["audit"]
    assert isinstance(d.audit[0], AuditRow) and d.audit[0].verdict in VERDICTS


def test_typed_fields_replace_the_raw_document(valid):
    path, doc = valid
    d = load_design(path)
    assert not hasattr(d, "raw")
    assert d.provenance.model_source == doc["provenance"]["model_source"]
    assert d.uncertainty.gain == doc["uncertainty"]["gain"]
    assert d.decoupled.p22_exact.num == tuple(doc["decoupled"]["p22_exact"]["num"])
    assert d.decoupled.reduction.error.hinf_rel == doc["decoupled"]["reduction"]["error"][
        "hinf_rel"]
    assert d.verification.family.n_corners_checked == doc["verification"]["family"][
        "n_corners_checked"]
    assert d.compensator.candidates[0].method == doc["compensator"]["candidates"][0]["method"]
    # the free-form details of an open section are kept as read, and read-only
    assert d.verification.extras["reference_pi"]["v"]["kp"] == doc["verification"][
        "reference_pi"]["v"]["kp"]
    with pytest.raises(TypeError):
        d.verification.extras["reference_pi"]["v"]["kp"] = 0.0
    # the feed-forward is the pair of gains the drive step uses
    assert tuple(d.feedforward) == (doc["feedforward"]["v"], doc["feedforward"]["w"])
    assert np.asarray(d.feedforward).shape == (2,)


def test_trained_sections_are_typed():
    d = load_design(EXISTING[1])
    assert isinstance(d.pid.designs["root_locus"].v, PidLoopDesign)
    assert d.pid.designs["robust_cvxpy"].w.gains == PidGains(
        d.pid.designs["robust_cvxpy"].w.kp, d.pid.designs["robust_cvxpy"].w.ki,
        d.pid.designs["robust_cvxpy"].w.kd)
    ev = d.evaluation
    assert ev.n_plants == ev.plants.nominal + ev.plants.corners + ev.plants.samples
    assert {r.controller for r in ev.table} == set(ev.stability)
    assert all(s.stable_all for s in ev.stability.values())
    assert set(ev.nn_vs_best_pid) <= {r.test for r in ev.table}
    assert d.provenance.training["converged"] is True


def test_a_changed_design_is_sealed_again(valid):
    path, doc = valid
    d = load_design(path)
    moved = replace(d, geometry=replace(d.geometry, wheelbase=0.5))
    out = moved.to_dict()
    assert out["geometry"]["wheelbase"] == 0.5 and out["sha256"] == content_hash(out)
    assert out["sha256"] != doc["sha256"]
    assert validate(out).geometry.wheelbase == 0.5
    unsealed = replace(d, sha256=None).to_dict()
    assert "sha256" not in unsealed and seal(unsealed) == d.to_dict()


def _resealed_with(doc, path, value):
    d = copy.deepcopy(doc)
    _set(d, path, value)
    return seal(d)


@pytest.mark.parametrize("path, value, key", [
    (("geometry", "tick_per_rev"), 4096, "geometry.tick_per_rev: unknown key"),
    (("colour",), "red", "colour: unknown key"),
    (("plant", "g11", "gain"), 1.0, "plant.g11.gain: unknown key"),
    (("jacobian", "units"), "m/s", "jacobian.units: unknown key"),
    (("audit", 0, "comment"), "x", "audit[0].comment: unknown key"),
    (("uncertainty", "gain"), 2.0, "uncertainty.gain"),
    (("uncertainty", "lower"), {"g11": {"num": [1.0], "den": [1.0, 1.0]}}, "uncertainty.lower.g12"),
    (("feedforward", "v"), "fast", "feedforward.v"),
    (("verification", "checks", 0, "passed"), "yes", "verification.checks[0].passed"),
    (("compensator", "candidates", 0, "n_states"), 1.5, "compensator.candidates[0].n_states"),
])
def test_a_wrong_key_is_refused_naming_it(valid, path, value, key):
    _, doc = valid
    with pytest.raises(ArtefactError, match=re.escape(key)):
        validate(_resealed_with(doc, path, value), source="x.json")


def test_one_explicit_bound_alone_is_refused(valid):
    _, doc = valid
    plant = doc["plant"]
    with pytest.raises(ArtefactError, match=r"uncertainty\.upper: missing"):
        validate(_resealed_with(doc, ("uncertainty", "lower"), plant), source="x.json")
    both = copy.deepcopy(doc)
    both["uncertainty"].update(lower=plant, upper=plant)
    assert validate(seal(both)).uncertainty.lower == validate(seal(both)).plant


def test_free_form_details_of_an_open_section_are_kept(valid):
    _, doc = valid
    sealed = _resealed_with(doc, ("decoupled", "note"), {"why": ["kept", 1]})
    d = validate(sealed)
    assert d.decoupled.extras["note"]["why"] == ("kept", 1)
    assert d.to_dict() == sealed


def test_documented_keys_are_exactly_the_schema_keys():
    text = (ROOT / "docs" / "architecture.md").read_text(encoding="utf-8")
    assert text.count(SCHEMA_BEGIN) == 1 and text.count(SCHEMA_END) == 1
    table = text.split(SCHEMA_BEGIN)[1].split(SCHEMA_END)[0].strip()
    documented = [re.match(r"\| `([^`]+)` \|", line).group(1) for line in table.splitlines()[2:]]
    schema = [row.key for row in artefact_schema()]
    assert documented == schema
    assert len(set(schema)) == len(schema)
    assert table == artefact_schema_markdown(), "regenerate the table in docs/architecture.md"
    for key in ("schema_version", "sha256", "provenance", "ts", "decoupler.d12",
                "precompensator.c", "decoupled.p11", "decoupled.p22", "discrete.v.b",
                "discrete.w.a", "jacobian.v", "jacobian.w", "geometry", "tracker", "limits",
                "nn.v.hidden", "nn.w.output", "nn.learning_rate", "pid.v.kp", "pid.w.kd"):
        assert key in schema, key  # the public keys


def _schema_patterns() -> list[re.Pattern]:
    """Each schema key as a pattern of the key paths of a document that it covers."""
    out = []
    for row in artefact_schema():
        pat = re.escape(row.key).replace(r"\[\]", r"\[\d+\]")
        pat = re.sub(r"<[a-z_]+>", r"[^.\\[\\]]+", pat)
        if row.type.startswith("any JSON"):
            pat += r"([.\[].*)?"  # free-form: everything below
        elif row.type.startswith("{num, den}"):
            pat += r"(\.num|\.den)?"
        elif row.type.startswith("object of ") and "objects" not in row.type:
            pat += r"(\.[^.]+)?"  # an object of numbers: its entries
        out.append(re.compile(pat + "$"))
    return out


def _key_paths(doc, path=""):
    if isinstance(doc, dict):
        for k, v in doc.items():
            p = f"{path}.{k}" if path else k
            yield p
            yield from _key_paths(v, p)
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _key_paths(v, f"{path}[{i}]")


@pytest.mark.parametrize("which", ["exported", "trained"])
def test_every_key_the_writers_emit_is_documented(valid, which):
    doc = valid[1] if which == "exported" else json.loads(EXISTING[1].read_text())
    patterns = _schema_patterns()
    undocumented = [p for p in _key_paths(doc) if not any(pt.match(p) for pt in patterns)]
    assert undocumented == []
