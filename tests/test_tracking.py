"""rl-zoo3's ``--track`` (Weights & Biases) with ICoPro: offline, the run records the true return and the diagnostics."""

from __future__ import annotations

import json
import os
import pathlib
import struct
import subprocess
import sys
from collections.abc import Iterator

import pytest
from wandb.proto import wandb_internal_pb2

# The CartPole entry of zoo_configs/icopro.yml, shrunk to 200-step iterations and a short finetune phase.
SMALL = ["steps_per_iteration:200", "queries_per_iteration:4", "propagation_recent_iterations:5", "finetune_max_epochs:50"]
TRACKED = (
    "rollout/ep_true_rew_mean",
    "rollout/ep_proxy_rew_mean",
    "diagnostics/finetune_agreement",
    "diagnostics/propagation_agreement",
    "diagnostics/propagation_margin",
    "diagnostics/corrected_share",
    "diagnostics/greedy_action_0",
    "train/finetune_loss",
    "labels/total",
)
BLOCK = 32 * 1024  # a .wandb file is a LevelDB log: 32 KiB blocks of chunks, each one a 7-byte header and its bytes


def wandb_records(path: pathlib.Path) -> Iterator[wandb_internal_pb2.Record]:
    """The records of a run's ``run-<id>.wandb`` file (its 7-byte header ``:W&B``, magic and version, then the log)."""
    data = path.read_bytes()
    assert data[:4] == b":W&B", f"{path} is not a W&B run file"
    position, record = 7, b""
    while position + 7 <= len(data):
        room = BLOCK - position % BLOCK
        length, kind = struct.unpack("<HB", data[position + 4 : position + 7])
        if room < 7 or (length, kind) == (0, 0):  # the padding at a block's end
            position += room
            continue
        record += data[position + 7 : position + 7 + length]
        position += 7 + length
        if kind in (1, 4):  # a whole record, or the last chunk of one
            yield wandb_internal_pb2.Record.FromString(record)
            record = b""


def logged_history(path: pathlib.Path) -> dict[str, list[float]]:
    """Every value of each history key that the run logged (what W&B's charts show), in order."""
    history: dict[str, list[float]] = {}
    for record in wandb_records(path):
        if record.WhichOneof("record_type") == "history":
            for item in record.history.item:
                key = item.key or "/".join(item.nested_key)
                history.setdefault(key, []).append(json.loads(item.value_json))
    return history


@pytest.mark.slow
def test_track_logs_the_true_return_and_the_diagnostics_offline(tmp_path):
    environment = {
        **os.environ,
        "MPLBACKEND": "Agg",
        "WANDB_MODE": "offline",
        "WANDB_SILENT": "true",
        **{name: str(tmp_path) for name in ("WANDB_DIR", "WANDB_CACHE_DIR", "WANDB_CONFIG_DIR", "WANDB_DATA_DIR")},
    }
    train = ["--algo", "icopro", "--env", "sb3_icopro/CartPoleZeroProxy-v1", "-n", "600", "--seed", "0", "-f", "logs"]
    track = ["--track", "--wandb-project-name", "sb3-icopro-test", "--num-threads", "1", "-params", *SMALL]
    result = subprocess.run(
        [sys.executable, "-m", "sb3_icopro.train", *train, *track],
        cwd=tmp_path,
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]

    (run_file,) = (tmp_path / "wandb").glob("offline-run-*/run-*.wandb")
    history = logged_history(run_file)
    missing = [key for key in TRACKED if key not in history]
    assert not missing, f"not in the W&B run: {missing}; logged: {sorted(history)}"
    assert all(value > 0 for value in history["rollout/ep_true_rew_mean"])  # CartPole's true return, not the zero proxy
    assert set(history["rollout/ep_proxy_rew_mean"]) == {0}
    assert history["train/iteration"][-1] == 3  # 600 steps, 200 a iteration: one point per iteration
