"""Rule-based simple_spread policies (random, no-op, nearest landmark, k-th nearest at the start, optimal assignment) as TorchRL modules.

Every policy here is a :class:`~tensordict.nn.TensorDictModule` that reads
``(group, "observation")`` of shape ``[*B, n_agents, obs_dim]`` and writes integer actions
``(group, "action")`` of shape ``[*B, n_agents]``, for any batch shape and any number of agents,
so that it drops into ``env.rollout``, collectors and :func:`torchrl_actor_attn.evaluation.evaluate`
like a learned policy. The inner computation is a plain :class:`torch.nn.Module` on tensors.

The goal-seeking controllers read the standard mpe2 ``simple_spread`` observation (full
observability): ``[0:2]`` own velocity, ``[2:4]`` own position, ``[4:4+2L]`` the ``L`` landmarks
relative to the agent (same landmark order for every agent), then the other agents' relative
positions and the (always zero) communication channel, so ``obs_dim = 4 * n_agents + 2 * L``.
Pass ``layout=env.observation_layout`` (any object with ``velocity`` and ``landmarks`` slices) to
override the inferred layout.

**Steering on mpe2 physics.** An mpe2 step updates ``p <- p + dt * v`` *before*
``v <- (1 - damping) * v + (accel * dt / mass) * u`` (``dt = 0.1``, ``damping = 0.25``,
``accel = 5``, ``mass = 1``; ``u`` a unit vector along one axis, or zero for the no-op), so an
action first moves the agent one step later. A "full thrust along the larger axis" rule therefore
overshoots its target. The default controller (``braking=True``) picks,
among the 5 actions, the one whose *two-step lookahead* position ``p + dt * v + dt * v'(u)`` is
closest to the target. This brakes on its own (counter-thrust when the agent would overshoot),
settles without oscillating, and chooses the no-op once the target is within
``accel * dt**2 / (2 * mass) = 0.025`` on each axis of the no-op lookahead position (a dead band
that follows from the physics, no tolerance to tune). In single-agent trials during development
(random start/target pairs, mpe2 physics) it ended close to an exhaustive three-step plan, and
longer "stopping point" lookaheads did worse. ``braking=False`` gives the naive rule: thrust along
the axis with the larger ``|dx|``/``|dy|``, no-op within ``tolerance``. What the lookahead buys
on simple_spread, for :class:`NearestLandmarkPolicy` and :class:`AssignmentPolicy`, is measured by
``benchmarks/reference_policies.py``: see ``results/reference_policies.json`` and the README's
reference-controllers table (the ``naive steering`` rows).
"""

from __future__ import annotations

import itertools

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn

from .._validation import check_positive

__all__ = [
    "AssignmentPolicy",
    "NearestLandmarkPolicy",
    "NoOpPolicy",
    "RandomPolicy",
    "RankedLandmarkPolicy",
    "RoverTowerOracle",
    "TargetAgentPolicy",
    "reference_policy",
    "steer",
]

#: Movement of each discrete mpe2 action: 0 no-op, 1 -x, 2 +x, 3 -y, 4 +y.
ACTION_DIRECTIONS = ((0.0, 0.0), (-1.0, 0.0), (1.0, 0.0), (0.0, -1.0), (0.0, 1.0))
N_ACTIONS = 5


def _keys(group: str, in_key: NestedKey | None, out_key: NestedKey | None) -> tuple:
    if not isinstance(group, str) or not group:
        raise TypeError(f"group must be a non-empty str, got {group!r}")
    return (in_key if in_key is not None else (group, "observation"),
            out_key if out_key is not None else (group, "action"))


def _check_observation(obs: torch.Tensor, owner: str) -> None:
    if not isinstance(obs, torch.Tensor):
        raise TypeError(f"{owner}: observation must be a tensor, got {type(obs).__name__}")
    if not obs.is_floating_point():
        raise TypeError(f"{owner}: observation must be floating point, got {obs.dtype}")
    if obs.dim() < 2:
        raise ValueError(
            f"{owner}: observation must have shape [*batch, n_agents, obs_dim], got {tuple(obs.shape)}"
        )


class _Layout:
    """Slices of velocity and landmarks in one observation (inferred or user-provided)."""

    def __init__(self, layout=None):
        if layout is not None:
            for name in ("velocity", "landmarks"):
                if not isinstance(getattr(layout, name, None), slice):
                    raise TypeError(f"layout must have a slice attribute {name!r}, got {layout!r}")
        self.layout = layout

    def split(self, obs: torch.Tensor, owner: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``velocity [*B, N, 2]`` and relative landmarks ``[*B, N, L, 2]``."""
        _check_observation(obs, owner)
        n_agents, obs_dim = obs.shape[-2], obs.shape[-1]
        if self.layout is not None:
            vel_slice, lm_slice = self.layout.velocity, self.layout.landmarks
        else:
            n_lm2 = obs_dim - 4 * n_agents
            if n_lm2 < 2 or n_lm2 % 2:
                raise ValueError(
                    f"{owner}: cannot infer the simple_spread layout from obs_dim={obs_dim} with "
                    f"n_agents={n_agents} (expected 4 * n_agents + 2 * n_landmarks); pass "
                    "layout=env.observation_layout"
                )
            vel_slice, lm_slice = slice(0, 2), slice(4, 4 + n_lm2)
        vel = obs[..., vel_slice]
        lm = obs[..., lm_slice]
        if vel.shape[-1] != 2 or lm.shape[-1] < 2 or lm.shape[-1] % 2:
            raise ValueError(f"{owner}: layout slices do not fit obs_dim={obs_dim}")
        return vel, lm.unflatten(-1, (lm.shape[-1] // 2, 2))

    def position(self, obs: torch.Tensor) -> torch.Tensor:
        """Own position ``[*B, N, 2]`` (the inferred layout's ``[2:4]``, or ``layout.position``)."""
        pos_slice = getattr(self.layout, "position", None) if self.layout is not None else slice(2, 4)
        if not isinstance(pos_slice, slice):
            raise TypeError(f"layout must have a slice attribute 'position', got {self.layout!r}")
        return obs[..., pos_slice]


def steer(
    target: torch.Tensor,
    velocity: torch.Tensor,
    *,
    braking: bool = True,
    tolerance: float = 0.0,
    dt: float = 0.1,
    damping: float = 0.25,
    accel: float = 5.0,
    mass: float = 1.0,
) -> torch.Tensor:
    """Discrete mpe2 action that moves an agent toward ``target`` (relative to the agent).

    With ``braking=True`` it returns the action whose two-step lookahead position
    ``dt * v + dt * ((1 - damping) * v + accel * dt / mass * u)`` is closest to ``target`` (see
    the module docstring); ``tolerance`` is unused there. With ``braking=False``: full thrust along
    the axis with the larger ``|dx|``/``|dy|``, no-op when ``|target| <= tolerance``.

    Args:
        target: target positions relative to the agents, ``[..., 2]``.
        velocity: agent velocities, ``[..., 2]`` (same shape).
        braking: lookahead controller (default) or the naive larger-axis rule.
        tolerance: dead band of the naive rule.
        dt, damping, accel, mass: mpe2 physics constants (defaults are mpe2's).

    Returns:
        int64 actions of shape ``target.shape[:-1]``.

    Example:
        >>> steer(torch.tensor([[1.0, 0.2], [0.0, -0.5], [0.0, 0.0]]), torch.zeros(3, 2))
        tensor([2, 3, 0])
        >>> # moving fast toward a target 0.1 ahead: brake (thrust -x)
        >>> steer(torch.tensor([0.1, 0.0]), torch.tensor([1.0, 0.0]))
        tensor(1)
    """
    if target.shape != velocity.shape or target.shape[-1:] != (2,):
        raise ValueError(
            f"target and velocity must both have shape [..., 2], got {tuple(target.shape)} "
            f"and {tuple(velocity.shape)}"
        )
    if not braking:
        ax = target.abs().argmax(-1)
        component = target.gather(-1, ax.unsqueeze(-1)).squeeze(-1)
        action = 1 + 2 * ax + (component > 0).long()
        near = target.norm(dim=-1) <= tolerance
        return torch.where(near, torch.zeros_like(action), action)
    dirs = torch.tensor(ACTION_DIRECTIONS, dtype=target.dtype, device=target.device)
    v = velocity.unsqueeze(-2)  # [..., 1, 2]
    v_next = (1.0 - damping) * v + (accel * dt / mass) * dirs  # [..., 5, 2]
    lookahead = dt * v + dt * v_next
    return (target.unsqueeze(-2) - lookahead).norm(dim=-1).argmin(-1)


class _RandomNet(nn.Module):
    def __init__(self, n_actions: int, generator: torch.Generator | None):
        super().__init__()
        self.n_actions = n_actions
        self.generator = generator

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        _check_observation(obs, "RandomPolicy")
        gen = self.generator
        if gen is not None and gen.device != obs.device:
            raise ValueError(f"RandomPolicy: generator on {gen.device}, observation on {obs.device}")
        return torch.randint(
            0, self.n_actions, obs.shape[:-1], generator=gen, device=obs.device
        )


class RandomPolicy(TensorDictModule):
    """Uniformly random actions for every agent, from its own generator.

    Args:
        group: agent group of the env (``"agent"`` for simple_spread).
        n_actions: number of discrete actions.
        seed: seed of a private ``torch.Generator`` (ignored if ``generator`` is given);
            ``None`` draws from torch's global RNG.
        generator: a ``torch.Generator`` to draw from.
        in_key, out_key: override ``(group, "observation")`` / ``(group, "action")``.

    The generator's state advances with every call, so two evaluations with the same policy object
    differ; build a fresh policy with the same seed to repeat one. Exploration mode is ignored.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agent", "observation"): torch.zeros(4, 3, 18)}, [4])
        >>> RandomPolicy(seed=0)(td)["agent", "action"].shape
        torch.Size([4, 3])
    """

    def __init__(
        self,
        group: str = "agent",
        *,
        n_actions: int = N_ACTIONS,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        in_key: NestedKey | None = None,
        out_key: NestedKey | None = None,
    ):
        if isinstance(n_actions, bool) or not isinstance(n_actions, int) or n_actions < 1:
            raise ValueError(f"n_actions must be a positive int, got {n_actions!r}")
        if generator is not None and not isinstance(generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator, got {type(generator).__name__}")
        if generator is None and seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, int):
                raise TypeError(f"seed must be an int or None, got {seed!r}")
            generator = torch.Generator().manual_seed(seed)
        in_key, out_key = _keys(group, in_key, out_key)
        super().__init__(_RandomNet(n_actions, generator), in_keys=[in_key], out_keys=[out_key])


class _NoOpNet(nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        _check_observation(obs, "NoOpPolicy")
        return torch.zeros(obs.shape[:-1], dtype=torch.long, device=obs.device)


class NoOpPolicy(TensorDictModule):
    """Every agent always takes action 0 (no force): agents stay where they spawn.

    Args:
        group: agent group of the env.
        in_key, out_key: override ``(group, "observation")`` / ``(group, "action")``.

    Example:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agent", "observation"): torch.randn(3, 18)}, [])
        >>> NoOpPolicy()(td)["agent", "action"]
        tensor([0, 0, 0])
    """

    def __init__(
        self,
        group: str = "agent",
        *,
        in_key: NestedKey | None = None,
        out_key: NestedKey | None = None,
    ):
        in_key, out_key = _keys(group, in_key, out_key)
        super().__init__(_NoOpNet(), in_keys=[in_key], out_keys=[out_key])


class _RoverTowerOracleNet(nn.Module):
    def __init__(self, n_pairs: int, wrong_tower: bool) -> None:
        super().__init__()
        self.n_pairs, self.wrong_tower = n_pairs, wrong_tower

    def forward(self, rover_obs: torch.Tensor, tower_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = self.n_pairs
        # A tower says the move (mpe2's encoding) along the larger axis of goal - rover; 0 when there.
        delta = tower_obs[..., n + 2:n + 4] - tower_obs[..., n:n + 2]
        along_x = delta[..., 0].abs() >= delta[..., 1].abs()
        move = torch.where(along_x, torch.where(delta[..., 0] > 0, 2, 1), torch.where(delta[..., 1] > 0, 4, 3))
        tower_action = torch.where(delta.abs().amax(-1) < 0.05, 0, move)
        # A rover does what the message in its observation says (its tower's, one step old) or, with
        # wrong_tower, what the next rover's tower says.
        message = rover_obs[..., n:n + 5]
        if self.wrong_tower:
            message = message.roll(-1, dims=-2)
        rover_action = torch.where(message.amax(-1) > 0, message.argmax(-1), 0)
        return rover_action, tower_action


class RoverTowerOracle(TensorDictModule):
    """Rover-Tower's scripted pair strategy: each tower signals its rover's way to the goal, each rover follows.

    A tower reads its rover's and the goal's positions from its observation and sends the move
    towards the goal along the larger axis (mpe2's move encoding as the message: 1 -x, 2 +x, 3 -y,
    4 +y; 0 within 0.05); a rover takes the move its tower's message says. With
    ``wrong_tower=True`` rover ``i`` follows the message meant for rover ``i + 1`` instead: the
    control that shows the reward comes from listening to the right tower.

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("rover_tower", seed=0)
        >>> td = RoverTowerOracle()(env.reset())
        >>> td["rover", "action"].shape, td["tower", "action"].shape
        (torch.Size([4]), torch.Size([4]))
    """

    def __init__(self, n_pairs: int = 4, *, wrong_tower: bool = False) -> None:
        if isinstance(n_pairs, bool) or not isinstance(n_pairs, int) or n_pairs < 1:
            raise ValueError(f"n_pairs must be an int >= 1, got {n_pairs!r}")
        super().__init__(_RoverTowerOracleNet(n_pairs, bool(wrong_tower)),
                         in_keys=[("rover", "observation"), ("tower", "observation")],
                         out_keys=[("rover", "action"), ("tower", "action")])


def reference_policy(env, kind: str = "random", *, seed: int | None = None) -> TensorDictSequential:
    """The random or no-op controller for every agent group of ``env`` (any mpe2 scenario).

    One :class:`RandomPolicy` (``kind="random"``, each group with its own action count, all drawing
    from one generator seeded with ``seed``; ``None``: torch's global RNG) or :class:`NoOpPolicy`
    (``kind="noop"``: action 0, "no force" in every mpe2 scenario, and message 0 for an agent that
    speaks) per group, in a
    :class:`~tensordict.nn.TensorDictSequential` that writes every ``(group, "action")``.

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_speaker_listener")
        >>> td = reference_policy(env, "random", seed=0)(env.reset())
        >>> td["speaker", "action"].shape, td["listener", "action"].shape
        (torch.Size([1]), torch.Size([1]))
    """
    from ..envs.utils import group_dims

    if kind not in ("random", "noop"):
        raise ValueError(f"kind must be 'random' or 'noop', got {kind!r}")
    group_map = getattr(env, "group_map", None)
    if not group_map:
        raise TypeError(f"expected a multi-agent TorchRL env with a group_map, got {type(env).__name__}")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise TypeError(f"seed must be an int or None, got {seed!r}")
    generator = None if seed is None else torch.Generator().manual_seed(seed)
    if kind == "noop":
        return TensorDictSequential(*(NoOpPolicy(g) for g in group_map))
    return TensorDictSequential(*(RandomPolicy(g, n_actions=group_dims(env, g)[2], generator=generator)
                                  for g in group_map))


class _GoToNet(nn.Module):
    """Shared steering for the landmark-seeking controllers; subclasses pick target indices."""

    owner = "policy"

    def __init__(self, layout, braking, tolerance, dt, damping, accel, mass):
        super().__init__()
        self._layout = _Layout(layout)
        if not isinstance(braking, bool):
            raise TypeError(f"braking must be a bool, got {braking!r}")
        if isinstance(tolerance, bool) or not isinstance(tolerance, (int, float)) or tolerance < 0:
            raise ValueError(f"tolerance must be a non-negative number, got {tolerance!r}")
        if isinstance(damping, bool) or not isinstance(damping, (int, float)) or not 0 <= damping < 1:
            raise ValueError(f"damping must be in [0, 1), got {damping!r}")
        self.physics = dict(
            braking=braking,
            tolerance=float(tolerance),
            dt=check_positive(dt, "dt"),
            damping=float(damping),
            accel=check_positive(accel, "accel"),
            mass=check_positive(mass, "mass"),
        )

    def choose(self, landmarks: torch.Tensor) -> torch.Tensor:  # [*B, N, L, 2] -> [*B, N]
        raise NotImplementedError

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        vel, landmarks = self._layout.split(obs, self.owner)
        idx = self.choose(landmarks)
        target = landmarks.gather(-2, idx[..., None, None].expand(*idx.shape, 1, 2)).squeeze(-2)
        return steer(target, vel, **self.physics)


class _NearestNet(_GoToNet):
    owner = "NearestLandmarkPolicy"

    def choose(self, landmarks: torch.Tensor) -> torch.Tensor:
        return landmarks.norm(dim=-1).argmin(-1)


def _assign(cost: torch.Tensor, brute_force_max: int) -> torch.Tensor:
    """Min-total-cost perfect matching of rows to columns of ``cost [*B, N, N]`` -> ``[*B, N]``."""
    n = cost.shape[-1]
    batch = cost.shape[:-2]
    flat = cost.reshape(-1, n, n)
    if n <= brute_force_max:
        perms = torch.tensor(list(itertools.permutations(range(n))), device=cost.device)  # [P, N]
        rows = torch.arange(n, device=cost.device)
        chunk = max(1, (1 << 22) // (perms.shape[0] * n))
        out = []
        for start in range(0, flat.shape[0], chunk):  # memory bound, one chunk in practice
            c = flat[start : start + chunk]
            total = c[:, rows, perms].sum(-1)  # [b, P]
            out.append(perms[total.argmin(-1)])
        result = torch.cat(out) if out else flat.new_zeros((0, n), dtype=torch.long)
    else:
        try:
            from scipy.optimize import linear_sum_assignment
        except ImportError as err:  # pragma: no cover - scipy is present in the pinned stack
            raise ImportError(
                f"AssignmentPolicy with {n} agents > brute_force_max={brute_force_max} needs scipy"
            ) from err
        cols = [
            torch.as_tensor(linear_sum_assignment(c.detach().cpu().double().numpy())[1])
            for c in flat
        ]
        result = (torch.stack(cols) if cols else torch.zeros(0, n, dtype=torch.long)).to(cost.device)
    return result.reshape(*batch, n)


class _AssignmentNet(_GoToNet):
    owner = "AssignmentPolicy"

    def __init__(self, *args, brute_force_max: int):
        super().__init__(*args)
        self.brute_force_max = brute_force_max

    def choose(self, landmarks: torch.Tensor) -> torch.Tensor:
        n_agents, n_landmarks = landmarks.shape[-3], landmarks.shape[-2]
        if n_agents != n_landmarks:
            raise ValueError(
                f"AssignmentPolicy needs as many landmarks as agents, got {n_landmarks} and {n_agents}"
            )
        return _assign(landmarks.norm(dim=-1), self.brute_force_max)


class _RankedNet(_GoToNet):
    """Latches each agent's ``rank``-th nearest landmark when an episode starts, then steers to it."""

    owner = "RankedLandmarkPolicy"
    #: Landmarks (absolute, from agent 0's view) that moved more than this mean a new episode.
    new_episode_tol = 1e-4

    def __init__(self, *args, rank: int):
        super().__init__(*args)
        self.rank = rank
        self.reset()

    def reset(self) -> None:
        self._anchor: torch.Tensor | None = None  # [*B, L, 2] landmark positions of the latched goals
        self._goal: torch.Tensor | None = None  # [*B, N] latched landmark indices

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        vel, landmarks = self._layout.split(obs, self.owner)
        n_landmarks = landmarks.shape[-2]
        if self.rank >= n_landmarks:
            raise ValueError(f"{self.owner}: rank={self.rank} needs more than {n_landmarks} landmarks")
        # Landmarks never move in simple_spread, so their absolute positions identify the episode.
        absolute = (landmarks + self._layout.position(obs).unsqueeze(-2))[..., 0, :, :]
        ranked = landmarks.norm(dim=-1).argsort(dim=-1, stable=True)[..., self.rank]  # [*B, N]
        if self._anchor is None or self._anchor.shape != absolute.shape:
            goal = ranked
        else:
            new = (absolute - self._anchor).abs().amax(dim=(-2, -1)) > self.new_episode_tol  # [*B]
            goal = torch.where(new.unsqueeze(-1), ranked, self._goal)
        self._anchor, self._goal = absolute.detach().clone(), goal.detach().clone()
        target = landmarks.gather(-2, goal[..., None, None].expand(*goal.shape, 1, 2)).squeeze(-2)
        return steer(target, vel, **self.physics)


class NearestLandmarkPolicy(TensorDictModule):
    """"Go to the nearest landmark": each agent steers to the landmark nearest to it right now.

    The rule-based controller of the paper's Tables III/IV. Decentralised: agent ``i`` reads only
    its own observation (the landmark block, relative to itself). The nearest landmark is
    re-evaluated at every step (ties: lowest landmark index); agents that share a nearest landmark
    both go there (and may collide). Steering: :func:`steer`.

    Args:
        group: agent group of the env.
        layout: observation layout (``env.observation_layout``); inferred when ``None``.
        braking: two-step lookahead steering (default) or the naive larger-axis rule.
        tolerance: dead band of the naive rule (unused with ``braking=True``).
        dt, damping, accel, mass: mpe2 physics constants used by the lookahead.
        in_key, out_key: override ``(group, "observation")`` / ``(group, "action")``.

    Example:
        >>> from tensordict import TensorDict
        >>> obs = torch.zeros(3, 18)  # three agents at rest; landmarks relative to each agent:
        >>> obs[:, 4:10] = torch.tensor([[0.5, 0.1, -0.9, 0.9, 1.0, 1.0],
        ...                              [0.9, 0.9, 0.0, -0.2, 1.0, 1.0],
        ...                              [0.9, 0.9, 1.0, 1.0, 0.01, 0.0]])
        >>> td = TensorDict({("agent", "observation"): obs}, [])
        >>> NearestLandmarkPolicy()(td)["agent", "action"]  # +x, -y, stay
        tensor([2, 3, 0])
    """

    def __init__(
        self,
        group: str = "agent",
        *,
        layout=None,
        braking: bool = True,
        tolerance: float = 0.0,
        dt: float = 0.1,
        damping: float = 0.25,
        accel: float = 5.0,
        mass: float = 1.0,
        in_key: NestedKey | None = None,
        out_key: NestedKey | None = None,
    ):
        in_key, out_key = _keys(group, in_key, out_key)
        net = _NearestNet(layout, braking, tolerance, dt, damping, accel, mass)
        super().__init__(net, in_keys=[in_key], out_keys=[out_key])


class AssignmentPolicy(TensorDictModule):
    """Optimal agent-landmark assignment (min total distance), then each agent steers to its landmark.

    A *centralised* scripted controller: it reads all agents' observations. The cost of sending
    agent ``i`` to landmark ``k`` is ``|landmark_k - p_i|``, which is exactly the norm of the
    relative landmark block of agent ``i``'s own observation (the landmark order is the same for
    every agent under full observability), so no absolute positions need reconstructing. The
    assignment is re-solved at every step (stateless; a min-sum matching stays optimal as agents
    move straight to it) by brute force over all ``N!`` permutations, batched, for
    ``N <= brute_force_max``, else by ``scipy.optimize.linear_sum_assignment`` per batch element.
    Ties go to the first permutation in lexicographic order. Steering: :func:`steer`.

    Args:
        group: agent group of the env.
        layout: observation layout (``env.observation_layout``); inferred when ``None``.
        braking, tolerance, dt, damping, accel, mass: as :class:`NearestLandmarkPolicy`.
        brute_force_max: largest ``N`` solved by enumeration (8 -> 40,320 permutations).
        in_key, out_key: override ``(group, "observation")`` / ``(group, "action")``.

    Example:
        >>> from tensordict import TensorDict
        >>> # both agents are nearest to landmark 0; the assignment sends agent 1 to landmark 1
        >>> obs = torch.zeros(2, 12)  # N=2 agents and 2 landmarks: obs_dim = 4*2 + 2*2
        >>> obs[0, 4:8] = torch.tensor([0.5, 0.0, 2.0, 0.0])
        >>> obs[1, 4:8] = torch.tensor([-0.3, 0.0, 1.2, 0.0])
        >>> td = TensorDict({("agent", "observation"): obs}, [])
        >>> AssignmentPolicy()(td)["agent", "action"]  # agent 0 -> +x, agent 1 -> +x to landmark 1
        tensor([2, 2])
    """

    def __init__(
        self,
        group: str = "agent",
        *,
        layout=None,
        braking: bool = True,
        tolerance: float = 0.0,
        dt: float = 0.1,
        damping: float = 0.25,
        accel: float = 5.0,
        mass: float = 1.0,
        brute_force_max: int = 8,
        in_key: NestedKey | None = None,
        out_key: NestedKey | None = None,
    ):
        if isinstance(brute_force_max, bool) or not isinstance(brute_force_max, int) or brute_force_max < 1:
            raise ValueError(f"brute_force_max must be a positive int, got {brute_force_max!r}")
        in_key, out_key = _keys(group, in_key, out_key)
        net = _AssignmentNet(
            layout, braking, tolerance, dt, damping, accel, mass, brute_force_max=brute_force_max
        )
        super().__init__(net, in_keys=[in_key], out_keys=[out_key])


class RankedLandmarkPolicy(TensorDictModule):
    """Each agent steers to the landmark that was its ``rank``-th nearest when the episode started.

    ``rank=0`` is "the nearest landmark at the start" (unlike :class:`NearestLandmarkPolicy`, the
    goal is not re-evaluated as agents move); ``rank=1`` (the default) deliberately leaves its
    nearest landmark to someone else and takes the second-nearest: the always-ceding reference of
    :func:`~torchrl_actor_attn.evaluation.cooperation.cooperative_behaviour`. The goal must be remembered, so
    the policy is *stateful*: it latches every agent's goal on the first observation of an
    episode, recognised by the landmarks' absolute positions (own position + relative landmark,
    from agent 0's observation), which never move within a simple_spread episode and differ
    between episodes. Replaying an identical start therefore latches the identical goals;
    :meth:`reset` forgets them. Ties between equally distant landmarks: lowest index. Steering:
    :func:`steer`.

    Args:
        group: agent group of the env.
        rank: which landmark by distance at the start (0 = nearest), below the number of landmarks.
        layout: observation layout (``env.observation_layout``); inferred when ``None``.
        braking, tolerance, dt, damping, accel, mass: as :class:`NearestLandmarkPolicy`.
        in_key, out_key: override ``(group, "observation")`` / ``(group, "action")``.

    Example:
        >>> from tensordict import TensorDict
        >>> obs = torch.zeros(2, 12)  # two agents at the origin; landmark 0 at +x 0.5, landmark 1 at -x 1.0
        >>> obs[:, 4:8] = torch.tensor([0.5, 0.0, -1.0, 0.0])
        >>> policy = RankedLandmarkPolicy(rank=1)
        >>> policy(TensorDict({("agent", "observation"): obs}, []))["agent", "action"]  # both go -x
        tensor([1, 1])
        >>> obs[:, 2:4] = torch.tensor([-0.8, 0.0])  # moved near landmark 1: the goal stays latched
        >>> obs[:, 4:8] = torch.tensor([1.3, 0.0, -0.2, 0.0])
        >>> policy(TensorDict({("agent", "observation"): obs}, []))["agent", "action"]
        tensor([1, 1])
    """

    def __init__(
        self,
        group: str = "agent",
        *,
        rank: int = 1,
        layout=None,
        braking: bool = True,
        tolerance: float = 0.0,
        dt: float = 0.1,
        damping: float = 0.25,
        accel: float = 5.0,
        mass: float = 1.0,
        in_key: NestedKey | None = None,
        out_key: NestedKey | None = None,
    ):
        if isinstance(rank, bool) or not isinstance(rank, int) or rank < 0:
            raise ValueError(f"rank must be a non-negative int, got {rank!r}")
        in_key, out_key = _keys(group, in_key, out_key)
        net = _RankedNet(layout, braking, tolerance, dt, damping, accel, mass, rank=rank)
        super().__init__(net, in_keys=[in_key], out_keys=[out_key])

    def reset(self) -> None:
        """Forget the latched goals (the next call starts a new episode)."""
        self.module.reset()


class TargetAgentPolicy(TensorDictModuleBase):
    """One target agent acts by a learned policy, all others by a rule-based one (Tables III/IV).

    Both policies run on the same input; the output holds everything the learned policy wrote
    (logits, log-probabilities, actor-attention... for *all* agents, as the learned policy computed
    them) and the action entry is the rule policy's action except at ``target_agent``, where it is
    the learned policy's. Under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` (what
    :func:`~torchrl_actor_attn.evaluation.evaluate` sets by default) a ``ProbabilisticActor`` over
    a categorical distribution takes its argmax. The learned policy's own action for every agent is
    kept under ``(group, "learned_action")``.

    Args:
        learned_policy: a TensorDict module writing ``action_key`` (e.g. ``make_policy(env)``).
        rule_policy: a TensorDict module writing ``action_key`` (e.g. :class:`NearestLandmarkPolicy`).
        target_agent: index of the agent driven by ``learned_policy``.
        action_key: the action entry, ``(group, "action")``.

    Example:
        >>> from tensordict import TensorDict
        >>> mixed = TargetAgentPolicy(NoOpPolicy(), NearestLandmarkPolicy(), target_agent=1)
        >>> obs = torch.zeros(3, 18)
        >>> obs[:, 4:10] = torch.tensor([1.0, 0.0, 3.0, 3.0, -3.0, 3.0])
        >>> mixed(TensorDict({("agent", "observation"): obs}, []))["agent", "action"]
        tensor([2, 0, 2])
    """

    def __init__(
        self,
        learned_policy: TensorDictModuleBase,
        rule_policy: TensorDictModuleBase,
        target_agent: int,
        *,
        action_key: NestedKey = ("agent", "action"),
    ):
        super().__init__()
        for name, pol in (("learned_policy", learned_policy), ("rule_policy", rule_policy)):
            if not callable(pol):
                raise TypeError(f"{name} must be a callable TensorDict module, got {type(pol).__name__}")
            out_keys = getattr(pol, "out_keys", None)
            if out_keys is not None and action_key not in out_keys:
                raise ValueError(f"{name} does not write {action_key!r} (its out_keys: {out_keys})")
        if isinstance(target_agent, bool) or not isinstance(target_agent, int) or target_agent < 0:
            raise ValueError(f"target_agent must be a non-negative int, got {target_agent!r}")
        self.learned_policy = learned_policy
        self.rule_policy = rule_policy
        self.target_agent = target_agent
        self.action_key = action_key
        group = action_key[:-1] if isinstance(action_key, tuple) else ()
        self.learned_action_key = (*group, "learned_action") if group else "learned_action"
        in_keys = list(getattr(learned_policy, "in_keys", []))
        in_keys += [k for k in getattr(rule_policy, "in_keys", []) if k not in in_keys]
        out_keys = list(getattr(learned_policy, "out_keys", [action_key]))
        out_keys += [k for k in (action_key, self.learned_action_key) if k not in out_keys]
        self.in_keys = in_keys
        self.out_keys = out_keys

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        rule_action = self.rule_policy(tensordict.copy()).get(self.action_key)
        tensordict = self.learned_policy(tensordict)
        learned = tensordict.get(self.action_key)
        n_agents = learned.shape[-1]
        if self.target_agent >= n_agents:
            raise ValueError(f"target_agent={self.target_agent} out of range for {n_agents} agents")
        if rule_action.shape != learned.shape:
            raise ValueError(
                f"learned and rule actions differ in shape: {tuple(learned.shape)} vs "
                f"{tuple(rule_action.shape)}"
            )
        is_target = torch.arange(n_agents, device=learned.device) == self.target_agent
        tensordict.set(self.learned_action_key, learned)
        tensordict.set(self.action_key, torch.where(is_target, learned, rule_action.to(learned.dtype)))
        return tensordict
