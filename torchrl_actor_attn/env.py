"""The mpe2 ``simple_spread`` task as a lean TorchRL environment.

TorchRL's ``PettingZooEnv(task="simple_spread_v3")`` cannot find the task since PettingZoo moved
MPE into the ``mpe2`` package, so this module builds ``mpe2.simple_spread_v3.parallel_env`` and
wraps it with :class:`SimpleSpreadEnv`, a subclass of :class:`torchrl.envs.PettingZooWrapper`.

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

import dataclasses
import numbers
from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase, PettingZooWrapper

__all__ = [
    "BatchedSimpleSpreadEnv",
    "ObservationLayout",
    "SimpleSpreadEnv",
    "make_simple_spread_env",
]

_DIM_P = 2  # mpe2 world.dim_p (positions and velocities are 2-D)
_DIM_C = 2  # simple_spread sets world.dim_c = 2; agents are silent, so the channel is all zeros
MIN_AGENTS = 2
MAX_AGENTS = 10


def _check_int(value, name: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    value = int(value)
    if value < low or (high is not None and value > high):
        bounds = f"in [{low}, {high}]" if high is not None else f">= {low}"
        raise ValueError(f"{name} must be {bounds}, got {value}")
    return value


@dataclasses.dataclass(frozen=True)
class ObservationLayout:
    """Where each part of an agent's observation lives in mpe2 ``simple_spread``.

    Agent ``i`` observes ``[own velocity (2), own position (2), landmark_k - own position for every
    landmark k (2 each), agent_j - own position for every other agent j in index order, skipping
    i (2 each), communication of every other agent (dim_c each, always zero: agents are silent)]``.
    The slices index the last dimension of an observation, so they work on ``[*batch, obs_dim]``
    and ``[*batch, n_agents, obs_dim]`` tensors or arrays alike.

    Args:
        n_agents: number of agents ``N``.
        n_landmarks: number of landmarks (``simple_spread`` uses ``N``). Defaults to ``n_agents``.
        dim_c: size of the communication channel of one agent. Defaults to 2 (mpe2's value).

    Attributes:
        obs_dim: length of one agent's observation (``6 N`` for ``simple_spread``).
        velocity, position, landmarks, other_agents, communication: slices into it.

    Examples:
        >>> layout = ObservationLayout(3)
        >>> layout.obs_dim, layout.landmarks, layout.other_agents
        (18, slice(4, 10, None), slice(10, 14, None))
        >>> layout.other_agent_index(1)
        [0, 2]
        >>> obs = torch.arange(18.0)
        >>> layout.split(obs)["other_agents"]  # one row per other agent: its position minus own
        tensor([[10., 11.],
                [12., 13.]])
    """

    n_agents: int
    n_landmarks: int | None = None
    dim_c: int = _DIM_C
    obs_dim: int = dataclasses.field(init=False)
    velocity: slice = dataclasses.field(init=False)
    position: slice = dataclasses.field(init=False)
    landmarks: slice = dataclasses.field(init=False)
    other_agents: slice = dataclasses.field(init=False)
    communication: slice = dataclasses.field(init=False)

    def __post_init__(self):
        n = _check_int(self.n_agents, "n_agents", 1)
        n_lm = n if self.n_landmarks is None else _check_int(self.n_landmarks, "n_landmarks", 0)
        dim_c = _check_int(self.dim_c, "dim_c", 0)
        bounds = np.cumsum([0, _DIM_P, _DIM_P, _DIM_P * n_lm, _DIM_P * (n - 1), dim_c * (n - 1)])
        sets = {
            "n_agents": n,
            "n_landmarks": n_lm,
            "dim_c": dim_c,
            "obs_dim": int(bounds[-1]),
        }
        names = ("velocity", "position", "landmarks", "other_agents", "communication")
        for name, start, stop in zip(names, bounds[:-1], bounds[1:]):
            sets[name] = slice(int(start), int(stop))
        for name, value in sets.items():  # frozen dataclass: bypass __setattr__ once, here
            object.__setattr__(self, name, value)

    def other_agent_index(self, agent: int) -> list[int]:
        """Indices of the agents in the order they appear in ``agent``'s ``other_agents`` block.

        Examples:
            >>> ObservationLayout(4).other_agent_index(2)
            [0, 1, 3]
        """
        agent = _check_int(agent, "agent", 0, self.n_agents - 1)
        return [j for j in range(self.n_agents) if j != agent]

    def other_agent_slice(self, agent: int, other: int) -> slice:
        """Slice of ``agent``'s observation holding ``other``'s position relative to ``agent``.

        Examples:
            >>> ObservationLayout(3).other_agent_slice(0, 2)
            slice(12, 14, None)
        """
        other = _check_int(other, "other", 0, self.n_agents - 1)
        slot = self.other_agent_index(agent).index(other) if other != agent else None
        if slot is None:
            raise ValueError(f"an agent does not observe itself among others (agent={agent})")
        start = self.other_agents.start + _DIM_P * slot
        return slice(start, start + _DIM_P)

    def landmark_slice(self, landmark: int) -> slice:
        """Slice of an observation holding ``landmark``'s position relative to the observer.

        Examples:
            >>> ObservationLayout(3).landmark_slice(1)
            slice(6, 8, None)
        """
        landmark = _check_int(landmark, "landmark", 0, self.n_landmarks - 1)
        start = self.landmarks.start + _DIM_P * landmark
        return slice(start, start + _DIM_P)

    def split(self, obs):
        """Split observations ``[..., obs_dim]`` (tensor or array) into named, reshaped parts.

        Returns:
            dict with ``velocity`` and ``position`` ``[..., 2]``, ``landmarks`` ``[..., n_landmarks,
            2]``, ``other_agents`` ``[..., n_agents - 1, 2]`` (in :meth:`other_agent_index` order)
            and ``communication`` ``[..., n_agents - 1, dim_c]``. These are views, not copies.
        """
        if obs.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation's last dimension must be obs_dim={self.obs_dim}, "
                f"got shape {tuple(obs.shape)}"
            )
        lead = tuple(obs.shape[:-1])
        n_other = self.n_agents - 1
        return {
            "velocity": obs[..., self.velocity],
            "position": obs[..., self.position],
            "landmarks": obs[..., self.landmarks].reshape(*lead, self.n_landmarks, _DIM_P),
            "other_agents": obs[..., self.other_agents].reshape(*lead, n_other, _DIM_P),
            "communication": obs[..., self.communication].reshape(*lead, n_other, self.dim_c),
        }


def _aec_chain_is_plain(parallel_env) -> bool:
    """Whether ``parallel_env`` is PettingZoo's stock AEC-to-parallel conversion of mpe2's env.

    The lean step drives the raw mpe2 env directly, which is only equivalent when nothing but
    PettingZoo's checking wrappers sits in between (``simple_spread_v3.parallel_env()`` builds
    exactly ``aec_to_parallel_wrapper(OrderEnforcing(AssertOutOfBounds(raw_env)))``).
    """
    from mpe2._mpe_utils.simple_env import SimpleEnv
    from pettingzoo.utils.conversions import aec_to_parallel_wrapper
    from pettingzoo.utils.wrappers import AssertOutOfBoundsWrapper, OrderEnforcingWrapper

    if type(parallel_env) is not aec_to_parallel_wrapper:
        return False
    env = parallel_env.aec_env
    while type(env) in (OrderEnforcingWrapper, AssertOutOfBoundsWrapper):
        env = env.env
    return isinstance(env, SimpleEnv)


class _TaskInfo:
    """Read-only facts about the task shared by the single and the batched env; each sets
    ``_group``, ``_agent_names``, ``_n_agents``, ``_n_actions`` and ``_layout``."""

    @property
    def group(self) -> str:
        """Name of the agents' group in the tensordicts (``"agent"``)."""
        return self._group

    @property
    def agent_names(self) -> list[str]:
        """PettingZoo agent names in group (index) order."""
        return list(self._agent_names)

    @property
    def n_agents(self) -> int:
        """Number of agents ``N`` (in every sub-env of a batched env)."""
        return self._n_agents

    @property
    def n_actions(self) -> int:
        """Number of discrete actions per agent (5)."""
        return self._n_actions

    @property
    def observation_layout(self) -> ObservationLayout:
        """The :class:`ObservationLayout` of the per-agent observations."""
        return self._layout


class SimpleSpreadEnv(PettingZooWrapper, _TaskInfo):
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
            group_entries, batch_size=torch.Size([self._n_agents]), device=device
        )
        return TensorDict._new_unsafe(root_entries, batch_size=torch.Size([]), device=device)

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
        # The parallel wrapper's reset (once an episode) keeps PettingZoo's own bookkeeping.
        self._env.reset(**kwargs)
        return self._reset_output(self._observations())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not self._lean:
            return super()._step(tensordict)
        action = tensordict.get(self._action_key, None)
        if not isinstance(action, torch.Tensor):
            raise ValueError(
                f"the input tensordict needs an action tensor at {self._action_key!r}, "
                f"got {type(action).__name__}"
            )
        n = self._n_agents
        if action.shape != (n,):
            raise ValueError(
                f"expected categorical actions of shape ({n},) at {self._action_key}, "
                f"got {tuple(action.shape)}"
            )
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"actions must be integer indices, got dtype {action.dtype}")
        actions = action.tolist()
        if min(actions) < 0 or max(actions) >= self._n_actions:
            raise ValueError(f"actions must be in [0, {self._n_actions}), got {actions}")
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

    def _step_proc_data(self, next_tensordict_out):
        # The lean _step already returns complete, correctly shaped entries.
        if self._lean and not self.run_type_checks:
            return next_tensordict_out
        return super()._step_proc_data(next_tensordict_out)

    def rand_action(self, tensordict: TensorDictBase | None = None):
        """Random categorical actions (same draws from torch's RNG as the stock wrapper).

        Examples:
            >>> env = make_simple_spread_env(seed=0)
            >>> env.rand_action(env.reset())[env.group, "action"].shape
            torch.Size([3])
        """
        if not self._lean or (tensordict is not None and self._group not in tensordict.keys()):
            return super().rand_action(tensordict)
        action = torch.randint(
            0, self._n_actions, (self._n_agents,), device=self.device, dtype=torch.int64
        )
        if tensordict is None:
            return self._output({"action": action}, {})
        tensordict.set(self._action_key, action)
        return tensordict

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


class BatchedSimpleSpreadEnv(EnvBase, _TaskInfo):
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

    def _output(self, group_entries: dict, root_entries: dict) -> TensorDictBase:
        device = self.device
        if device is not None and device.type != "cpu":
            group_entries = {k: v.to(device) for k, v in group_entries.items()}
            root_entries = {k: v.to(device) for k, v in root_entries.items()}
        root_entries[self._group] = TensorDict._new_unsafe(
            group_entries, batch_size=torch.Size([self._n_envs, self._n_agents]), device=device
        )
        return TensorDict._new_unsafe(
            root_entries, batch_size=torch.Size([self._n_envs]), device=device
        )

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
                env._env.reset(**kwargs)  # as SimpleSpreadEnv's lean _reset does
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
        action = tensordict.get(self._action_key, None)
        if not isinstance(action, torch.Tensor):
            raise ValueError(
                f"the input tensordict needs an action tensor at {self._action_key!r}, "
                f"got {type(action).__name__}"
            )
        n_envs, n = self._n_envs, self._n_agents
        if action.shape != (n_envs, n):
            raise ValueError(
                f"expected categorical actions of shape ({n_envs}, {n}) at {self._action_key}, "
                f"got {tuple(action.shape)}"
            )
        if action.is_floating_point() or action.dtype == torch.bool:
            raise TypeError(f"actions must be integer indices, got dtype {action.dtype}")
        rows = action.tolist()
        if min(map(min, rows)) < 0 or max(map(max, rows)) >= self._n_actions:
            raise ValueError(f"actions must be in [0, {self._n_actions}), got {rows}")
        obs = torch.empty((n_envs, n, self._layout.obs_dim), dtype=torch.float32)
        reward = torch.empty((n_envs, n, 1), dtype=torch.float32)
        obs_np, reward_np = obs.numpy(), reward.numpy()
        term = torch.zeros((n_envs, n, 1), dtype=torch.bool)
        trunc = torch.zeros((n_envs, n, 1), dtype=torch.bool)
        any_ended = False
        for k, (env, actions) in enumerate(zip(self._envs, rows)):
            ended = env._advance(actions, obs_np[k], reward_np[k, :, 0])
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

    def _step_proc_data(self, next_tensordict_out):
        # _step already returns complete, correctly shaped entries.
        if not self.run_type_checks:
            return next_tensordict_out
        return super()._step_proc_data(next_tensordict_out)

    def rand_action(self, tensordict: TensorDictBase | None = None):
        """Random categorical actions ``[E, N]`` (uniform, from torch's RNG)."""
        action = torch.randint(
            0, self._n_actions, (self._n_envs, self._n_agents), device=self.device
        )
        if tensordict is None:
            return self._output({"action": action}, {})
        tensordict.set(self._action_key, action)
        return tensordict

    def close(self, *, raise_if_closed: bool = True):
        for env in self._envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)


def make_simple_spread_env(
    n_agents: int = 3,
    max_cycles: int = 25,
    local_ratio: float = 0.5,
    seed: int | None = None,
    render: bool = False,
    device: torch.device | str | None = "cpu",
    lean: bool = True,
    num_envs: int | None = None,
    **kwargs,
) -> SimpleSpreadEnv | BatchedSimpleSpreadEnv:
    """Build mpe2 ``simple_spread`` (N agents, N landmarks, discrete actions) for TorchRL.

    Picklable as a factory (``functools.partial(make_simple_spread_env, n_agents=3)``), e.g. for
    multi-process collectors.

    Args:
        n_agents: number of agents and landmarks, an int in [2, 10].
        max_cycles: episode length in steps (episodes end by truncation), >= 1.
        local_ratio: weight of the local (collision) reward, in [0, 1]; the global
            (landmark-coverage) reward gets ``1 - local_ratio``.
        seed: seeds the env (``env.set_seed(seed)``); ``None`` leaves it unseeded.
        render: create with ``render_mode="rgb_array"`` so that :meth:`SimpleSpreadEnv.render_rgb`
            works.
        device: device of the output tensors (``None``: no device, like the stock wrapper's
            default; tensors then live on the CPU).
        lean: use :class:`SimpleSpreadEnv`'s fast path (same outputs as the stock wrapper).
            ``False`` runs the stock :class:`~torchrl.envs.PettingZooWrapper` code.
        num_envs: ``None`` (the default) builds one :class:`SimpleSpreadEnv` (batch size
            ``[]``). An int ``E >= 1`` builds a :class:`BatchedSimpleSpreadEnv` of ``E`` such envs
            (batch size ``[E]``; needs ``lean=True`` and ``render=False``), sub-env ``k`` seeded
            with ``seed + k``: each sub-env is exactly ``make_simple_spread_env(..., seed=seed + k)``.
        **kwargs: extra keyword arguments of ``mpe2.simple_spread_v3.parallel_env``
            (e.g. ``dynamic_rescaling``, ``terminate_on_success``). Partial observability
            (``num_agent_neighbors``/``num_landmark_neighbors``) is not supported.

    Examples:
        >>> env = make_simple_spread_env(n_agents=3, seed=0)
        >>> td = env.rollout(25, break_when_any_done=False)
        >>> td["next", "agent", "reward"].shape, bool(td["next", "truncated"][-1])
        (torch.Size([25, 3, 1]), True)
    """
    n_agents = _check_int(n_agents, "n_agents", MIN_AGENTS, MAX_AGENTS)
    max_cycles = _check_int(max_cycles, "max_cycles", 1)
    if isinstance(local_ratio, bool) or not isinstance(local_ratio, numbers.Real):
        raise ValueError(f"local_ratio must be a number in [0, 1], got {local_ratio!r}")
    if not 0.0 <= float(local_ratio) <= 1.0:
        raise ValueError(f"local_ratio must be in [0, 1], got {local_ratio}")
    if seed is not None:
        seed = _check_int(seed, "seed", 0)
    if not isinstance(render, bool):
        raise TypeError(f"render must be a bool, got {type(render).__name__}")
    if num_envs is not None:
        num_envs = _check_int(num_envs, "num_envs", 1)
        if not lean:
            raise ValueError("num_envs needs lean=True (sub-envs are stepped with the lean code)")
        if render:
            raise ValueError("num_envs does not support render=True")
    for reserved in ("N", "continuous_actions", "render_mode"):
        if reserved in kwargs:
            raise ValueError(f"{reserved!r} is set by make_simple_spread_env; pass it differently")
    if num_envs is not None:
        env = BatchedSimpleSpreadEnv(
            [
                make_simple_spread_env(
                    n_agents, max_cycles, local_ratio, None, render, device, lean, **kwargs
                )
                for _ in range(num_envs)
            ]
        )
        if seed is not None:
            env.set_seed(seed)  # sub-env k: seed + k
        return env
    from mpe2 import simple_spread_v3

    pz_env = simple_spread_v3.parallel_env(
        N=n_agents,
        local_ratio=float(local_ratio),
        max_cycles=max_cycles,
        continuous_actions=False,
        render_mode="rgb_array" if render else None,
        **kwargs,
    )
    env = SimpleSpreadEnv(
        pz_env, lean=lean, use_mask=False, categorical_actions=True, device=device
    )
    if seed is not None:
        env.set_seed(seed)
    return env
