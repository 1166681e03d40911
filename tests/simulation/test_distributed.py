"""The Monte Carlo on Dask (chairpilot.simulation.distributed): seeded per plant, so the same metrics bit for
bit in-process and on a 2-worker LocalCluster, for any chunk size; a partial run is never
reported as complete."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import paper_design_document, with_stand_in_controllers
from chairpilot.simulation import distributed as sd
from chairpilot.simulation.distributed import (DistributedError, MonteCarloSpec, SchedulerSpec,
                                    montecarlo_document, open_client, parse_scheduler,
                                    plant_parameters, plants_table, run_montecarlo)

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    """The paper's verified design (stored, tests/conftest.py) with stand-in controllers (no
    design stage, no training: fast)."""
    from chairpilot.runtime.artefact import dump_artefact

    doc = with_stand_in_controllers(paper_design_document(), seed=0)
    return dump_artefact(tmp_path_factory.mktemp("mc") / "design.json", doc)


@pytest.fixture(scope="module")
def square(design):
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)


@pytest.fixture(scope="module")
def door(design):
    from chairpilot.runtime.trajectory import door_trajectory

    return door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)


@pytest.fixture(scope="module")
def short_path(design):
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(side=2.0, speed=0.4, corner_radius=0.5, limits=design.limits,
                             wheelbase=design.geometry.wheelbase)


@pytest.fixture(scope="module")
def tiny_path(design):
    """A 1 m square: the quickest closed loop, for the plumbing tests."""
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(side=1.0, speed=0.3, corner_radius=0.3, limits=design.limits,
                             wheelbase=design.geometry.wheelbase)


@pytest.fixture(scope="module")
def inproc():
    """The in-process scheduler (``local``), shared by the tests that run several times."""
    with open_client(SchedulerSpec("local")) as client:
        yield client


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of 2 worker processes, shared by the tests of this module."""
    with open_client(SchedulerSpec("processes"), workers=2) as client:
        yield client


def _bits(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    return a.view(np.int64) if a.dtype == np.float64 else a


def assert_same_metrics(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].shape == b[k].shape, k
        bad = np.flatnonzero(_bits(a[k]) != _bits(b[k]))
        assert bad.size == 0, f"{k}: {bad.size} plants differ, first plant {bad[0]}"


# --------------------------------------------------------------------------- per-plant seeding

def test_plant_i_comes_from_seed_and_i_whatever_the_chunk():
    spec = MonteCarloSpec(n_plants=50, seed=7, n_corners=10)
    whole = plant_parameters(12, spec, 0, 50)
    parts = np.concatenate([plant_parameters(12, spec, a, b)
                            for a, b in sd.chunk_ranges(50, 7)])
    assert np.array_equal(whole, parts)
    assert np.array_equal(plant_parameters(12, spec, 23, 24)[0], whole[23])
    # corners first, then uniform samples of the box
    assert np.all(np.abs(whole[:10]) == 1.0)
    assert np.all(np.abs(whole[10:]) < 1.0)
    other = plant_parameters(12, MonteCarloSpec(n_plants=50, seed=8, n_corners=10), 0, 50)
    assert not np.array_equal(whole[10:], other[10:])
    assert len({tuple(r) for r in whole}) == 50


def test_the_default_corner_count_is_a_fifth_of_the_plants():
    assert MonteCarloSpec(n_plants=1000).corners == 200
    assert MonteCarloSpec(n_plants=3, n_corners=0).corners == 0


def test_chunk_ranges_cover_every_plant_once():
    r = sd.chunk_ranges(10, 4)
    assert r == [(0, 4), (4, 8), (8, 10)]
    assert sd.chunk_ranges(3, 100) == [(0, 3)]


# --------------------------------------------------------------------------- chunks

@pytest.mark.parametrize("controller", ["nn", pytest.param("pid", marks=pytest.mark.slow)])
def test_metrics_do_not_depend_on_the_chunk_size(design, tiny_path, inproc, controller):
    runs = [run_montecarlo(design, tiny_path, MonteCarloSpec(n_plants=7, seed=2, n_corners=3,
                                                             controller=controller, chunk=k),
                           client=inproc)
            for k in (1, 3, 7)]
    for r in runs[1:]:
        assert_same_metrics(runs[0].metrics, r.metrics)


def test_a_chunk_equals_the_batch_engine_on_the_same_plants(design, tiny_path):
    """The chunk is the one batched engine on the plants of (seed, i): nothing of its own."""
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import design_family

    spec = MonteCarloSpec(n_plants=8, seed=4, controller="pid")
    fam = design_family(design)
    plants = [fam.plant_at(x) for x in plant_parameters(fam.n_params, spec, 3, 8)]
    want = simulate_batch(design, plants, tiny_path, controller="pid", record_every=2)
    got = sd.run_chunk(design, tiny_path, spec, 3, 8)
    assert_same_metrics({k: np.asarray(v) for k, v in want.metrics.items()}, got.metrics)


# --------------------------------------------------------------------------- partial runs

def test_a_stop_request_gives_a_partial_run_never_complete(design, tiny_path):
    seen = []
    res = run_montecarlo(design, tiny_path,
                         MonteCarloSpec(n_plants=30, seed=0, controller="pid", chunk=3),
                         progress=lambda done, total: seen.append(done),
                         stop=lambda: len(seen) >= 2)
    assert not res.complete
    assert res.stopped == "stop requested"
    assert 2 * 3 <= res.n_done < 30
    assert res.chunks["done"] * 3 == res.n_done
    assert res.chunks["done"] + res.chunks["failed"] + res.chunks["cancelled"] == 10
    assert sum(b - a for a, b in res.missing) == 30 - res.n_done
    doc = montecarlo_document(res, setup={})
    assert doc["complete"] is False
    assert doc["counts"]["plants_done"] == res.n_done
    assert doc["counts"]["plants_missing"] == 30 - res.n_done
    assert sum(doc["distributions"]["max_cross_track_m"]["counts"]) == res.n_done
    json.dumps(doc, allow_nan=False)
    # the plants that ran are the ones a complete run gives
    full = run_montecarlo(design, tiny_path,
                          MonteCarloSpec(n_plants=30, seed=0, controller="pid", chunk=30))
    d = res.done
    assert np.array_equal(_bits(full.metrics["max_cross_track_m"][d]),
                          _bits(res.metrics["max_cross_track_m"][d]))
    assert np.isnan(res.metrics["max_cross_track_m"][~d]).all()


def test_ctrl_c_while_waiting_gives_a_partial_run(design, tiny_path):
    def progress(done, total):
        raise KeyboardInterrupt

    res = run_montecarlo(design, tiny_path,
                         MonteCarloSpec(n_plants=20, seed=0, controller="pid", chunk=2),
                         progress=progress)
    assert not res.complete and res.stopped == "interrupted"
    assert 0 < res.n_done < 20


def test_a_failed_chunk_or_a_lost_worker_is_counted_and_the_run_is_partial(design, tiny_path,
                                                                         monkeypatch):
    from distributed.scheduler import KilledWorker

    real = sd.run_chunk

    def flaky(design, traj, spec, start, stop):
        if start == 4:
            raise KilledWorker("chunk-4", SimpleNamespace(address="tcp://127.0.0.1:1"), 3)
        if start == 8:
            raise MemoryError("out of memory on the worker")
        return real(design, traj, spec, start, stop)

    monkeypatch.setattr(sd, "run_chunk", flaky)
    res = run_montecarlo(design, tiny_path,
                         MonteCarloSpec(n_plants=12, seed=0, controller="pid", chunk=4))
    assert not res.complete
    assert res.chunks == {"total": 3, "done": 1, "failed": 2, "cancelled": 0}
    assert res.missing == [[4, 8], [8, 12]]
    assert res.n_done == 4
    assert "2 chunk(s) failed" in res.stopped
    assert any("KilledWorker" in e for e in res.errors)
    assert any("MemoryError" in e for e in res.errors)
    doc = montecarlo_document(res, setup={})
    assert doc["complete"] is False and doc["counts"]["chunks"]["failed"] == 2


# --------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("text", ["", "threads", "udp://host:1", "tcp://host", "tcp://h:99999",
                                  "processes2"])
def test_a_bad_scheduler_is_refused_naming_it(text):
    with pytest.raises(DistributedError, match="--scheduler"):
        parse_scheduler(text)


def test_scheduler_names_and_addresses():
    assert parse_scheduler("local") == SchedulerSpec("local")
    assert parse_scheduler("processes").label == "processes"
    assert parse_scheduler("tcp://10.0.0.2:8786") == SchedulerSpec("address",
                                                                   "tcp://10.0.0.2:8786")


@pytest.mark.parametrize("kwargs, option", [
    ({"n_plants": 0}, "--plants"), ({"n_plants": 10, "chunk": 0}, "--chunk"),
    ({"n_plants": 10, "n_corners": 11}, "--corners"), ({"n_plants": 10, "seed": -1}, "--seed"),
    ({"n_plants": 10, "controller": "lqr"}, "--controller"),
    ({"n_plants": 2.5}, "--plants")])
def test_a_bad_spec_is_refused_naming_the_option(kwargs, option):
    with pytest.raises(DistributedError, match=option):
        MonteCarloSpec(**kwargs)


def test_nothing_in_the_runtime_or_the_engine_imports_dask():
    import subprocess
    import sys

    code = ("import sys, chairpilot.runtime.loop, chairpilot.runtime.drive, chairpilot.simulation.batch, chairpilot.simulation.distributed;"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout.strip()
    assert out == "[]"


# --------------------------------------------------------------------------- schedulers agree
# (last in the module: the cluster's worker processes live until the module's teardown)

#: plants of the in-process / cluster comparison: the default suite's (two chunks of 20) and
#: the slow tests' (two chunks of 100)
PLANTS, PLANTS_SLOW = 40, 200


def _same_in_process_and_on_the_cluster(design, traj, cluster, controller: str,
                                        n: int = PLANTS) -> None:
    local = run_montecarlo(design, traj, MonteCarloSpec(n_plants=n, seed=5,
                                                        controller=controller, chunk=n))
    spread = run_montecarlo(design, traj, MonteCarloSpec(n_plants=n, seed=5,
                                                         controller=controller, chunk=n // 2),
                            client=cluster, scheduler="processes")
    assert local.complete and spread.complete
    assert local.n_workers == 1 and spread.n_workers == 2
    assert spread.chunks == {"total": 2, "done": 2, "failed": 0, "cancelled": 0}
    assert_same_metrics(local.metrics, spread.metrics)
    assert plants_table(local) == plants_table(spread)
    assert np.isfinite(local.metrics["max_cross_track_m"]).all()
    assert local.metrics["max_cross_track_m"].std() > 0  # n different plants


def test_plants_give_the_same_metrics_in_process_and_on_a_2_worker_local_cluster(
        design, door, cluster):
    """PID, the door task: one chunk in-process against two chunks on two worker processes;
    every metric of every plant equal bit for bit (40 plants; 200 under -m slow)."""
    _same_in_process_and_on_the_cluster(design, door, cluster, "pid")


def test_plants_with_the_adapting_network_agree_on_a_short_path(design, short_path, cluster):
    """The same with the neural controller learning online (its state is per chair)."""
    _same_in_process_and_on_the_cluster(design, short_path, cluster, "nn")


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_200_plants_agree_on_the_door_and_a_short_path(design, door, short_path, cluster,
                                                       controller):
    """The default suite's comparisons at 200 plants (two chunks of 100)."""
    traj = door if controller == "pid" else short_path
    _same_in_process_and_on_the_cluster(design, traj, cluster, controller, n=PLANTS_SLOW)


@pytest.mark.slow
@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_200_plants_agree_on_the_10_m_square(design, square, cluster, controller):
    _same_in_process_and_on_the_cluster(design, square, cluster, controller, n=PLANTS_SLOW)
