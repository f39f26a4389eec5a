"""Files saved by the previous release load: models of every algorithm and the label store their run wrote.

tests/data/release_0_1/ was written by tests/data/record_release_fixtures.py at sb3-icopro 0.1.0, before issue 27
reshaped the core. Loading may not compare training bit for bit (that differs between processors); it compares what
was saved: parameters through the networks' outputs on fixed observations (a forward pass, to 1e-5), and labels.
"""

import pathlib
import shutil
import sys

import numpy as np
import pytest
import torch as th

from sb3_icopro import PVP, PVPTD3, RLIF, DQfD, ICoPro, ICoProSAC, OracleLabeler
from sb3_icopro.experts import CartPoleExpert, PendulumExpert
from sb3_icopro.labelers import LabelStore, load_labels

RELEASE = pathlib.Path(__file__).parent / "data" / "release_0_1"
sys.path.insert(0, str(RELEASE.parent))
from record_release_fixtures import CARTPOLE_OBS, DISCRETE, cartpole, outputs, pendulum  # noqa: E402

EXPECTED = np.load(RELEASE / "expected.npz")
ALGORITHMS = {"icopro": ICoPro, "pvp": PVP, "rlif": RLIF, "dqfd": DQfD, "icopro_sac": ICoProSAC, "pvp_td3": PVPTD3}


@pytest.mark.parametrize("name", sorted(ALGORITHMS))
def test_a_model_of_the_previous_release_loads_predicts_the_same_and_trains_on(name):
    cls = ALGORITHMS[name]
    continuous = cls in (ICoProSAC, PVPTD3)
    labeler = OracleLabeler(PendulumExpert() if continuous else CartPoleExpert(), corrections_per_segment=1)
    model = cls.load(RELEASE / f"{name}.zip", env=pendulum() if continuous else cartpole(), labeler=labeler)
    np.testing.assert_allclose(outputs(model), EXPECTED[f"{name}_outputs"], atol=1e-5, rtol=1e-5)
    n = int(EXPECTED[f"{name}_n_labels"])
    assert len(model.labeled_buffer) == n > 0
    assert model.labeled_buffer.n_corrections == int(EXPECTED[f"{name}_n_corrections"])
    np.testing.assert_array_equal(model.labeled_buffer.actions[:n], EXPECTED[f"{name}_label_actions"])
    assert model.num_timesteps == 400 and model.iteration == 2
    model.learn(200, reset_num_timesteps=False)
    assert model.iteration == 3 and len(model.labeled_buffer) > n


def test_the_label_store_of_the_previous_release_opens_and_its_labels_load(tmp_path):
    path = tmp_path / "labels.sqlite"
    shutil.copyfile(RELEASE / "labels.sqlite", path)
    with LabelStore(path) as store:
        assert len(store) == int(EXPECTED["store_n_labels"]) == int(EXPECTED["icopro_n_labels"])
        assert store.n_answers() == int(EXPECTED["store_n_answers"])
        fresh = ICoPro("MlpPolicy", cartpole(), labeler=OracleLabeler(CartPoleExpert()), seed=0, **DISCRETE)
        assert load_labels(store, fresh, run_id="icopro-release-0.1") == len(store)
    n = len(fresh.labeled_buffer)
    np.testing.assert_array_equal(fresh.labeled_buffer.actions[:n], EXPECTED["icopro_label_actions"])
    with th.no_grad():
        assert fresh.q_net(th.as_tensor(CARTPOLE_OBS)).shape == (16, 2)
