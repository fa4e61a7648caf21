"""Where each part of an agent's observation lives in mpe2 ``simple_spread``: :class:`ObservationLayout`."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._validation import check_int
from .entities import EntityLayout, Field, Token

__all__ = ["ObservationLayout"]

_DIM_P = 2  # mpe2 world.dim_p (positions and velocities are 2-D)
_DIM_C = 2  # simple_spread sets world.dim_c = 2; agents are silent, so the channel is all zeros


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
        >>> import torch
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
        n = check_int(self.n_agents, "n_agents", 1)
        n_lm = n if self.n_landmarks is None else check_int(self.n_landmarks, "n_landmarks", 0)
        dim_c = check_int(self.dim_c, "dim_c", 0)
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
        agent = check_int(agent, "agent", 0, self.n_agents - 1)
        return [j for j in range(self.n_agents) if j != agent]

    def other_agent_slice(self, agent: int, other: int) -> slice:
        """Slice of ``agent``'s observation holding ``other``'s position relative to ``agent``.

        Examples:
            >>> ObservationLayout(3).other_agent_slice(0, 2)
            slice(12, 14, None)
        """
        other = check_int(other, "other", 0, self.n_agents - 1)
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
        landmark = check_int(landmark, "landmark", 0, self.n_landmarks - 1)
        start = self.landmarks.start + _DIM_P * landmark
        return slice(start, start + _DIM_P)

    def entities(self):
        """This layout as typed entity slots (:class:`~torchrl_actor_attn.envs.entities.EntityLayout`):
        the self token (velocity, position), the landmarks, then the other agents (position and message).

        Example:
            >>> [t.kind for t in ObservationLayout(2).entities().tokens]
            ['self', 'landmark', 'landmark', 'agent']
        """
        tokens = [Token("self", ("self",), (Field("vel", self.velocity.start, _DIM_P), Field("pos", self.position.start, _DIM_P)))]
        tokens += [Token("landmark", ("landmark", k), (Field("rel_pos", self.landmark_slice(k).start, _DIM_P),))
                   for k in range(self.n_landmarks)]
        for j in range(self.n_agents - 1):
            fields = [Field("rel_pos", self.other_agents.start + _DIM_P * j, _DIM_P)]
            if self.dim_c:
                fields.append(Field("comm", self.communication.start + self.dim_c * j, self.dim_c))
            tokens.append(Token("agent", ("other", j), tuple(fields)))
        return EntityLayout(self.n_agents, self.obs_dim, tuple(tokens))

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


