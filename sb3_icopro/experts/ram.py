"""Scripted experts for Atari games that read the emulator RAM put in ``info`` by
:class:`~sb3_icopro.envs.atari_ram.AtariRamInfoWrapper`."""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from sb3_icopro.envs.atari_ram import ACTION_HISTORY_KEY, RAM_HISTORY_KEY
from sb3_icopro.experts.base import ScriptedExpert

Role = Literal["labeler", "policy"]


class RamExpert(ScriptedExpert):
    """An Atari expert that decides from the RAM of the state it acts in and of the few agent steps before it.

    A step's ``info`` describes the state the step led to, while a labeler judges the action taken in the state
    before it; ``role`` says which of the two the expert is given (see :mod:`sb3_icopro.envs.atari_ram`):

    - ``"labeler"`` (default): it labels ICoPro queries through :class:`~sb3_icopro.labelers.OracleLabeler`, whose
      ``infos[i]`` come from the step taken in ``observations[i]``: the decision state is row 1 of the history;
    - ``"policy"``: it plays, given the ``info`` returned with the observation it acts on: the decision state is
      row 0.

    :param role: ``"labeler"`` or ``"policy"``
    """

    history_needed: int = 2
    """RAM rows the expert reads: the decision state and the agent steps before it."""

    def __init__(self, role: Role = "labeler") -> None:
        if role not in ("labeler", "policy"):
            raise ValueError(f"role must be 'labeler' or 'policy', got {role!r}")
        self.role = role

    def history(self, info: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """(rams, actions): ``rams`` (history_needed, 128) ``int64``, the decision state first, then one agent step
        before, ...; ``actions[k]`` the action taken in the state of ``rams[k]`` (-1 when unknown), ``actions[0]``
        always -1: it is the action being decided (or judged), which the expert must not see."""
        if RAM_HISTORY_KEY not in info:
            raise KeyError(
                f"{type(self).__name__} reads info[{RAM_HISTORY_KEY!r}]: wrap the env in "
                "sb3_icopro.envs.atari_ram.AtariRamInfoWrapper (make_atari_env(..., ram_in_info=True))"
            )
        history = np.asarray(info[RAM_HISTORY_KEY], dtype=np.int64)
        first = 1 if self.role == "labeler" else 0
        if len(history) < first + self.history_needed:
            raise ValueError(
                f"{type(self).__name__} as a {self.role} needs a RAM history of depth >= "
                f"{first + self.history_needed}, got {len(history)} (AtariRamInfoWrapper(env, depth=...))"
            )
        actions = np.asarray(info.get(ACTION_HISTORY_KEY, np.full(len(history), -1)), dtype=np.int64)
        actions = actions[first : first + self.history_needed].copy()
        actions[0] = -1
        return history[first : first + self.history_needed], actions

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> int:
        return self.act_from_ram(*self.history(info))

    @abstractmethod
    def act_from_ram(self, rams: np.ndarray, actions: np.ndarray) -> int:
        """The action in the state whose RAM is ``rams[0]``; ``rams[k]`` is the RAM ``k`` agent steps earlier and
        ``actions[k]`` the action taken then (see :meth:`history`)."""

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        infos: Sequence[Mapping[str, Any]] | None = None,
    ) -> tuple[np.ndarray, None]:
        """One action per info dict (the observation is not read): a batch when ``infos`` is a sequence."""
        if infos is None:
            raise ValueError(f"{type(self).__name__} acts from the RAM in the step infos: pass infos=...")
        if isinstance(infos, Mapping):
            return np.int64(self.act(observation, infos)), None  # type: ignore[return-value]
        return np.array([self.act(observation, info) for info in infos], dtype=np.int64), None
