"""Bytes per stored transition of SB3's replay buffers and of FrameStackReplayBuffer on Pong, read from the arrays.

    python benchmarks/memory.py --out benchmarks/results/memory_pong.json

Each buffer gets the same transitions of ``PongNoFrameskip-v4`` (the package's Atari preprocessing, 4 stacked
frames, channel-first as a CNN policy stores them), random actions, stored by SB3's own ``_store_transition``; more
steps than the capacity, so the buffers have wrapped. Bytes are the ``nbytes`` of every numpy array the buffer holds,
over its capacity. The buffers: SB3's ``NStepReplayBuffer`` (what ICoPro gets from SB3 with ``n_steps=20``), SB3's
``ReplayBuffer(optimize_memory_usage=True)`` (1-step only: SB3 refuses it with n-step returns and with timeouts),
and ours with ``n_steps=20``. Ours is also checked to return SB3's n-step buffer's samples for every transition.

The projection is the paper's Atari configuration (zoo_configs/icopro.yml): 5,000-step iterations, propagation over
the last 64, so 320,000 transitions, which the propagation phase reads from a buffer of at least 320,001 (it never
reads the slot at ``pos``). SB3's buffers scale exactly with their size; ours is built at that size (numpy's zeros
are not touched, so this costs no memory) and its arrays counted. The labeled buffer is projected the same way, for
the config's ``labeled_buffer_size`` (its bound when every answer is "all good").
"""

from __future__ import annotations

import argparse
import pathlib
import platform
import time
import types
from typing import Any

import numpy as np
import torch as th
import yaml
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecTransposeImage

from sb3_icopro.benchmark.reports import commit_hash, write_report
from sb3_icopro.common.frame_buffer import FrameStackReplayBuffer
from sb3_icopro.common.labeled_buffer import LabeledBuffer
from sb3_icopro.common.replay import transitions_at
from sb3_icopro.envs.atari import make_atari_vec_env

CONFIG = pathlib.Path(__file__).resolve().parent.parent / "zoo_configs" / "icopro.yml"


def array_bytes(buffer: Any) -> dict[str, int]:
    """``nbytes`` of each numpy array among the buffer's attributes."""
    return {name: value.nbytes for name, value in vars(buffer).items() if isinstance(value, np.ndarray)}


def fill(buffers: dict[str, Any], env_id: str, steps: int, seed: int) -> dict[str, float]:
    """Store the same ``steps`` random-action transitions in every buffer; seconds of storing per step, by buffer."""
    env = VecTransposeImage(make_atari_vec_env(env_id, seed=seed))
    rng = np.random.default_rng(seed)
    obs = env.reset()
    storers = {name: types.SimpleNamespace(_vec_normalize_env=None, _last_obs=obs) for name in buffers}
    seconds = dict.fromkeys(buffers, 0.0)
    for _ in range(steps):
        actions = rng.integers(0, env.action_space.n, 1)  # type: ignore[attr-defined]
        new_obs, rewards, dones, infos = env.step(actions)
        for name, buffer in buffers.items():
            start = time.perf_counter()
            OffPolicyAlgorithm._store_transition(storers[name], buffer, actions, new_obs, rewards, dones, infos)  # type: ignore[arg-type]
            seconds[name] += time.perf_counter() - start
    env.close()
    return {name: value / steps for name, value in seconds.items()}


def _equal(a: th.Tensor | None, b: th.Tensor | None) -> bool:
    return a is b if a is None or b is None else bool(th.equal(a, b))


def same_samples(ours: FrameStackReplayBuffer, theirs: NStepReplayBuffer, chunk: int = 500) -> bool:
    """Whether every stored transition reads the same from both, 1-step and n-step."""
    positions = np.arange(theirs.size())
    env_indices = np.zeros_like(positions)
    for start in range(0, len(positions), chunk):
        where = slice(start, start + chunk)
        for n_step in (False, True):
            a = transitions_at(ours, positions[where], env_indices[where], n_step=n_step)
            b = transitions_at(theirs, positions[where], env_indices[where], n_step=n_step)
            if not all(_equal(x, y) for x, y in zip(a, b, strict=True)):
                return False
    return True


def cpu_seconds_per_batch(
    buffers: dict[str, Any], batch_size: int = 128, n_batches: int = 200, seed: int = 0
) -> dict[str, float]:
    """CPU seconds to read a propagation batch (its 1-step and n-step transitions, as tensors), the same batches from
    each buffer, taking turns (which one goes first alternates)."""
    size = min(buffer.size() for buffer in buffers.values())
    batches = np.random.default_rng(seed).integers(0, size, (n_batches, batch_size))
    env_indices = np.zeros(batch_size, dtype=np.int64)
    seconds = dict.fromkeys(buffers, 0.0)
    names = list(buffers)
    for index, positions in enumerate(batches):
        for name in names if index % 2 == 0 else names[::-1]:
            start = time.process_time()
            transitions_at(buffers[name], positions, env_indices)
            transitions_at(buffers[name], positions, env_indices, n_step=True)
            seconds[name] += time.process_time() - start
    return {name: value / n_batches for name, value in seconds.items()}


def paper_config(env_id: str) -> dict[str, Any]:
    entry = yaml.safe_load(CONFIG.read_text())[env_id]
    window = entry["propagation_recent_iterations"] * entry["steps_per_iteration"]
    return {
        "steps_per_iteration": entry["steps_per_iteration"],
        "propagation_recent_iterations": entry["propagation_recent_iterations"],
        "propagated_transitions": window,
        "buffer_size_needed": window + 1,
        "config_buffer_size": entry["buffer_size"],
        "labeled_buffer_size": entry["labeled_buffer_size"],
        "n_steps": entry["n_steps"],
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="PongNoFrameskip-v4")
    parser.add_argument("--capacity", type=int, default=10_000, help="transitions each buffer holds")
    parser.add_argument("--steps", type=int, default=12_000, help="transitions stored (more than the capacity: wraps)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=pathlib.Path, default=None)
    args = parser.parse_args(argv)

    config = paper_config(args.env)
    probe = VecTransposeImage(make_atari_vec_env(args.env, seed=args.seed))
    space, actions = probe.observation_space, probe.action_space
    probe.close()
    n_steps = dict(n_steps=config["n_steps"], gamma=0.99)

    def build(name: str, size: int) -> Any:
        if name == "sb3_nstep":
            return NStepReplayBuffer(size, space, actions, "cpu", **n_steps)
        if name == "sb3_optimize_memory_usage":
            return ReplayBuffer(size, space, actions, "cpu", optimize_memory_usage=True, handle_timeout_termination=False)
        return FrameStackReplayBuffer(size, space, actions, "cpu", n_stack=4, **n_steps)

    names = ("sb3_nstep", "sb3_optimize_memory_usage", "frame_stack")
    buffers = {name: build(name, args.capacity) for name in names}
    add_seconds = fill(buffers, args.env, args.steps, args.seed)
    ours = buffers["frame_stack"]
    results = {}
    for name, buffer in buffers.items():
        arrays = array_bytes(buffer)
        results[name] = {
            "bytes": sum(arrays.values()),
            "bytes_per_transition": round(sum(arrays.values()) / args.capacity, 1),
            "arrays": arrays,
            "seconds_per_add": round(add_seconds[name], 7),
        }
    results["frame_stack"].update(
        frame_capacity=ours.frame_capacity,
        frame_ring_grew=ours.frame_capacity > build("frame_stack", args.capacity).frame_capacity,
        frames_written=int(ours.frames_written[0]),
        frames_beyond_one_per_step=int(ours.frames_written[0]) - args.steps,  # one per episode start
    )

    reads = ("sb3_nstep", "frame_stack")
    size = config["buffer_size_needed"]
    projected = {name: results[name]["bytes_per_transition"] * size for name in ("sb3_nstep", "sb3_optimize_memory_usage")}
    projected["frame_stack"] = sum(array_bytes(build("frame_stack", size)).values())
    labels = LabeledBuffer(config["labeled_buffer_size"], space, actions)  # type: ignore[arg-type]
    label_bytes = sum(array_bytes(labels).values())
    report = {
        "env": args.env,
        "commit": commit_hash(),
        "machine": platform.processor() or platform.machine(),
        "observation_shape": list(space.shape),  # type: ignore[arg-type]
        "capacity": args.capacity,
        "steps_stored": args.steps,
        "buffers": results,
        "frame_stack_samples_equal_sb3_nstep": same_samples(ours, buffers["sb3_nstep"]),
        # The buffers' own share of a propagation gradient step (cost.py --compare-buffers times the whole step).
        "cpu_seconds_per_propagation_batch_read": {
            name: round(value, 5) for name, value in cpu_seconds_per_batch({name: buffers[name] for name in reads}).items()
        },
        "ratio_sb3_nstep_over_frame_stack": round(
            results["sb3_nstep"]["bytes_per_transition"] / results["frame_stack"]["bytes_per_transition"], 2
        ),
        "paper_config": config,
        "projected_gb": {name: round(value / 1e9, 2) for name, value in projected.items()},
        "projected_labeled_buffer_gb_if_full": round(label_bytes / 1e9, 2),
        "bytes_per_label": round(label_bytes / config["labeled_buffer_size"], 1),
    }
    write_report(report, args.out)


if __name__ == "__main__":
    main()
