"""design/control/training.py: the episode and online trainers, their configuration records, and
the NeuralTrainer that builds either from the keywords of one call."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from chairpilot.design.control.training import (TRAINERS, EpisodeConfig, EpisodeTrainer,
                                                NeuralTrainer, OnlineConfig, OnlineTrainer)
from chairpilot.design.errors import TrainingError


@pytest.fixture(scope="module")
def design(paper_design):
    """The paper's design at 16 corners and 8 samples (stored: tests/conftest.py)."""
    return paper_design


def test_the_configurations_are_frozen_validated_records():
    cfg = EpisodeConfig(seed=np.int64(2), input_gain=[1, 2, 3], integral_weight=[0, 1])
    assert cfg.seed == 2 and type(cfg.seed) is int
    assert cfg.input_gain == (1.0, 2.0, 3.0) and cfg.integral_weight == (0.0, 1.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.seed = 3
    for make, kw in ((EpisodeConfig, dict(ms_max=1.0)), (EpisodeConfig, dict(n_restarts=-1)),
                     (EpisodeConfig, dict(ms_headroom=0.5)), (OnlineConfig, dict(gradient="adam")),
                     (OnlineConfig, dict(patience=0)), (OnlineConfig, dict(batch=0)),
                     (OnlineConfig, dict(learning_rate=1.5)), (EpisodeConfig, dict(init_std=0))):
        with pytest.raises(TrainingError):
            make(**kw)
    with pytest.raises(TrainingError, match="ms_headroom"):
        dataclasses.replace(cfg, ms_headroom=0.7)  # a copy is validated too
    # each record holds its own method's settings only
    names = {f.name for f in dataclasses.fields(EpisodeConfig)}
    assert "gradient" not in names and "epoch_s" not in names and "ms_max" in names
    assert "ms_max" not in {f.name for f in dataclasses.fields(OnlineConfig)}


def test_neural_trainer_builds_the_trainer_its_method_names():
    tr = NeuralTrainer(seed=4, method="online", gradient="paper", decay=1.0, ms_max=1.6)
    assert isinstance(tr.trainer, OnlineTrainer) and tr.method == "online"
    assert tr.config == OnlineConfig(seed=4, gradient="paper", decay=1.0)
    assert tr.gradient == "paper" and tr.seed == 4 and tr.decay == 1.0
    assert tr.other.config.ms_max == 1.6  # validated and kept, though the online method runs
    default = NeuralTrainer(seed=1)
    assert isinstance(default.trainer, EpisodeTrainer)
    assert default.config == EpisodeConfig(seed=1) and default.ms_max == EpisodeConfig().ms_max
    assert set(TRAINERS) == {"episode", "online"}
    with pytest.raises(TypeError, match="n_epochs"):
        NeuralTrainer(n_epochs=3)
    with pytest.raises(TrainingError, match="adam"):
        NeuralTrainer(method="adam")
    with pytest.raises(TrainingError):  # the other method's keyword is validated as well
        NeuralTrainer(method="episode", gradient="adam")
    with pytest.raises(TrainingError, match="before fit"):
        EpisodeTrainer().to_artefact()
    with pytest.raises(AttributeError):
        default.weights_


def test_the_facade_trains_exactly_as_the_trainer_it_builds(design):
    kw = dict(seed=0, epoch_s=4.0, max_epochs=2, tol=0.05, patience=1, batch=2,
              progress=False)
    facade = NeuralTrainer(method="online", **kw).fit(design)
    direct = OnlineTrainer(OnlineConfig(**kw)).fit(design)
    for k in ("v", "w"):
        for i in range(2):
            np.testing.assert_array_equal(facade.weights_[k][i], direct.weights_[k][i])
    assert facade.to_artefact() == direct.to_artefact()
    assert facade.to_artefact()["training_method"] == "online"
    a, b = facade.provenance(), direct.provenance()
    for p in (a, b):
        p.pop("time_s"), p.pop("cpu_s")
    assert a == b and a["method"] == "online" and a["gradient"] == "closed_loop"
    assert facade.costs_ == direct.costs_ and len(facade.history_) == facade.epochs_
