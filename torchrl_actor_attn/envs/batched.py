"""``E`` lean simple_spread envs stepped as one batched TorchRL env: :class:`BatchedSimpleSpreadEnv`."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from ._lean import _LeanIO
from .simple_spread import SimpleSpreadEnv
from .utils import _TaskInfo

__all__ = ["BatchedSimpleSpreadEnv"]


class BatchedSimpleSpreadEnv(_LeanIO, EnvBase, _TaskInfo):
    """``E`` lean :class:`SimpleSpreadEnv` instances stepped together: ``batch_size = [E]``.

    A batched wrapper holding several PettingZoo (mpe2) envs, each behind its own
    :class:`SimpleSpreadEnv`. One :meth:`step` advances every sub-env once with the lean per-env
    code (:meth:`SimpleSpreadEnv._advance`, the same code as a single env's step) and writes the
    results straight into stacked ``[E, N, ...]`` tensors, so that a collector's and a policy's
    per-call overhead is paid once per ``E`` joint steps. Sub-env ``k`` is exactly the single env
    it holds: its slice of every output is bit-identical to that env's own (hence the stock
    wrapper's) output for the same actions.

    Keys, dtypes and per-env shapes are those of :class:`SimpleSpreadEnv` with a leading ``E``:
    ``("agent", "observation")`` ``[E, N, obs_dim]``, ``("agent", "action")`` ``[E, N]``,
    ``("agent", "reward"/"done"/"terminated"/"truncated")`` ``[E, N, 1]`` and the root
    ``"done"/"terminated"/"truncated"`` ``[E, 1]``.

    Resets follow TorchRL's batched-env convention: :meth:`reset` without a tensordict (or with
    an all-True ``"_reset"``) resets every sub-env; a ``"_reset"`` mask (``[E, 1]`` at the root,
    as :meth:`~torchrl.envs.EnvBase.step_and_maybe_reset` and the collectors write it, or
    ``[E, N, 1]`` under the group) resets only the sub-envs it marks, and
    :meth:`~torchrl.envs.EnvBase.reset` keeps the input's entries for the others. Seeding
    (:meth:`set_seed`) seeds sub-env ``k`` with ``seed + k``.

    Args:
        envs: the sub-envs, lean :class:`SimpleSpreadEnv` instances with identical specs (same
            ``N``), on the same device. Use :func:`make_simple_spread_env` with ``num_envs``.

    Examples:
        >>> from torchrl_actor_attn import make_simple_spread_env
        >>> env = make_simple_spread_env(n_agents=3, num_envs=4, seed=0)
        >>> env.batch_size, env.num_envs
        (torch.Size([4]), 4)
        >>> td = env.rollout(30, break_when_any_done=False)  # auto-resets after 25 steps
        >>> td["next", "agent", "observation"].shape
        torch.Size([4, 30, 3, 18])
    """

    def __init__(self, envs: Sequence[SimpleSpreadEnv]):
        envs = list(envs) if isinstance(envs, (list, tuple)) else envs
        if not isinstance(envs, list) or not envs:
            raise ValueError(f"envs must be a non-empty list of SimpleSpreadEnv, got {envs!r}")
        for k, env in enumerate(envs):
            if not isinstance(env, SimpleSpreadEnv):
                raise TypeError(f"envs[{k}] must be a SimpleSpreadEnv, got {type(env).__name__}")
            if not env.lean:
                raise ValueError(
                    f"envs[{k}] does not use the lean path (lean=False or an option it does not "
                    "cover); BatchedSimpleSpreadEnv steps sub-envs with the lean code only"
                )
        first = envs[0]
        for k, env in enumerate(envs[1:], 1):
            if env.device != first.device or not (
                env.full_observation_spec == first.full_observation_spec
                and env.full_action_spec == first.full_action_spec
                and env.full_reward_spec == first.full_reward_spec
                and env.full_done_spec == first.full_done_spec
            ):
                raise ValueError(f"envs[{k}] has other specs or device than envs[0]")
        n_envs = len(envs)
        super().__init__(device=first.device, batch_size=torch.Size([n_envs]))
        self._envs = envs
        self._n_envs = n_envs
        self._group = first.group
        self._agent_names = first.agent_names
        self._n_agents = first.n_agents
        self._n_actions = first.n_actions
        self._layout = first.observation_layout
        self._action_key = (first.group, "action")
        self._lean = True  # sub-envs are lean (checked above): outputs are always complete
        self._set_lean_batch(self.batch_size)
        # Expand each spec from [] to [E] (nested group specs from [N] to [E, N]).
        self.full_observation_spec = first.full_observation_spec.expand(n_envs).clone()
        self.full_action_spec = first.full_action_spec.expand(n_envs).clone()
        self.full_reward_spec = first.full_reward_spec.expand(n_envs).clone()
        self.full_done_spec = first.full_done_spec.expand(n_envs).clone()
        state = first.full_state_spec
        if state is not None and len(state.keys()):
            self.full_state_spec = state.expand(n_envs).clone()
        # Per-agent and root done flags of the last step or reset (rows of non-reset sub-envs in
        # a partial reset's output come from here).
        n = self._n_agents
        self._flags = {
            key: (
                torch.zeros((n_envs, n, 1), dtype=torch.bool),
                torch.zeros((n_envs, 1), dtype=torch.bool),
            )
            for key in ("done", "terminated", "truncated")
        }

    # ------------------------------------------------------------------ public properties
    @property
    def envs(self) -> list[SimpleSpreadEnv]:
        """The sub-envs (a copy of the list; sub-env ``k`` is batch index ``k``)."""
        return list(self._envs)

    @property
    def num_envs(self) -> int:
        """Number of sub-envs ``E``."""
        return self._n_envs

    @property
    def group_map(self) -> dict[str, list[str]]:
        """``{group: agent names}``, as :class:`~torchrl.envs.PettingZooWrapper` has it."""
        return {self._group: self.agent_names}

    # ------------------------------------------------------------------ EnvBase API
    def _set_seed(self, seed: int | None) -> None:
        for k, env in enumerate(self._envs):
            env.set_seed(None if seed is None else seed + k, static_seed=True)
        self._reset_flags(slice(None))

    def _reset_flags(self, rows) -> None:
        for group_flag, root_flag in self._flags.values():
            group_flag[rows] = False
            root_flag[rows] = False

    def _reset_mask(self, tensordict: TensorDictBase | None) -> np.ndarray | None:
        """Which sub-envs to reset: ``None`` for all, else a bool array ``[E]``."""
        if tensordict is None:
            return None
        masks = []
        for key in ("_reset", (self._group, "_reset")):
            value = tensordict.get(key, None)
            if value is not None:
                value = torch.as_tensor(value).to("cpu", torch.bool)
                if value.ndim == 0 or value.shape[0] != self._n_envs:
                    raise ValueError(
                        f"{key!r} must have a leading dimension of num_envs={self._n_envs}, "
                        f"got shape {tuple(value.shape)}"
                    )
                masks.append(value.reshape(self._n_envs, -1).any(-1))
        if not masks:
            return None
        mask = masks[0] if len(masks) == 1 else masks[0] | masks[1]
        return None if bool(mask.all()) else mask.numpy()

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        n_envs, n = self._n_envs, self._n_agents
        obs = torch.empty((n_envs, n, self._layout.obs_dim), dtype=torch.float32)
        out = obs.numpy()
        for k, env in enumerate(self._envs):
            if mask is None or mask[k]:
                env._reset_pettingzoo(**kwargs)  # as SimpleSpreadEnv's lean _reset does
            # Sub-envs not reset report their current observation (their world is unchanged);
            # TorchRL's reset() keeps the input's entries for them anyway.
            env._write_observations(out[k])
        if mask is None:
            self._reset_flags(slice(None))
        else:
            self._reset_flags(torch.from_numpy(mask))
        group, root = {"observation": obs}, {}
        for key, (group_flag, root_flag) in self._flags.items():
            group[key] = group_flag.clone()
            root[key] = root_flag.clone()
        return self._output(group, root)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        flat = self._checked_actions(tensordict)
        n_envs, n = self._n_envs, self._n_agents
        obs = torch.empty((n_envs, n, self._layout.obs_dim), dtype=torch.float32)
        reward = torch.empty((n_envs, n, 1), dtype=torch.float32)
        obs_np, reward_np = obs.numpy(), reward.numpy()
        term = torch.zeros((n_envs, n, 1), dtype=torch.bool)
        trunc = torch.zeros((n_envs, n, 1), dtype=torch.bool)
        any_ended = False
        for k, env in enumerate(self._envs):
            ended = env._advance(flat[k * n : (k + 1) * n], obs_np[k], reward_np[k, :, 0])
            if ended is not None:
                if not any_ended:
                    term_np, trunc_np = term.numpy(), trunc.numpy()
                    any_ended = True
                term_np[k, :, 0], trunc_np[k, :, 0] = ended
        if any_ended:
            done = term | trunc
            # done_on_any: a sub-env is done when any of its agents is.
            root_term, root_trunc = term.any(1), trunc.any(1)
            root_done = root_term | root_trunc
        else:
            done = torch.zeros((n_envs, n, 1), dtype=torch.bool)
            root_term = torch.zeros((n_envs, 1), dtype=torch.bool)
            root_trunc = torch.zeros((n_envs, 1), dtype=torch.bool)
            root_done = torch.zeros((n_envs, 1), dtype=torch.bool)
        flags = self._flags
        flags["done"] = (done, root_done)
        flags["terminated"] = (term, root_term)
        flags["truncated"] = (trunc, root_trunc)
        return self._output(
            {
                "observation": obs,
                "reward": reward,
                "done": done.clone(),
                "terminated": term.clone(),
                "truncated": trunc.clone(),
            },
            {
                "done": root_done.clone(),
                "terminated": root_term.clone(),
                "truncated": root_trunc.clone(),
            },
        )

    def rand_action(self, tensordict: TensorDictBase | None = None):
        """Random categorical actions ``[E, N]`` (uniform, from torch's RNG)."""
        return self._lean_rand_action(tensordict)

    def close(self, *, raise_if_closed: bool = True):
        for env in self._envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)


