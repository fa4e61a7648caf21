"""The mpe2 ``simple_spread`` task as a lean TorchRL environment.

TorchRL's ``PettingZooEnv(task="simple_spread_v3")`` cannot find the task since PettingZoo moved
MPE into the ``mpe2`` package (torchrl 0.14 still imports ``pettingzoo.mpe``, whose stub raises an
``ImportError``; see the README and ``tests/test_env.py``), so this module builds
``mpe2.simple_spread_v3.parallel_env`` and wraps it with :class:`SimpleSpreadEnv`, a subclass of
:class:`torchrl.envs.PettingZooWrapper`.

The subclass keeps the stock wrapper's specs and outputs (bit for bit, checked by the tests) but
replaces its per-step path, which spends most of its time in generic machinery that
``simple_spread`` does not need: deep copies for action masks the task does not have, spec
re-indexing, per-agent ``torch.tensor`` calls, attribute look-ups that fall through to
``nn.Module.__dir__``, and PettingZoo's own wrapper chain (an ``aec_to_parallel_wrapper`` that
computes and discards one observation per agent and sub-step, and attribute forwarding through
two AEC wrappers). See :class:`SimpleSpreadEnv` for what exactly the lean path does.

It also exposes what the experiments need: the observation layout (:class:`ObservationLayout`),
the mpe2 ``World``, placing entities (:meth:`SimpleSpreadEnv.set_state`) and rendering
(:meth:`SimpleSpreadEnv.render_rgb`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import PettingZooWrapper

from ._lean import _LeanIO, _SpawnRNG
from .layout import ObservationLayout
from .utils import _TaskInfo

__all__ = ["SimpleSpreadEnv"]

_DIM_P = 2  # mpe2 world.dim_p (positions and velocities are 2-D)
_DIM_C = 2  # simple_spread sets world.dim_c = 2; agents are silent, so the channel is all zeros
MIN_AGENTS = 2
MAX_AGENTS = 10


def _aec_chain_is_plain(parallel_env) -> bool:
    """Whether ``parallel_env`` is PettingZoo's stock AEC-to-parallel conversion of mpe2's env.

    The lean step drives the raw mpe2 env directly, which is only equivalent when nothing but
    PettingZoo's checking wrappers sits in between (``simple_spread_v3.parallel_env()`` builds
    exactly ``aec_to_parallel_wrapper(OrderEnforcing(AssertOutOfBounds(raw_env)))``; with
    ``continuous_actions=True``, ``ClipOutOfBounds`` instead, whose clipping the lean step repeats).
    """
    from mpe2._mpe_utils.simple_env import SimpleEnv
    from pettingzoo.utils.conversions import aec_to_parallel_wrapper
    from pettingzoo.utils.wrappers import (
        AssertOutOfBoundsWrapper,
        ClipOutOfBoundsWrapper,
        OrderEnforcingWrapper,
    )

    if type(parallel_env) is not aec_to_parallel_wrapper:
        return False
    env = parallel_env.aec_env
    while type(env) in (OrderEnforcingWrapper, AssertOutOfBoundsWrapper, ClipOutOfBoundsWrapper):
        env = env.env
    return isinstance(env, SimpleEnv)



class SimpleSpreadEnv(_LeanIO, _SpawnRNG, PettingZooWrapper, _TaskInfo):
    """:class:`~torchrl.envs.PettingZooWrapper` for mpe2 ``simple_spread`` with a lean step.

    Use :func:`make_simple_spread_env` to build one. All agents form one group (``"agent"``);
    actions are categorical (``int64`` in ``[0, 5)``: no-op, -x, +x, -y, +y).

    With ``lean=True`` (the default) ``_step``, ``_reset``, ``rand_action`` and the step
    post-processing are replaced by code that returns exactly what the stock wrapper returns
    (same keys, shapes, dtypes and values, bit for bit), but:

    * drives the raw mpe2 env's per-agent ``step`` directly instead of going through
      PettingZoo's ``aec_to_parallel_wrapper`` (which calls ``last()``, i.e. computes an
      observation, before every sub-step and forwards every attribute through two wrappers);
      the wrapper's end-of-episode bookkeeping (stepping dead agents with ``None``, updating
      ``agents``) is replayed, so the PettingZoo env stays usable directly;
    * computes all agents' observations at once with numpy from the world state (the same
      float64 differences, cast to float32 once), and builds the output TensorDict from whole
      arrays instead of agent-by-agent spec-encoding;
    * skips ``_update_action_mask`` (simple_spread has no action masks), the spec look-ups and
      done aggregation over spec keys, and ``_complete_done`` (the output is already complete;
      ``run_type_checks=True`` still runs the stock checks).

    The lean path is used only where it is exactly equivalent: a parallel env from
    ``mpe2.simple_spread_v3.parallel_env`` (full observability, which this class requires),
    categorical actions, no ``use_mask``, no ``return_state``, ``done_on_any`` (the parallel
    default) and no info entries. Otherwise, or with ``lean=False``, every call runs the stock
    wrapper's code; :attr:`lean` tells which path is active.

    What is left per step is mostly mpe2's own physics and rewards (Python loops over agent
    pairs) and TorchRL's generic step bookkeeping (``step_mdp``, ``maybe_reset``), which this
    class leaves alone.

    Args:
        env: an mpe2 ``simple_spread_v3.parallel_env(...)`` (``continuous_actions=False``).
        lean: use the fast path where possible (see above). Defaults to ``True``.
        **kwargs: passed on to :class:`~torchrl.envs.PettingZooWrapper` (``seed``, ``device``,
            ``categorical_actions``, ...).

    Examples:
        >>> from mpe2 import simple_spread_v3
        >>> env = SimpleSpreadEnv(simple_spread_v3.parallel_env(N=3), seed=0)
        >>> env.group, env.n_agents, env.n_actions, env.lean
        ('agent', 3, 5, True)
        >>> td = env.rollout(3)
        >>> td["next", env.group, "observation"].shape
        torch.Size([3, 3, 18])
    """

    def __init__(self, env=None, *, lean: bool = True, **kwargs):
        if not isinstance(lean, bool):
            raise TypeError(f"lean must be a bool, got {type(lean).__name__}")
        # Set before the base __init__, which builds specs and resets the env through our methods.
        self._lean_requested = lean
        self._lean = False
        super().__init__(env=env, **kwargs)

    # ------------------------------------------------------------------ construction
    def _check_kwargs(self, kwargs: dict):
        super()._check_kwargs(kwargs)
        import pettingzoo
        from mpe2.simple_spread.simple_spread import Scenario

        env = kwargs["env"]
        if not isinstance(env, pettingzoo.utils.env.ParallelEnv):
            raise TypeError(
                "SimpleSpreadEnv wraps a parallel env (mpe2.simple_spread_v3.parallel_env(...)), "
                f"got {type(env).__name__}"
            )
        scenario = getattr(env.unwrapped, "scenario", None)
        if not isinstance(scenario, Scenario):
            raise TypeError(
                "SimpleSpreadEnv needs an mpe2 simple_spread env, got one whose scenario is "
                f"{type(scenario).__name__}"
            )
        if getattr(env.unwrapped, "continuous_actions", False):
            raise ValueError("SimpleSpreadEnv needs discrete actions (continuous_actions=False)")
        if scenario.num_agent_neighbors is not None or scenario.num_landmark_neighbors is not None:
            # Partial observability reorders the blocks by distance: ObservationLayout (and the
            # experiments built on it) assume the full, index-ordered observation.
            raise ValueError(
                "SimpleSpreadEnv supports full observability only; got num_agent_neighbors="
                f"{scenario.num_agent_neighbors}, num_landmark_neighbors="
                f"{scenario.num_landmark_neighbors}"
            )

    def _make_specs(self, env) -> None:
        super()._make_specs(env)
        if len(self.group_map) != 1:
            raise ValueError(
                "SimpleSpreadEnv keeps all agents in one group; got group_map with groups "
                f"{list(self.group_map)}"
            )

    def _init_env(self):
        super()._init_env()  # stock: resets once, adds info/state specs, caches zero outputs
        group = next(iter(self.group_map))
        self._group = group
        self._agent_names = list(self.group_map[group])
        self._n_agents = len(self._agent_names)
        self._n_actions = int(self.full_action_spec[group, "action"].space.n)
        self._action_key = (group, "action")
        self._set_lean_batch(self.batch_size)
        raw = self._env.unwrapped
        self._raw = raw
        # Agent i's "other agents" in observation order: j = 0..N-1 skipping i.
        n = self._n_agents
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.intp)
        self._layout = ObservationLayout(n, len(raw.world.landmarks), raw.world.dim_c)
        self._lean = (
            self._lean_requested
            and self.parallel
            and self.categorical_actions
            and not self.use_mask
            and not self.return_state
            and self.done_on_any
            and not any(self.has_action_mask.values())
            and "info" not in self.observation_spec[group].keys()
            and [a.name for a in raw.world.agents] == self._agent_names
            and self._layout.obs_dim == self.observation_spec[group, "observation"].shape[-1]
            and _aec_chain_is_plain(self._env)
        )

    # ------------------------------------------------------------------ public properties
    @property
    def lean(self) -> bool:
        """Whether the lean step/reset path is active (see the class docstring)."""
        return self._lean

    @property
    def pettingzoo_env(self):
        """The wrapped PettingZoo parallel env."""
        return self._env

    @property
    def world(self):
        """The mpe2 ``World`` (``pettingzoo_env.unwrapped.world``): live entity states."""
        return self._raw.world

    # ------------------------------------------------------------------ lean internals
    def _observations(self) -> torch.Tensor:
        """All agents' observations ``[N, obs_dim]`` (float32), as mpe2's ``observe`` computes them.

        mpe2 concatenates float64 arrays (differences ``entity - self``) and casts to float32; the
        same float64 differences cast once give identical values. The tensor is allocated by
        torch and filled through a numpy view: torch's allocations are 64-byte aligned, numpy's
        are not always, and an unaligned input makes the policy's first matmul measurably slower.
        """
        obs = torch.empty((self._n_agents, self._layout.obs_dim), dtype=torch.float32)
        self._write_observations(obs.numpy())
        return obs

    def _write_observations(self, out: np.ndarray) -> None:
        """Write all agents' observations into ``out``, a float32 ``[N, obs_dim]`` array (view)."""
        world = self._raw.world
        layout = self._layout
        pos = np.array([a.state.p_pos for a in world.agents], dtype=np.float64)
        vel = np.array([a.state.p_vel for a in world.agents], dtype=np.float64)
        out[:, layout.velocity] = vel
        out[:, layout.position] = pos
        if layout.n_landmarks:
            lm = np.array([lm.state.p_pos for lm in world.landmarks], dtype=np.float64)
            out[:, layout.landmarks] = (lm[None, :, :] - pos[:, None, :]).reshape(
                self._n_agents, -1
            )
        others = self._others
        out[:, layout.other_agents] = (pos[others] - pos[:, None, :]).reshape(self._n_agents, -1)
        if layout.dim_c:
            comm = np.array([a.state.c for a in world.agents], dtype=np.float64)
            out[:, layout.communication] = comm[others].reshape(self._n_agents, -1)

    def _reset_output(self, obs: torch.Tensor) -> TensorDictBase:
        """The tensordict the stock ``_reset`` returns: observations and all-False done flags."""
        n = self._n_agents
        group = {"observation": obs}
        root = {}
        for key in ("done", "terminated", "truncated"):
            group[key] = torch.zeros((n, 1), dtype=torch.bool)
            root[key] = torch.zeros(1, dtype=torch.bool)
        return self._output(group, root)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if not self._lean:
            return super()._reset(tensordict, **kwargs)
        if tensordict is not None:
            _reset = tensordict.get("_reset", None)
            if _reset is not None and not _reset.all():
                raise RuntimeError(
                    f"An attempt to call {type(self)}._reset was made when no reset signal could "
                    f"be found. Expected '_reset' entry to be `tensor(True)` or `None` but got "
                    f"`{_reset}`."
                )
        self._reset_pettingzoo(**kwargs)
        return self._reset_output(self._observations())

    def _reset_pettingzoo(self, **kwargs) -> None:
        """Reset the PettingZoo env, first noting its spawn RNG's state (see :meth:`spawn_rng_state`)."""
        self._note_spawn_state(kwargs)
        # The parallel wrapper's reset (once an episode) keeps PettingZoo's own bookkeeping.
        self._env.reset(**kwargs)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self._lean:
            return super()._step(tensordict)
        actions = self._checked_actions(tensordict)
        n = self._n_agents
        obs = torch.empty((n, self._layout.obs_dim), dtype=torch.float32)
        reward = torch.empty((n, 1), dtype=torch.float32)
        ended = self._advance(actions, obs.numpy(), reward.numpy()[:, 0])
        if ended is not None:
            terminated, truncated = ended
            any_term, any_trunc = any(terminated), any(truncated)
            term_t = torch.tensor(terminated, dtype=torch.bool).view(n, 1)
            trunc_t = torch.tensor(truncated, dtype=torch.bool).view(n, 1)
            done_t = term_t | trunc_t
        else:
            any_term = any_trunc = False
            term_t = torch.zeros((n, 1), dtype=torch.bool)
            trunc_t = torch.zeros((n, 1), dtype=torch.bool)
            done_t = torch.zeros((n, 1), dtype=torch.bool)

        # done_on_any (the parallel default): the env is done when any agent is.
        return self._output(
            {
                "observation": obs,
                "reward": reward,
                "done": done_t,
                "terminated": term_t,
                "truncated": trunc_t,
            },
            {
                "done": torch.tensor([any_term or any_trunc]),
                "terminated": torch.tensor([any_term]),
                "truncated": torch.tensor([any_trunc]),
            },
        )

    def _advance(
        self, actions: list[int], obs_out: np.ndarray, reward_out: np.ndarray
    ) -> tuple[list[bool], list[bool]] | None:
        """One lean joint step with validated ``actions`` (one int per agent, index order).

        Writes the observations into ``obs_out`` (float32 ``[N, obs_dim]``) and the rewards into
        ``reward_out`` (float32 ``[N]``), both views the caller owns. Returns ``None`` while the
        episode goes on, else the per-agent ``(terminated, truncated)`` lists of its last step.
        Shared by :meth:`_step` and :class:`BatchedSimpleSpreadEnv`.
        """
        raw = self._raw
        if len(raw.agents) != self._n_agents:
            # The stock wrapper fails here too (it would need use_mask=True for dead agents).
            raise ValueError(
                "Dead agents found in the environment, you need to set use_mask=True to allow "
                "this (step called after the episode ended without a reset?)."
            )
        # What aec_to_parallel_wrapper.step does, minus last() and the wrappers' attribute
        # forwarding: one AEC step per agent; the world moves on the last one.
        for a in actions:
            raw.step(a)
        names = self._agent_names
        # The parallel wrapper sums each agent's reward over the N sub-steps; mpe2 clears rewards
        # to 0 after every sub-step but the last, so the sum is `0 + reward`. Assigning the
        # floats casts them to float32 as torch.tensor(r, dtype=float32) does.
        rewards = raw.rewards
        reward_out[:] = [0 + rewards[a] for a in names]
        terms = raw.terminations
        truncs = raw.truncations
        terminated = [terms[a] for a in names]
        truncated = [truncs[a] for a in names]
        self._write_observations(obs_out)
        ended = any(terminated) or any(truncated)
        if ended:
            # End of episode: replay the parallel wrapper's removal of dead agents.
            while raw.agents and (
                raw.terminations[raw.agent_selection] or raw.truncations[raw.agent_selection]
            ):
                raw.step(None)
        self._env.agents = raw.agents
        return (terminated, truncated) if ended else None

    def rand_action(self, tensordict: TensorDictBase | None = None):
        """Random categorical actions (same draws from torch's RNG as the stock wrapper).

        Examples:
            >>> from torchrl_actor_attn import make_simple_spread_env
            >>> env = make_simple_spread_env(seed=0)
            >>> env.rand_action(env.reset())[env.group, "action"].shape
            torch.Size([3])
        """
        if not self._lean or (tensordict is not None and self._group not in tensordict.keys()):
            return super().rand_action(tensordict)
        return self._lean_rand_action(tensordict)

    # ------------------------------------------------------------------ scene control
    def _check_positions(self, value, name: str, rows: int) -> np.ndarray:
        if isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy()
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError) as err:
            raise TypeError(
                f"{name} must be an array-like of floats, got {type(value).__name__}"
            ) from err
        if arr.shape != (rows, _DIM_P):
            raise ValueError(f"{name} must have shape ({rows}, {_DIM_P}), got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} must be finite, got {arr.tolist()}")
        return arr

    def set_state(
        self,
        agent_pos: Sequence | np.ndarray | torch.Tensor,
        landmark_pos: Sequence | np.ndarray | torch.Tensor,
        agent_vel: Sequence | np.ndarray | torch.Tensor | None = None,
        *,
        reset: bool = True,
    ) -> TensorDictBase:
        """Place agents and landmarks and return the tensordict :meth:`reset` would return.

        Args:
            agent_pos: ``[n_agents, 2]`` agent positions (mpe2 spawns them in ``[-1, 1]^2``).
            landmark_pos: ``[n_landmarks, 2]`` landmark positions.
            agent_vel: ``[n_agents, 2]`` agent velocities. Defaults to zeros (as after a reset).
            reset: start a new episode first (``reset()``: step counter back to 0, all agents
                alive; it advances the env's RNG like any reset). With ``False`` the entities are
                moved within the running episode, whose step counter is kept.

        Returns:
            a reset-style tensordict (observations recomputed from the new state, done flags
            False), to be fed to a policy and :meth:`step` like :meth:`reset`'s output.

        Examples:
            >>> from torchrl_actor_attn import make_simple_spread_env
            >>> env = make_simple_spread_env(n_agents=2, seed=0)
            >>> td = env.set_state([[0.0, 0.0], [0.5, 0.0]], [[0.0, 0.5], [-0.5, 0.0]])
            >>> td["agent", "observation"][0, 4:8]  # agent 0 sees the landmarks relative to itself
            tensor([ 0.0000,  0.5000, -0.5000,  0.0000])
        """
        n, n_lm = self._n_agents, self._layout.n_landmarks
        agent_pos = self._check_positions(agent_pos, "agent_pos", n)
        landmark_pos = self._check_positions(landmark_pos, "landmark_pos", n_lm)
        if agent_vel is None:
            agent_vel = np.zeros((n, _DIM_P))
        else:
            agent_vel = self._check_positions(agent_vel, "agent_vel", n)
        if not isinstance(reset, bool):
            raise TypeError(f"reset must be a bool, got {type(reset).__name__}")
        if reset:
            self.reset()
        elif len(self._raw.agents) != n:
            raise ValueError("set_state(reset=False) needs a running episode: call reset() first")
        world = self._raw.world
        for i, agent in enumerate(world.agents):
            agent.state.p_pos = agent_pos[i].copy()
            agent.state.p_vel = agent_vel[i].copy()
        for k, landmark in enumerate(world.landmarks):
            landmark.state.p_pos = landmark_pos[k].copy()
            landmark.state.p_vel = np.zeros(_DIM_P)
        # mpe2 fixes the rendering zoom at reset from the spawn positions; do the same here.
        all_pos = np.concatenate([agent_pos, landmark_pos])
        self._raw.original_cam_range = np.max(np.abs(all_pos))
        if self._lean:
            tensordict = self._reset_output(self._observations())
        else:
            tensordict = self.cached_reset_output_zero.clone()
            obs_spec = self.observation_spec[self._group, "observation"]
            obs = np.stack([self._raw.observe(a) for a in self._agent_names])
            tensordict.set((self._group, "observation"), obs_spec.encode(obs))
        return self._reset_proc_data(None, tensordict)

    def render_rgb(self) -> np.ndarray:
        """The current frame as a ``[700, 700, 3]`` uint8 array (needs ``render=True``).

        Examples:
            >>> from torchrl_actor_attn import make_simple_spread_env
            >>> env = make_simple_spread_env(render=True, seed=0)
            >>> env.render_rgb().shape
            (700, 700, 3)
        """
        if self._raw.render_mode != "rgb_array":
            raise RuntimeError(
                "render_rgb() needs an env created with render=True (render_mode='rgb_array'), "
                f"this one has render_mode={self._raw.render_mode!r}"
            )
        return self._env.render()


