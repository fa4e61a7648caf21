"""A lean step for every mpe2 scenario: :class:`LeanMPEWrapper`, TorchRL's PettingZoo wrapper with less per step.

TorchRL's :class:`~torchrl.envs.PettingZooWrapper` spends most of a step on bookkeeping: PettingZoo's
parallel conversion computes every agent's observation before each agent's sub-step (``last()``)
and forwards attributes through two wrappers; the TorchRL side clones a zero output, spec-encodes
and writes each agent's entries one by one, and aggregates done flags over the spec's keys. On
Rover-Tower here that was about 6x mpe2's own step (5.7 ms against 0.9 ms, measured beside two
training runs, so only indicative). :class:`LeanMPEWrapper` keeps the stock reset and replaces the
step with one that drives the raw mpe2 env directly (as ``simple_spread``'s
:class:`~torchrl_actor_attn.envs.SimpleSpreadEnv` does) and builds each group's tensors from whole
arrays. It returns exactly what the stock wrapper returns, bit for bit (``tests/test_lean_mpe.py``
on every scenario), and falls back to the stock code wherever that could differ (action masks,
``use_mask``, ``return_state``, info entries, ``done_on_any=False``, wrappers other than
PettingZoo's own checks).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import PettingZooWrapper

from ._lean import _SpawnRNG

__all__ = ["LeanMPEWrapper"]


class LeanMPEWrapper(_SpawnRNG, PettingZooWrapper):
    """:class:`~torchrl.envs.PettingZooWrapper` around an mpe2 parallel env, with a lean ``_step``.

    Build it like the stock wrapper (``LeanMPEWrapper(mpe2_module.parallel_env(...),
    categorical_actions=True)``); :func:`~torchrl_actor_attn.envs.make_env` does for every scenario
    but simple_spread (which has its own lean env). :attr:`lean` tells whether the lean path is
    active. Like simple_spread's env it notes mpe2's spawn-RNG state before every unseeded reset
    (:meth:`spawn_rng_state`), so a resumed training run redraws exactly the episodes the
    uninterrupted one would have.

    Example:
        >>> from mpe2 import simple_tag_v3
        >>> env = LeanMPEWrapper(simple_tag_v3.parallel_env(continuous_actions=False), categorical_actions=True)
        >>> env.lean, env.rollout(3)["next", "adversary", "reward"].shape
        (True, torch.Size([3, 3, 1]))
    """

    def __init__(self, env=None, **kwargs):
        self._lean = False  # set by _init_env, which the base __init__ calls
        super().__init__(env=env, **kwargs)

    @property
    def lean(self) -> bool:
        """Whether the lean step is active (else every call runs the stock wrapper's code)."""
        return self._lean

    def _init_env(self):
        super()._init_env()
        from .simple_spread import _aec_chain_is_plain

        raw = self._env.unwrapped
        self._raw = raw
        order = {name: k for k, name in enumerate(raw.possible_agents)}
        self._groups = [(g, list(names), torch.Size([len(names)])) for g, names in self.group_map.items()]
        # The AEC order of the sub-steps: the world's agent order.
        self._aec_order = sorted((order[name], g, i) for g, names, _ in self._groups for i, name in enumerate(names))
        # Continuous groups (mpe2's continuous_actions=True): float boxes, clipped as mpe2's own
        # ClipOutOfBoundsWrapper clips them.
        self._boxes = {g: (spec.space.low.numpy(), spec.space.high.numpy())
                       for g in self.group_map
                       for spec in [self.full_action_spec[g, "action"]] if spec.domain == "continuous"}
        self._lean = (
            self.parallel
            and (self.categorical_actions or len(self._boxes) == len(self.group_map))
            and not self.use_mask
            and not self.return_state
            and self.done_on_any
            and not any(self.has_action_mask.values())
            and all("info" not in self.observation_spec[g].keys() for g in self.group_map)
            and list(raw.agents) == list(raw.possible_agents)
            and _aec_chain_is_plain(self._env)
        )
        self._n_actions = {g: int(self.full_action_spec[g, "action"].space.n) for g in self.group_map
                           if g not in self._boxes}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._note_spawn_state(kwargs)
        return super()._reset(tensordict, **kwargs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self._lean:
            return super()._step(tensordict)
        raw = self._raw
        if len(raw.agents) != len(raw.possible_agents):
            raise ValueError("Dead agents found in the environment, you need to set use_mask=True to allow this "
                             "(step called after the episode ended without a reset?).")
        actions = {g: self._checked(tensordict, g) for g, _, _ in self._groups}
        # What PettingZoo's aec_to_parallel_wrapper.step does, minus last() before every sub-step:
        # one AEC step per agent in world order; the world moves on the last one.
        for _, g, i in self._aec_order:
            raw.step(actions[g][i])
        # The wrapper sums each agent's reward over the sub-steps; mpe2 clears rewards after every
        # sub-step but the last, so the sum is 0 + reward (float32 on assignment, as torch.tensor does).
        rewards, terms, truncs = raw.rewards, raw.terminations, raw.truncations
        device = self.device
        root, any_term, any_trunc = {}, False, False
        for g, names, size in self._groups:
            obs = torch.from_numpy(np.stack([raw.observe(a) for a in names]).astype(np.float32, copy=False))
            term = torch.tensor([terms[a] for a in names], dtype=torch.bool).view(-1, 1)
            trunc = torch.tensor([truncs[a] for a in names], dtype=torch.bool).view(-1, 1)
            any_term, any_trunc = any_term or bool(term.any()), any_trunc or bool(trunc.any())
            entries = {"observation": obs,
                       "reward": torch.tensor([0 + rewards[a] for a in names], dtype=torch.float32).view(-1, 1),
                       "done": term | trunc, "terminated": term, "truncated": trunc}
            if device is not None and device.type != "cpu":
                entries = {k: v.to(device) for k, v in entries.items()}
            root[g] = TensorDict._new_unsafe(entries, batch_size=size, device=device)
        if any_term or any_trunc:  # end of episode: replay the parallel wrapper's removal of dead agents
            while raw.agents and (raw.terminations[raw.agent_selection] or raw.truncations[raw.agent_selection]):
                raw.step(None)
        self._env.agents = raw.agents
        for key, value in (("done", any_term or any_trunc), ("terminated", any_term), ("truncated", any_trunc)):
            root[key] = torch.tensor([value], device=device)
        return TensorDict._new_unsafe(root, batch_size=torch.Size([]), device=device)

    def _checked(self, tensordict: TensorDictBase, group: str) -> list:
        """The validated actions of one group as a list, one per agent: an int (categorical) or a
        float32 array clipped to the box (continuous)."""
        action = tensordict.get((group, "action"), None)
        n_agents = len(self.group_map[group])
        if group in self._boxes:
            return self._checked_box(action, group)
        if not isinstance(action, torch.Tensor) or action.shape != (n_agents,):
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"expected categorical actions of shape ({n_agents},) at {(group, 'action')!r}, got {got}")
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"actions at {(group, 'action')!r} must be integer indices, got dtype {action.dtype}")
        flat = action.tolist()
        if min(flat) < 0 or max(flat) >= self._n_actions[group]:
            raise ValueError(f"actions at {(group, 'action')!r} must be in [0, {self._n_actions[group]}), got {flat}")
        return flat

    def _checked_box(self, action, group: str) -> list[np.ndarray]:
        low, high = self._boxes[group]
        if not isinstance(action, torch.Tensor) or tuple(action.shape) != low.shape:
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"expected continuous actions of shape {low.shape} at {(group, 'action')!r}, got {got}")
        if not action.is_floating_point():
            raise TypeError(f"actions at {(group, 'action')!r} must be floating point, got dtype {action.dtype}")
        rows = action.detach().cpu().to(torch.float32).numpy()
        if not np.isfinite(rows).all():
            raise ValueError(f"actions at {(group, 'action')!r} are not finite: {rows.tolist()}")
        # What the stock chain does: ClipOutOfBoundsWrapper clips an action outside its box.
        return [row if ((row >= lo).all() and (row <= hi).all()) else np.clip(row, lo, hi)
                for row, lo, hi in zip(rows, low, high)]

    def _step_proc_data(self, next_tensordict_out):
        # The lean _step already returns complete, correctly shaped entries.
        if self._lean and not self.run_type_checks:
            return next_tensordict_out
        return super()._step_proc_data(next_tensordict_out)
