"""The lean env's tensor plumbing, shared by the single and the batched env: outputs, action checks.

:class:`SimpleSpreadEnv` (batch size ``[]``) and :class:`BatchedSimpleSpreadEnv` (batch size
``[E]``) build their outputs, validate actions, draw random actions and skip TorchRL's step
post-processing the same way; only the leading batch dimensions differ, so the code lives here once.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase


class _LeanIO:
    """Mixin for the lean envs; put it before the TorchRL base class in the bases.

    The class sets ``_group``, ``_n_agents``, ``_n_actions``, ``_action_key``, ``_lean`` (whether
    the lean path is active) and calls :meth:`_set_lean_batch` with its env batch size once its
    agents are known.
    """

    def _set_lean_batch(self, batch_size: torch.Size) -> None:
        """Cache the root and group batch sizes (``[*B]`` and ``[*B, N]``) the outputs carry."""
        self._root_batch = torch.Size(batch_size)
        self._group_batch = torch.Size([*batch_size, self._n_agents])

    def _output(self, group_entries: dict, root_entries: dict) -> TensorDictBase:
        """Nest CPU tensors as the stock wrapper's outputs are: ``{group: {...}, **root}``.

        Built with ``_new_unsafe`` (no per-entry validation: shapes are right by construction)
        and with the env's device, as the stock wrapper's spec-made tensordicts carry it.
        """
        device = self.device
        if device is not None and device.type != "cpu":
            group_entries = {k: v.to(device) for k, v in group_entries.items()}
            root_entries = {k: v.to(device) for k, v in root_entries.items()}
        root_entries[self._group] = TensorDict._new_unsafe(
            group_entries, batch_size=self._group_batch, device=device
        )
        return TensorDict._new_unsafe(root_entries, batch_size=self._root_batch, device=device)

    def _checked_actions(self, tensordict: TensorDictBase) -> list[int]:
        """The validated categorical actions of ``tensordict`` as a flat list (row-major ``[*B, N]``).

        Raises:
            ValueError: no action tensor, a wrong shape or an index outside ``[0, n_actions)``.
            TypeError: float or bool actions.
        """
        action = tensordict.get(self._action_key, None)
        if not isinstance(action, torch.Tensor):
            raise ValueError(
                f"the input tensordict needs an action tensor at {self._action_key!r}, "
                f"got {type(action).__name__}"
            )
        if action.shape != self._group_batch:
            raise ValueError(
                f"expected categorical actions of shape {tuple(self._group_batch)} at "
                f"{self._action_key}, got {tuple(action.shape)}"
            )
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"actions must be integer indices, got dtype {action.dtype}")
        # One tolist() and Python min/max: cheaper per step than torch reductions on tiny tensors.
        flat = action.reshape(-1).tolist()
        if min(flat) < 0 or max(flat) >= self._n_actions:
            raise ValueError(f"actions must be in [0, {self._n_actions}), got {action.tolist()}")
        return flat

    def _lean_rand_action(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        """Uniform random actions ``[*B, N]`` from torch's RNG (the stock wrapper's draws at ``B = []``)."""
        action = torch.randint(
            0, self._n_actions, self._group_batch, device=self.device, dtype=torch.int64
        )
        if tensordict is None:
            return self._output({"action": action}, {})
        tensordict.set(self._action_key, action)
        return tensordict

    def _step_proc_data(self, next_tensordict_out):
        # The lean _step already returns complete, correctly shaped entries.
        if self._lean and not self.run_type_checks:
            return next_tensordict_out
        return super()._step_proc_data(next_tensordict_out)


class _SpawnRNG:
    """Mixin for the mpe2 envs whose resets a resumed run must redraw exactly: mpe2's spawn RNG
    (``np_random``) state, noted before every unseeded reset. The class sets ``_raw`` (the raw
    mpe2 env) and calls :meth:`_note_spawn_state` with its reset's keyword arguments."""

    def _note_spawn_state(self, reset_kwargs: dict) -> None:
        # An unseeded reset draws the spawn from np_random: its state now lets a resumed run
        # redraw exactly this spawn. A seeded reset reseeds first, so there is nothing to note.
        seeded = reset_kwargs.get("seed") is not None
        self._spawn_state_before_reset = None if seeded else self._raw.np_random.bit_generator.state

    def spawn_rng_state(self, *, before_last_reset: bool = False) -> dict | None:
        """The state of mpe2's spawn RNG (``np_random``'s bit generator) as a plain dict.

        Args:
            before_last_reset: the state just before the last (lean, unseeded) reset drew its
                spawn, ``None`` if there was none: :meth:`set_spawn_rng_state` with it and a reset
                redraw that very spawn, which is how a resumed training run restarts its envs.

        Examples:
            >>> from torchrl_actor_attn import make_simple_spread_env
            >>> env = make_simple_spread_env(seed=0)
            >>> first = env.reset()["agent", "observation"]
            >>> env.set_spawn_rng_state(env.spawn_rng_state(before_last_reset=True))
            >>> bool((env.reset()["agent", "observation"] == first).all())
            True
        """
        if not isinstance(before_last_reset, bool):
            raise TypeError(f"before_last_reset must be a bool, got {type(before_last_reset).__name__}")
        if before_last_reset:
            return getattr(self, "_spawn_state_before_reset", None)
        return self._raw.np_random.bit_generator.state

    def set_spawn_rng_state(self, state: dict) -> None:
        """Set mpe2's spawn RNG to a state from :meth:`spawn_rng_state` (same bit generator)."""
        bit_generator = self._raw.np_random.bit_generator
        if not isinstance(state, dict) or state.get("bit_generator") != type(bit_generator).__name__:
            raise ValueError(
                f"expected a {type(bit_generator).__name__} state dict from spawn_rng_state(), got "
                f"{state!r:.80}"
            )
        bit_generator.state = state
