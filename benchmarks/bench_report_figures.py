"""The design report's figures: the CPU of writing them, cropped without and with savefig's
first draw.

The report's figures of the model section (coupling, steps) and the drive section (responses,
envelope) are drawn from the stored trained design (tests/data/designs/trained.json), and with
``--bode`` the identification section's Bode plots from a quick identification study. Each is
written by :func:`chairpilot.design.report.figures.save_figure` in two ways: cropped to the box
:func:`chairpilot.design.report.figures.tight_bbox` finds ("box": no draw before the one that
writes) and with ``savefig(bbox_inches="tight")`` ("tight": one draw more).

``--way both`` (default) alternates the two ways (machine load affects both alike) and prints
this thread's CPU of each per figure, the ratio, and whether both wrote the same bytes.
``--way box``, ``tight`` or ``none`` draws each figure once that way (``none``: only the data
is prepared), for counting instructions on a loaded machine::

    valgrind --tool=callgrind .venv/bin/python benchmarks/bench_report_figures.py --way box

(the figures' instructions: those of a way less those of ``none``). Asserts nothing.

    .venv/bin/python benchmarks/bench_report_figures.py [--repeats 3] [--bode] [--way both]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import chairpilot.design.report.figures as rf
from chairpilot.design.report import experiments as ex
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model

ROOT = Path(__file__).resolve().parents[1]
TRAINED = ROOT / "tests" / "data" / "designs" / "trained.json"
FAST = rf.tight_bbox
WAYS = {"box": FAST, "tight": lambda fig, dpi: None}


def figure_makers(out: Path, *, bode: bool) -> dict:
    """name -> a function drawing and writing that figure into a directory."""
    design, model = load_design(TRAINED), load_model()
    a = ex.decoupling_analysis(design)
    de = ex.drive_experiment(design, model, quick=True)
    makers = {
        "coupling": lambda d: rf.coupling_figure(a.freq, a.coupling, d),
        "steps": lambda d: rf.step_figure(a.t, a.steps, d),
        "drive_steps": lambda d: rf.drive_response_figure(de.t, de.target, de.nominal, d),
        "envelope": lambda d: rf.envelope_figure(de.t, de.target, de.envelope, d,
                                                 n_plants=de.n_plants),
    }
    if bode:
        from chairpilot.design.report import identification as idn

        study = idn.identification_study(model, out / "study", quick=True)
        makers["bode_magnitude"] = lambda d: idn._bode_figure(study.ident, d, phase=False)
        makers["bode_phase"] = lambda d: idn._bode_figure(study.ident, d, phase=True)
    return makers


def written(make, way: str, d: Path) -> tuple[float, bytes]:
    """This thread's CPU [s] of drawing and writing one figure ``way``, and its PNG."""
    rf.tight_bbox = WAYS[way]
    try:
        t0 = time.thread_time()
        f = make(d)
        cpu = time.thread_time() - t0
    finally:
        rf.tight_bbox = FAST
    return cpu, (d / f.png).read_bytes()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--bode", action="store_true")
    ap.add_argument("--way", choices=("both", "box", "tight", "none"), default="both")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        makers = figure_makers(out, bode=args.bode)
        rf.report_pyplot()
        if args.way != "both":
            for name, make in makers.items() if args.way != "none" else ():
                written(make, args.way, out / name)
            return
        cpu: dict = {(name, w): [] for name in makers for w in WAYS}
        same = dict.fromkeys(makers, True)
        for rep in range(args.repeats):
            for name, make in makers.items():
                pngs = set()
                for w in (list(WAYS) if rep % 2 == 0 else list(WAYS)[::-1]):
                    c, png = written(make, w, out / f"{w}_{rep}_{name}")
                    cpu[(name, w)].append(c)
                    pngs.add(png)
                same[name] = same[name] and len(pngs) == 1
    print(f"thread CPU per figure [s], the best of {args.repeats} (drawing, writing the data "
          "and the PNG):")
    print(f"{'figure':16s} {'box':>8s} {'tight':>8s} {'ratio':>6s}  same bytes")
    tot = dict.fromkeys(WAYS, 0.0)
    for name in makers:
        best = {w: min(cpu[(name, w)]) for w in WAYS}
        for w in WAYS:
            tot[w] += best[w]
        print(f"{name:16s} {best['box']:8.3f} {best['tight']:8.3f} "
              f"{best['box'] / best['tight']:6.2f}  {same[name]}")
    print(f"{'all':16s} {tot['box']:8.3f} {tot['tight']:8.3f} {tot['box'] / tot['tight']:6.2f}")


if __name__ == "__main__":
    main()
