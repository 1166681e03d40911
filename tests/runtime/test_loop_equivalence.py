"""The loop's step gives the same numbers, bit for bit, as the recorded runs.

Full runs of the simulated chair on the square -- fault-free with either controller, and with
faults that set off the supervisor's rules (S2 stale data, S3 a counter jump, S5 overruns,
S10 a stuck wheel and a reversed encoder, S17 an output pinned at its limit, a tracker target
against the path, frozen and swapped counters) -- are digested record by record: every field
of every :class:`chairpilot.runtime.loop.StepRecord` (each command sent, each logged value,
the state, mode and flags), floats by their exact bits, and the run's events (its stop
reasons, the final state). The digests of the recorded runs are stored in
``tests/data/sim/loop_record_digests.json``, one per block of :data:`BLOCK` periods, so a
change of the step's numbers fails here and names the first block that differs.

The bits depend on the numeric environment (numpy's and the C library's transcendental
functions), which the stored file names; in another environment the comparison is skipped.
Record anew (only after a change that is meant to change the numbers) with
``python tests/runtime/test_loop_equivalence.py --record``.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.simulation.harness import simulate_run

DATA = Path(__file__).resolve().parents[1] / "data"
DESIGN = DATA / "sim" / "design_minimal.json"
STORED = DATA / "sim" / "loop_record_digests.json"
#: periods per digest
BLOCK = 250

#: name -> (controller, faults): every run follows the square
RUNS = {
    "pid": ("pid", ()),
    "nn": ("nn", ()),
    "stuck_wheel": ("pid", ("stuck_wheel@6",)),
    "reversed_encoder": ("nn", ("reversed_encoder@6",)),
    "encoder_jump": ("nn", ("encoder_jump@5",)),
    "encoder_dropout": ("nn", ("encoder_dropout@7",)),
    "overrun_pinned": ("pid", ("overrun@4", "output_pinned@9")),
    "target_reverse": ("pid", ("target_reverse@6",)),
    "encoder_freeze": ("nn", ("encoder_freeze@6",)),
    "swapped_encoders": ("pid", ("swapped_encoders@5",)),
}


def environment() -> dict:
    """What the recorded bits depend on besides the code."""
    return {"numpy": np.__version__, "python": platform.python_version(),
            "machine": platform.machine(), "libc": "-".join(platform.libc_ver())}


def _token(x) -> str:
    """A field's exact value as text (a float by its bits, a str-valued enum by its value)."""
    if isinstance(x, (bool, np.bool_)):
        return "T" if x else "F"
    if isinstance(x, str):
        return "s" + str(x)
    if isinstance(x, (int, np.integer)):
        return "i" + str(int(x))
    return float(x).hex()


def digests(controller: str, faults: tuple[str, ...]) -> dict:
    """One run's digests: per :data:`BLOCK` records, and of its events."""
    run = simulate_run(load_design(DESIGN), "square", controller=controller, faults=list(faults))
    records = run.result.records
    blocks = []
    for k in range(0, len(records), BLOCK):
        h = hashlib.sha256()
        for rec in records[k:k + BLOCK]:
            h.update(("|".join(_token(x) for x in rec) + "\n").encode())
        blocks.append(h.hexdigest()[:16])
    ev = run.result.events
    events = (ev.completed, ev.fault_detected_s, ev.stop_completed_s, ev.final_state,
              ev.final_mode, ev.reasons, ev.phase, ev.warnings)
    return {"steps": len(records), "final_state": ev.final_state, "reasons": list(ev.reasons),
            "blocks": blocks, "events": hashlib.sha256(repr(events).encode()).hexdigest()[:16]}


def _stored() -> dict:
    doc = json.loads(STORED.read_text())
    if doc["environment"] != environment():
        pytest.skip(f"the digests were recorded with {doc['environment']}, not here "
                    f"({environment()})")
    return doc["runs"]


@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_full_run_gives_the_recorded_numbers_bit_for_bit(name):
    want = _stored()[name]
    got = digests(*RUNS[name])
    assert (got["final_state"], got["reasons"]) == (want["final_state"], want["reasons"])
    assert got["steps"] == want["steps"], "the run's length changed"
    for k, (a, b) in enumerate(zip(got["blocks"], want["blocks"])):
        assert a == b, f"periods {k * BLOCK}-{(k + 1) * BLOCK - 1} differ from the recorded run"
    assert got["events"] == want["events"], "the run's events (reasons, final state) changed"


def _record() -> None:
    doc = {"environment": environment(),
           "runs": {name: digests(*spec) for name, spec in sorted(RUNS.items())}}
    STORED.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {STORED}")


if __name__ == "__main__":
    if sys.argv[1:] != ["--record"]:
        raise SystemExit("usage: python tests/runtime/test_loop_equivalence.py --record")
    _record()
