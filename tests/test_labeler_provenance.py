"""A saved model says which labelers answered its queries: ``labeler_names``, wrappers and their parameters included."""

import json
import pathlib
import zipfile

import pytest
from conftest import SMALL_ICOPRO, cartpole_zero_proxy

from sb3_icopro import PVP, ICoPro, OracleLabeler
from sb3_icopro.experts import CartPoleExpert
from sb3_icopro.labelers import BiasedLabeler, LateLabeler, SkippingLabeler

RELEASE = pathlib.Path(__file__).parent / "data" / "release_0_1"
PVP_SETTINGS = {key: value for key, value in SMALL_ICOPRO.items() if key != "finetune_max_epochs"}
SETTINGS = {ICoPro: {**SMALL_ICOPRO, "finetune_max_epochs": 5}, PVP: PVP_SETTINGS}


def late_biased_expert(delay: int) -> LateLabeler:
    expert = OracleLabeler(CartPoleExpert(), corrections_per_segment=1)
    return LateLabeler(BiasedLabeler(expert, preferred_action=0, unsure_prob=0.5, seed=3), delay=delay)


@pytest.mark.parametrize("cls", [ICoPro, PVP])
def test_the_labelers_names_with_their_parameters_survive_save_and_load(cls, tmp_path):
    first = late_biased_expert(delay=2)
    model = cls("MlpPolicy", cartpole_zero_proxy(), labeler=first, seed=0, **SETTINGS[cls])
    assert model.labeler_names == []
    model.learn(400)
    expected = (
        "LateLabeler(delay=2, BiasedLabeler(preferred_action=0, unsure_prob=0.5, seed=3, OracleLabeler(CartPoleExpert)))"
    )
    assert first.name == expected
    assert model.labeler_names == [expected]  # asked twice, recorded once
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as archive:  # readable without loading the model, for an audit
        assert json.loads(archive.read("data"))["labeler_names"] == [expected]

    # A run whose labeler changes keeps both, in the order first asked.
    second = SkippingLabeler(late_biased_expert(delay=1), skip_prob=0.25, seed=0)
    loaded = cls.load(path, env=cartpole_zero_proxy(), labeler=second)
    assert loaded.labeler_names == [expected]
    loaded.learn(400, reset_num_timesteps=False)
    assert loaded.labeler_names == [expected, second.name]
    assert "skip_prob=0.25" in second.name and "delay=1" in second.name
    loaded.save(path)
    assert cls.load(path).labeler_names == [expected, second.name]


def test_a_model_with_labels_given_up_front_and_no_queries_names_no_labeler(tmp_path):
    model = ICoPro("MlpPolicy", cartpole_zero_proxy(), seed=0, **{**SMALL_ICOPRO, "queries_per_iteration": 0})
    model.learn(200)
    model.save(tmp_path / "model.zip")
    assert ICoPro.load(tmp_path / "model.zip").labeler_names == []


def test_a_model_saved_before_labeler_names_existed_loads_with_none():
    with zipfile.ZipFile(RELEASE / "icopro.zip") as archive:
        assert "labeler_names" not in json.loads(archive.read("data"))
    assert ICoPro.load(RELEASE / "icopro.zip").labeler_names == []
