"""Frames for the person: captured for Atari (the RGB screen) and highway (its render), kept compressed, served as PNG."""

from __future__ import annotations

import pathlib
from collections.abc import Callable, Sequence

import cv2
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecFrameStack

from sb3_icopro import ICoPro
from sb3_icopro.labelers import Correction, Labeler, Query
from sb3_icopro.web.batch import PendingBatch
from sb3_icopro.web.frames import _encode_png_zlib, as_image, encode_png


class FrameGrabber(Labeler):
    """Looks at frames like a person would, answers "all good"; keeps the queries."""

    needs_frames = True

    def __init__(self) -> None:
        self.queries: list[Query] = []

    def label(self, queries: Sequence[Query]) -> list[Correction]:
        self.queries.extend(queries)
        return [Correction() for _ in queries]


def atari_env() -> VecEnv:
    atari = pytest.importorskip("sb3_icopro.envs.atari")
    pytest.importorskip("ale_py")
    return VecFrameStack(DummyVecEnv([lambda: atari.make_atari_env("PongNoFrameskip-v4", render_mode="rgb_array")]), 4)


def highway_env() -> VecEnv:
    highway = pytest.importorskip("sb3_icopro.envs.highway")
    pytest.importorskip("highway_env")
    return DummyVecEnv([lambda: highway.make_highway_env(fast=True, render_mode="rgb_array")])


def decode(png: bytes) -> np.ndarray:
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)[..., ::-1]


@pytest.mark.parametrize(
    ("make_env", "policy", "frame_shape", "action_names"),
    [
        (atari_env, "CnnPolicy", (210, 160, 3), ["NOOP", "FIRE", "RIGHT", "LEFT", "RIGHTFIRE", "LEFTFIRE"]),
        (highway_env, "MlpPolicy", (150, 600, 3), ["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]),
    ],
    ids=["atari", "highway"],
)
def test_frames_of_the_queried_iteration_reach_the_page(
    make_env: Callable[[], VecEnv], policy: str, frame_shape: tuple[int, ...], action_names: list[str], tmp_path: pathlib.Path
) -> None:
    env = make_env()
    grabber = FrameGrabber()
    steps = 20
    model = ICoPro(
        policy,
        env,
        labeler=grabber,
        steps_per_iteration=steps,
        segment_length=5,
        queries_per_iteration=2,
        finetune_max_epochs=2,
        n_steps=1,
        batch_size=8,
        buffer_size=100,
        seed=0,
    )
    model.learn(total_timesteps=2 * steps)
    assert len(grabber.queries) == 4
    query = grabber.queries[-1]
    assert query.iteration == 2 and list(query.action_names or []) == action_names
    assert query.frames is not None and len(query.frames) == len(query)
    assert all(frame.shape == frame_shape and frame.dtype == np.uint8 for frame in query.frames)
    # Only the newest iteration's frames are kept, compressed.
    recorder = model._recorder
    assert len(recorder._frames) == steps
    compressed = sum(len(frame.data) for frames in recorder._frames.values() for frame in frames)
    assert compressed < steps * int(np.prod(frame_shape)) / 10

    batch = PendingBatch.from_queries(grabber.queries[-2:], "run", n_actions=int(env.action_space.n))
    assert batch.action_names == action_names
    for step, frame in enumerate(query.frames):
        np.testing.assert_array_equal(decode(batch.frame_png(query.segment_index, step) or b""), frame)
    batch.save(tmp_path / "pending")
    loaded = PendingBatch.load(tmp_path / "pending")
    np.testing.assert_array_equal(decode(loaded.frame_png(query.segment_index, 4) or b""), query.frames[4])
    np.testing.assert_array_equal(loaded.queries[-1].observations, query.observations)  # type: ignore[arg-type]
    env.close()


@pytest.mark.parametrize("encoder", [encode_png, _encode_png_zlib])
@pytest.mark.parametrize("shape", [(7, 9, 3), (7, 9)])
def test_png_encoders_round_trip(encoder: Callable[[np.ndarray], bytes], shape: tuple[int, ...]) -> None:
    image = np.random.default_rng(0).integers(0, 256, size=shape, dtype=np.uint8)
    decoded = cv2.imdecode(np.frombuffer(encoder(image), np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(decoded if image.ndim == 2 else decoded[..., ::-1], image)


def test_frames_are_made_displayable() -> None:
    assert as_image(np.ones((4, 5, 1), np.float32)).tolist() == np.full((4, 5), 255, np.uint8).tolist()
    assert as_image(np.zeros((4, 5, 4), np.uint8)).shape == (4, 5, 3)
    with pytest.raises(ValueError, match="A frame must be"):
        as_image(np.zeros((4, 5, 2)))
