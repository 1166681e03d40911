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
# # Odometry calibration on real recordings
#
# Two kinds of real data of a small differential-drive robot with motion-capture ground truth
# (the optiodom recordings, MIT-licensed, shipped in the project's `tests/data`):
#
# * `optiodom-umbmark/`: bidirectional-square (UMBmark) return positions, calibrated by least
#   squares and compared with the published UMBmark parameters;
# * `optiodom-logs/`: driving logs (wheel ticks and ground-truth poses), calibrated from
#   ordinary driving.
#
# When the data are not there the example says so and stops (exit status 0). `QUICK=1` uses
# two datasets of each kind.

# %%
import csv
import os
import sys
from pathlib import Path

from chairpilot import api
from chairpilot.runtime.model import Geometry

QUICK = bool(os.environ.get("QUICK"))
try:
    HERE = Path(__file__).resolve().parent
except NameError:  # run as a notebook from examples/
    HERE = Path.cwd()
DATA = Path(os.environ.get("CHAIRPILOT_DATA") or HERE.parent / "tests" / "data")
UMBMARK, LOGS = DATA / "optiodom-umbmark", DATA / "optiodom-logs"

if not (UMBMARK / "datasets.csv").is_file():
    print(f"skipped: the recordings are not present ({UMBMARK})")
    sys.exit(0)

# %% [markdown]
# ## Bidirectional squares
#
# Each dataset records the square side L and the nominal geometry its odometry used; the
# `_runs_odo.csv` files also hold where the odometry itself believed each run ended.

# %%
with open(UMBMARK / "datasets.csv", newline="") as f:
    datasets = list(csv.DictReader(f))
with open(UMBMARK / "reference_values.csv", newline="") as f:
    published = {r["id"]: r for r in csv.DictReader(f)
                 if r["method"] == "umbmark" and "data.xlsx" in r["source"]}
if QUICK:
    datasets = datasets[:2]

print(f"{'dataset':<14}{'b nominal':>11}{'b fitted':>11}{'+- std':>10}{'b published':>13}"
      f"{'diff [mm]':>11}")
worst = 0.0
for row in datasets:
    nominal = Geometry(float(row["dR0"]), float(row["dL0"]), float(row["b0"]))
    cal = api.calibrate_runs(UMBMARK / f"{row['id']}_runs_odo.csv", nominal=nominal,
                             side=float(row["L"]))
    b_pub = float(published[row["id"]]["b_final"])
    diff = 1e3 * (cal.wheelbase.value - b_pub)
    worst = max(worst, abs(diff))
    print(f"{row['id']:<14}{nominal.wheelbase:>11.4f}{cal.wheelbase.value:>11.5f}"
          f"{cal.wheelbase.std:>10.1e}{b_pub:>13.6f}{diff:>+11.2f}")
print(f"largest difference from the published wheelbase: {worst:.2f} mm")
assert worst < 1.0

# %% [markdown]
# ## Ordinary driving
#
# The same robot's driving logs: the geometry is fitted from wheel ticks and ground-truth poses
# in 10 s segments, each re-anchored at the ground truth at its start. With two or more logs
# the leave-one-log-out error compares the nominal and the calibrated geometry on data the fit
# did not see.

# %%
if (LOGS / "runs.csv").is_file():
    from chairpilot.design.calibration.driving import load_log_model

    dirs = sorted(p for p in (LOGS / "square").iterdir() if p.is_dir())[: 1 if QUICK else 4]
    for d in dirs:
        nominal = load_log_model(d / f"{d.name}.toml")
        logs = sorted(d.glob(f"{d.name}_run-*.csv"))[: 2 if QUICK else None]
        cal = api.calibrate_logs(logs, nominal=nominal)
        h = cal.held_out
        print(f"square/{d.name}: {len(logs)} logs, wheelbase {cal.wheelbase.value:.5f} m "
              f"(nominal {nominal.wheelbase:.5f}); held-out end error "
              f"{1e3 * h.nominal_rms_m:.1f} mm nominal -> {1e3 * h.calibrated_rms_m:.1f} mm")
else:
    print(f"skipped the driving logs: not present ({LOGS})")
