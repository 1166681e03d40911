"""The paper audit: printed numbers next to what the toolbox derives.

Every printed quantity of (4.2)-(4.5), the discrete coefficients and the Jacobian is compared
with the value the derivation gives from the nominal model (4.1) by the paper's own procedure
(so that like is compared with like), through meaningful scalars: gain constants, DC gains,
pole and zero locations, difference-equation coefficients. The printed numbers live here only
as the strings the paper prints; they are never returned as results.

Verdicts:

* ``agrees``: rel_diff <= 1e-3 (or exact);
* ``rounding``: |paper - derived| <= half a unit in the last printed digit (the printed value is
  the derived one, rounded);
* ``inconsistent``: otherwise; the row's ``note`` says why.

:func:`audit_row` is public so that other stages (calibration (3.7)) add their rows the same way.

Example
-------
>>> audit_row("x", "1.89", 1.8903)["verdict"]
'agrees'
>>> audit_row("x", "0.86", 0.8694)["verdict"]
'inconsistent'
"""

from __future__ import annotations

import numpy as np

from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import Plant, load_model, nominal_plant

from chairpilot.design.derivation import rational as ra
from chairpilot.design.derivation.decoupling import decouple
from chairpilot.design.derivation.discretise import DiscreteTF, discretise

__all__ = ["AGREE_RTOL", "printed_resolution", "verdict", "audit_row", "is_paper_plant",
           "paper_audit", "format_table"]

AGREE_RTOL = 1e-3


def printed_resolution(printed: str) -> float:
    """Half a unit in the last printed digit of a decimal string ('0.0893' -> 5e-5)."""
    text = printed.strip().lstrip("+-")
    if "e" in text.lower():
        mant, exp = text.lower().split("e")
        return printed_resolution(mant) * 10.0 ** int(exp)
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** (-decimals)


def verdict(printed: str, paper: float, derived: float) -> tuple[float, str]:
    """(rel_diff, verdict) of a printed number against the derived one."""
    diff = abs(paper - derived)
    rel = diff / abs(derived) if derived != 0 else diff
    if rel <= AGREE_RTOL:
        return rel, "agrees"
    if diff <= printed_resolution(printed) * (1 + 1e-9):
        return rel, "rounding"
    return rel, "inconsistent"


def audit_row(quantity: str, printed: str, derived: float, *, paper: float | None = None,
              note: str = "", why_inconsistent: str = "") -> dict:
    """One audit row. ``paper`` defaults to float(printed); ``why_inconsistent`` becomes the
    note when the verdict is ``inconsistent``."""
    value = float(printed) if paper is None else float(paper)
    rel, v = verdict(printed, value, float(derived))
    if v == "inconsistent" and why_inconsistent:
        note = why_inconsistent + (f"; {note}" if note else "")
    return {"quantity": quantity, "paper": value, "printed": printed, "derived": float(derived),
            "rel_diff": float(rel), "verdict": v, "note": note}


def is_paper_plant(plant: Plant, *, rtol: float = 1e-9) -> bool:
    """True when ``plant`` is the paper's nominal model (4.1) (the audit applies to it only)."""
    ref = nominal_plant(load_model())
    for a, b in zip((plant.g11, plant.g12, plant.g21, plant.g22),
                    (ref.g11, ref.g12, ref.g21, ref.g22)):
        if len(a.num) != len(b.num) or len(a.den) != len(b.den):
            return False
        if not (np.allclose(a.num, b.num, rtol=rtol, atol=0)
                and np.allclose(a.den, b.den, rtol=rtol, atol=0)):
            return False
    return True


def _real_sorted(roots) -> list[float]:
    return sorted(float(np.real(r)) for r in roots)


def _lead(g: TransferFunction) -> float:
    return float(g.num[0] / g.den[0])


def paper_audit(plant: Plant, *, p22_reduced: TransferFunction, discrete_v: DiscreteTF,
                discrete_w: DiscreteTF, ts: float) -> list[dict]:
    """The audit rows for the paper's model (drive level).

    ``p22_reduced``, ``discrete_v`` and ``discrete_w`` are the exported results (reduced with
    the DC gain kept, ZOH); everything else is re-derived here from ``plant``.
    """
    dec = decouple(plant, source="paper.toml")
    rows: list[dict] = []
    # (4.2) d12 = -0.0893 (0.8s+1)(0.225s+1) / ((0.4s+1)(0.15s+1))
    rows.append(audit_row("d12 (4.2): gain -g12(0)/g11(0)", "-0.0893", dec.d12.dcgain()))
    for k, (printed, z) in enumerate(zip(("0.8", "0.225"),
                                         sorted(-1.0 / np.real(dec.d12.zeros()))[::-1])):
        rows.append(audit_row(f"d12 (4.2): zero time constant {k + 1} [s]", printed, z))
    for k, (printed, p) in enumerate(zip(("0.4", "0.15"),
                                         sorted(-1.0 / np.real(dec.d12.poles()))[::-1])):
        rows.append(audit_row(f"d12 (4.2): pole time constant {k + 1} [s]", printed, p))
    # (4.3) P0_11 = 280/((5+4s)(40+9s)), P0_21 = 10/((20+7s)(5+s))
    rows.append(audit_row("P0_11 (4.3): DC gain 280/200", "1.4", dec.p0_11.dcgain(),
                          paper=280 / 200))
    for printed, val, r in zip(("-1.25", "-4.444"), (-5 / 4, -40 / 9),
                               _real_sorted(dec.p0_11.poles())[::-1]):
        rows.append(audit_row(f"P0_11 (4.3): pole {printed}", printed, r, paper=val))
    rows.append(audit_row("P0_21 (4.3): DC gain 10/100", "0.1", dec.p0_21.dcgain(),
                          paper=10 / 100))
    for printed, val, r in zip(("-2.857", "-5"), (-20 / 7, -5.0),
                               _real_sorted(dec.p0_21.poles())[::-1]):
        rows.append(audit_row(f"P0_21 (4.3): pole {printed}", printed, r, paper=val))
    # (4.3) P0_22 printed "12332(s+2.89)/((20+7s)(5+s)(2+s))": the paper's procedure cancels
    # the nearly coinciding pole-zero pairs of det G0/g11 except those at the poles of P0_21
    # (which cancel in c = -P0_21/P0_22 anyway), keeping the leading coefficient
    p22 = dec.p0_22
    p21_poles = dec.p0_21.poles()
    pairs = [p for p in ra.near_pairs(p22, rtol=0.02)
             if np.min(np.abs(p21_poles - p.pole)) > 1e-6 * abs(p.pole)]
    zeros = [z for z in p22.zeros()
             if all(abs(z - p.zero) > 1e-9 * abs(z) for p in pairs)]
    poles = [q for q in p22.poles()
             if all(abs(q - p.pole) > 1e-9 * abs(q) for p in pairs)]
    k_paper_form = 7.0 * _lead(p22)  # k (s + z) / ((20 + 7s)(5 + s)(2 + s)) = (k/7) (s+z)/...
    rows.append(audit_row(
        "P0_22 (4.3): gain constant k of k(s+z)/((20+7s)(5+s)(2+s))", "12332", k_paper_form,
        why_inconsistent=f"printed 12332 is 100x the derived {k_paper_form:.2f}: a lost "
        "decimal point (123.32 reproduces the DC gain of det G0/g11 and c (4.4))"))
    z_rem = float(np.real(zeros[0])) if len(zeros) == 1 else float("nan")
    rows.append(audit_row("P0_22 (4.3): remaining zero", "-2.89", z_rem))
    for printed, val in (("-2.857", -20 / 7), ("-5", -5.0), ("-2", -2.0)):
        nearest = min(poles, key=lambda q: abs(q - val))
        rows.append(audit_row(f"P0_22 (4.3): pole {printed}", printed, float(np.real(nearest)),
                              paper=val))
    dc_printed = 12332 * 2.89 / (20 * 5 * 2)
    rows.append(audit_row(
        "P0_22 (4.3): DC gain as printed vs det G0(0)/g11(0)", "178.2", p22.dcgain(),
        paper=dc_printed,
        why_inconsistent=f"the printed form has DC gain {dc_printed:.1f}, det G0/g11 has "
        f"{p22.dcgain():.4f} (with 123.32: {123.32 * 2.89 / 200:.4f}, the cancellation's 0.5 %)"))
    # (4.4) c = -8.11 (2+s)/(100s+289) = -P0_21 / P0_22 with the (4.3) form
    c_gain = 1000.0 / k_paper_form  # -10/k (s+2)/(s+z) = -(1000/k)(s+2)/(100 s + 100 z)
    rows.append(audit_row("c (4.4): gain 8.11 = 1000/k", "8.11", c_gain))
    rows.append(audit_row("c (4.4): pole -2.89 (zero of P0_22)", "-2.89", z_rem))
    two = min(poles, key=lambda q: abs(q + 2.0))
    rows.append(audit_row("c (4.4): zero -2 (pole of P0_22)", "-2", float(np.real(two)),
                          paper=-2.0))
    rows.append(audit_row(
        "c (4.4): DC gain -8.11*2/289 vs exact -g21(0)/P0_22(0)", "-0.05612", dec.c.dcgain(),
        paper=-8.11 * 2 / 289,
        why_inconsistent="the paper's cancellations drop each pair's DC factor z/p; the "
        "exported c keeps the exact DC gain (a small reduction error, not a typo)"))
    # (4.5) P_D = diag(280/((5+4s)(40+9s)), 123.32/((5+s)(2+s)))
    rows.append(audit_row("P_D11 (4.5): DC gain", "1.4", dec.p11.dcgain(), paper=1.4))
    rows.append(audit_row(
        "P_D22 (4.5): gain constant 123.32 of 123.32/((5+s)(2+s))", "123.32", _lead(p22),
        why_inconsistent=f"cancelling (s+2.89) against (20+7s) = 7(s+2.857) drops the 1/7: "
        f"the consistent gain is {_lead(p22):.3f} ({123.32 / _lead(p22):.2f}x smaller)"))
    rows.append(audit_row(
        "P_D22 (4.5): DC gain 123.32/10 vs det G0(0)/g11(0)", "12.332", p22.dcgain(),
        why_inconsistent=f"{12.332 / p22.dcgain():.2f}x the exact DC gain; exported reduced "
        f"p22 = {_lead(p22_reduced):.3f}/((s+2)(s+5)) keeps DC {p22_reduced.dcgain():.4f}"))
    for printed in ("-5", "-2"):
        val = float(printed)
        nearest = min(p22_reduced.poles(), key=lambda q: abs(q - val))
        rows.append(audit_row(f"P_D22 (4.5): pole {printed}", printed, float(np.real(nearest))))
    # discrete v(t) = 0.0015 u(t) + 0.0014 u(t-1) + 1.89 v(t-1) - 0.89 v(t-2)
    # (the paper's u(t) is u(k-1) of the ZOH form: b1, b2; v(t-1) coefficient is -a1)
    dv, dw = discrete_v, discrete_w
    rows.append(audit_row("discrete v: b1 (coefficient of u(t))", "0.0015", dv.b[1]))
    rows.append(audit_row("discrete v: b2 (coefficient of u(t-1))", "0.0014", dv.b[2]))
    rows.append(audit_row("discrete v: -a1 (coefficient of v(t-1))", "1.89", -dv.a[1]))
    rows.append(audit_row("discrete v: -a2 (coefficient of v(t-2))", "-0.89", -dv.a[2]))
    printed_pd22 = discretise(TransferFunction.from_coeffs([123.32], [1.0, 7.0, 10.0]), ts)
    follows = (f"ZOH of the printed P_D22 = 123.32/((5+s)(2+s)) gives "
               f"{printed_pd22.b[1]:.4f}, {printed_pd22.b[2]:.4f}: the printed coefficient "
               "follows (4.5)'s 7x gain error, not (4.1)")
    rows.append(audit_row("discrete w: b1 (coefficient of u(t))", "0.023", dw.b[1],
                          why_inconsistent=follows))
    rows.append(audit_row("discrete w: b2 (coefficient of u(t-1))", "0.022", dw.b[2],
                          why_inconsistent=follows))
    rows.append(audit_row("discrete w: -a1 (coefficient of w(t-1))", "1.87", -dw.a[1]))
    rows.append(audit_row(
        "discrete w: -a2 (coefficient of w(t-2))", "-0.86", -dw.a[2],
        why_inconsistent=f"a2 = exp(-(2+5) ts) = {abs(dw.a[2]):.4f} rounds to 0.87; the "
        "printed 0.86 is truncated"))
    rows.append(audit_row("Jacobian dv/du_v = b1 of discrete v", "0.0015", dv.b[1]))
    rows.append(audit_row("Jacobian dw/du_w = b1 of discrete w", "0.023", dw.b[1],
                          why_inconsistent=follows))
    return rows


def format_table(rows: list[dict]) -> str:
    """The audit as an aligned plain-text table (one line per row, notes after the verdict)."""
    head = ("quantity", "paper", "derived", "rel_diff", "verdict")
    body = [(r["quantity"], r.get("printed", f"{r['paper']:.6g}"), f"{r['derived']:.6g}",
             f"{r['rel_diff']:.2e}", r["verdict"]) for r in rows]
    widths = [max(len(x[i]) for x in [head, *body]) for i in range(len(head))]
    lines = ["  ".join(h.ljust(wd) for h, wd in zip(head, widths)),
             "  ".join("-" * wd for wd in widths)]
    for r, cells in zip(rows, body):
        line = "  ".join(c.ljust(wd) for c, wd in zip(cells, widths))
        if r["verdict"] == "inconsistent" and r.get("note"):
            line += "  " + r["note"]
        lines.append(line.rstrip())
    return "\n".join(lines)
