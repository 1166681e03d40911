# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The paper's design and its audit
#
# Derive the drive-level design of the paper's chair from its model (4.1): the triangular
# decoupler d12 = -g12/g11, the lower-triangular P0 = G0 D, the precompensator
# c = -P0_21/P0_22 and the decoupled loops P_D = P0 V; sample them; verify the design over the
# plant family; and compare every number with what the paper prints (the audit). Then look at
# the loops with python-control.
#
# Run as a script (`python examples/paper_design.py`) or as a notebook (jupytext). Figures go
# to `$EXAMPLES_OUT` (default: a temporary directory); `QUICK=1` skips them.

# %%
import os
import tempfile
import warnings
from collections import Counter
from pathlib import Path

import control
import numpy as np

from chairpilot import api
from chairpilot.design.derivation.audit import format_table

warnings.filterwarnings("ignore", message="stability_margins", category=UserWarning)
QUICK = bool(os.environ.get("QUICK"))
OUT = Path(os.environ.get("EXAMPLES_OUT") or tempfile.mkdtemp(prefix="chairpilot-"))

# %% [markdown]
# ## Derive and verify

# %%
design = api.derive_design()  # the paper's chair; api.derive_design("my_chair.toml") for yours
print(f"ts = {design.ts} s, compensator discretised by {design.compensator.method}, "
      f"verified: {design.verification.passed}")
print(f"d12 = {design.d12}")
print(f"c   = {design.c}")
print(f"p22 = {design.p22} (reduced; DC gain exact)")
print(f"discrete v loop: b = {design.discrete_v.b}, a = {design.discrete_v.a}")
print(f"discrete w loop: b = {design.discrete_w.b}, a = {design.discrete_w.a}")

# %% [markdown]
# ## The paper audit
#
# Each quantity derived from (4.1) beside the value the paper prints: `agrees`, `rounding`
# (within the printed digits) or `inconsistent` (with the reason).

# %%
print(format_table([row.to_dict() for row in design.audit]))
verdicts = Counter(row.verdict for row in design.audit)
print({k: verdicts[k] for k in ("agrees", "rounding", "inconsistent")})
assert verdicts["inconsistent"] > 0  # the lost decimal point of (4.3) and what follows from it

# %% [markdown]
# ## The loops with python-control
#
# Every block of the design is a python-control object. With the design stage's reference PI
# pair (present in every design) the margins are three lines from the artefact.

# %%
for loop in ("v", "w"):
    L = api.to_control(design, f"L_{loop}", controller="reference_pi")
    gm, pm, wcg, wcp = control.margin(L)
    print(f"{loop} loop: gain margin {20 * np.log10(gm):.1f} dB at {wcg:.2f} rad/s, "
          f"phase margin {pm:.1f} deg at {wcp:.2f} rad/s")

# %% [markdown]
# The decoupling, measured: the off-diagonal of G0 K against the diagonal.

# %%
w = np.geomspace(0.05, 0.5 * np.pi / design.ts, 200)
GK = api.to_control(design, "G0") * api.to_control(design, "K_s")
resp = np.stack([np.asarray(GK(1j * x), dtype=complex) for x in w])
coupling = np.abs(resp[:, 1, 0]) / np.abs(resp[:, 1, 1])
print(f"largest coupling |(G0 K)_21| / |(G0 K)_22| up to Nyquist/2: {coupling.max():.2e}")

# %%
if not QUICK:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    control.bode_plot([api.to_control(design, "P_v"), api.to_control(design, "P_w")],
                      omega=w, dB=True)
    plt.savefig(OUT / "paper_design_bode.png", dpi=100)
    print(f"wrote {OUT / 'paper_design_bode.png'}")
