"""simulation/drive_loop.py: the closed drive loop (runtime drive step + sampled chair)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.drive import drive_coeffs, drive_init, drive_step
from chairpilot.simulation.drive_loop import (DriveLoop, drive_loop_init, drive_loop_step,
                                   simulate_drive)
from chairpilot.simulation.family import design_family
from chairpilot.simulation.plant import SampledPlant, plant_init, plant_output, plant_step

#: a design exported by ``chairpilot design`` and trained by ``chairpilot train --seed 0``
TRAINED = Path(__file__).resolve().parents[1] / "data" / "drive" / "trained_design.json"


@pytest.fixture(scope="module")
def design():
    return load_design(TRAINED)


@pytest.fixture(scope="module")
def plants(design):
    return [design.plant] + list(design_family(design).samples(3, seed=2))


def _targets(design, n: int = 250) -> np.ndarray:
    """A v step, then an omega step, then both reversed (saturates the chair's inputs)."""
    tg = np.zeros((n, 2))
    tg[5:, 0] = 0.9 * design.limits.v_max
    tg[60:, 1] = 0.8 * design.limits.w_max
    tg[150:] = [-0.9 * design.limits.v_max, -0.8 * design.limits.w_max]
    return tg


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_step_is_the_drive_step_then_the_plant_step(design, controller):
    """Bit for bit the hand composition measure -> drive_step -> plant_step, learning on."""
    c = drive_coeffs(design, controller)
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    loop = DriveLoop(c, sp)
    ls = drive_loop_init(loop)
    st, x = drive_init(c), plant_init(sp)
    for tg in _targets(design, 120):
        y = plant_output(sp, x)
        np.testing.assert_array_equal(ls.measured, y)
        u, st = drive_step(c, st, tg, y)
        _, x = plant_step(sp, x, u)
        u_loop, ls = drive_loop_step(loop, ls, tg)
        np.testing.assert_array_equal(u_loop, u)
        np.testing.assert_array_equal(ls.plant, x)
        np.testing.assert_array_equal(ls.drive.u, st.u)
    if controller == "nn":  # the online learning ran inside the loop
        np.testing.assert_array_equal(ls.drive.hidden[0], st.hidden[0])
        assert not np.array_equal(st.hidden[0], c.hidden[0])


def test_a_stack_of_plants_equals_single_runs(design, plants):
    c = drive_coeffs(design, "nn")
    stack = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    tg = _targets(design)
    batch = simulate_drive(DriveLoop(c, stack), tg)
    assert batch.measured.shape == batch.command.shape == (len(tg), len(plants), 2)
    assert batch.state.batch_shape == (len(plants),)
    for i, p in enumerate(plants):
        sp = SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
        single = simulate_drive(DriveLoop(c, sp), tg)
        assert single.measured.shape == (len(tg), 2)
        # the drive step is bit-identical; the stacked plant's matmul may differ in the ulp
        np.testing.assert_allclose(batch.measured[:, i], single.measured, rtol=1e-12,
                                   atol=1e-15)
        np.testing.assert_allclose(batch.command[:, i], single.command, rtol=1e-12,
                                   atol=1e-15)
    # the run saturated the chair's inputs (the comparison covers the limits)
    assert np.any(np.abs(batch.command) == design.limits.u_max[0])
    # and the plants differ (the stack is not N copies of one chair)
    assert np.ptp(batch.measured[-1, :, 0]) > 1e-4


def test_per_chair_targets_and_an_unstacked_batch(design):
    """(n, B, 2) targets drive B chairs of one plant model independently."""
    c = drive_coeffs(design, "pid")
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    tg = np.stack([_targets(design, 100), -_targets(design, 100)], axis=1)
    run = simulate_drive(DriveLoop(c, sp), tg)
    assert run.measured.shape == (100, 2, 2)
    for b in range(2):
        single = simulate_drive(DriveLoop(c, sp), tg[:, b])
        np.testing.assert_array_equal(run.command[:, b], single.command)
    # the network and saturations are odd: mirrored targets give mirrored runs
    np.testing.assert_allclose(run.measured[:, 1], -run.measured[:, 0], atol=1e-12)


def test_period_mean_measurement(design):
    c = drive_coeffs(design, "pid")
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    loop = DriveLoop(c, sp, period_mean=True)
    ls = drive_loop_init(loop)
    for tg in _targets(design, 80):
        prev = ls
        _, ls = drive_loop_step(loop, ls, tg)
        np.testing.assert_array_equal(ls.output, plant_output(sp, ls.plant))
        np.testing.assert_array_equal(ls.measured, 0.5 * (prev.output + ls.output))
    # the drive loops saw the period mean, not the sample: a different run
    sampled = simulate_drive(DriveLoop(c, sp), _targets(design, 80))
    assert not np.allclose(sampled.state.output, ls.output)


def test_learning_can_be_frozen(design):
    c = drive_coeffs(design, "nn")
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    run = simulate_drive(DriveLoop(c, sp), _targets(design, 100), learn=False)
    np.testing.assert_array_equal(run.state.drive.hidden[0], c.hidden[0])


def test_a_run_continues_from_a_given_state(design):
    c = drive_coeffs(design, "nn")
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    loop = DriveLoop(c, sp)
    tg = _targets(design, 160)
    whole = simulate_drive(loop, tg)
    first = simulate_drive(loop, tg[:70])
    rest = simulate_drive(loop, tg[70:], state=first.state)
    np.testing.assert_array_equal(np.concatenate([first.command, rest.command]), whole.command)


def test_bad_shapes_are_refused(design, plants):
    c = drive_coeffs(design, "pid")
    stack = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    loop = DriveLoop(c, stack)
    with pytest.raises(ValueError, match="batch shape"):
        drive_loop_init(loop, (len(plants) + 1,))
    with pytest.raises(ValueError, match="batch shape"):
        simulate_drive(loop, np.zeros((10, len(plants) + 1, 2)))
    with pytest.raises(ValueError, match="do not fit"):
        simulate_drive(loop, np.zeros((10, len(plants) + 1, 2)), state=drive_loop_init(loop))
    with pytest.raises(ValueError, match="targets must be"):
        simulate_drive(loop, np.zeros((10, 3)))
