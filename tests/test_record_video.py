"""``python -m sb3_icopro.record_video``: rl-zoo3's record_video on a model that ``sb3_icopro.train`` saved."""

from __future__ import annotations

import subprocess
import sys

import moviepy  # what rl-zoo3's record_video writes with (a dependency of rl-zoo3)
import numpy as np
import pytest

from sb3_icopro.zoo.algos import ALGOS

ENV_ID = "sb3_icopro/CartPoleZeroProxy-v1"
SMALL = ["steps_per_iteration:200", "queries_per_iteration:4", "propagation_recent_iterations:5", "finetune_max_epochs:50"]


def run_module(module: str, *args: str, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_records_a_cartpole_video_headless(tmp_path):
    common = ["--algo", "icopro", "--env", ENV_ID, "-f", "logs"]
    train = [*common, "-n", "400", "--seed", "0", "--eval-freq", "-1", "-params", *SMALL]
    trained = run_module("sb3_icopro.train", *train, cwd=tmp_path)
    assert trained.returncode == 0, (trained.stdout + trained.stderr)[-3000:]
    # No display: the frames come from CartPole's rgb_array mode.
    recorded = run_module("sb3_icopro.record_video", *common, "-n", "60", "-o", "videos", cwd=tmp_path)
    assert recorded.returncode == 0, (recorded.stdout + recorded.stderr)[-3000:]
    (video,) = (tmp_path / "videos").glob("*.mp4")
    assert video.name.startswith("final-model-icopro-")
    clip = moviepy.VideoFileClip(str(video))
    frames = np.array(list(clip.iter_frames()))
    clip.close()
    assert frames.shape == (61, 400, 600, 3)  # the first observation and 60 steps, at CartPole's render size
    assert frames[0].std() > 0 and not np.array_equal(frames[0], frames[-1])  # a drawing, and the pole moved


def test_lists_this_package_algorithms():
    result = run_module("sb3_icopro.record_video", "--help", cwd=None)
    assert result.returncode == 0, result.stderr[-3000:]
    assert all(name in result.stdout for name in ALGOS)
