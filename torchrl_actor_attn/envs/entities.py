"""Observations as typed entity slots: :class:`EntityLayout`, declared per scenario and group.

mpe2's observations are lists of entities (``simple_spread``: ``[self velocity, self position,
landmark - self for each landmark, other - self for each other agent, their messages]``). An
:class:`EntityLayout` says, for one agent group, which entries of the observation vector belong
to which entity and what they measure:

* a :class:`Token` is one entity the observer sees (``kind``: ``"self"``, ``"landmark"``,
  ``"agent"``, ``"adversary"``, ``"goal"``, ``"partner"``), with a reference to it (``ref``: which
  landmark, which other agent, the ``r``-th nearest one under partial observability, or an
  attribute of the observer such as its goal) and its :class:`Field` s;
* a :class:`Field` is a quantity of that entity (``rel_pos``, ``pos``, ``vel``, ``comm`` or
  ``index``, a one-hot of its number) at ``obs[start:start + width]``. Fields of one token need not
  be contiguous (simple_spread puts an agent's message after every agent's position).

The fields of a layout tile the observation exactly. Because every field names what it measures,
:meth:`EntityLayout.rebuild` computes an observation from the mpe2 world alone; the tests compare
it with the scenario's own ``observation`` function on random episodes, so a layout cannot drift
from mpe2 unnoticed. Under partial observability (mpe2's ``num_agent_neighbors`` /
``num_landmark_neighbors``) slots hold the nearest entities, closest first, and slots beyond the
number of entities are zero padding: such tokens have ``padding=True``.

:func:`entity_layouts` gives ``{group: EntityLayout}`` for an env of a declared scenario
(:data:`LAYOUT_SCENARIOS`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

__all__ = ["LAYOUT_SCENARIOS", "EntityLayout", "Field", "Token", "entity_layouts", "layouts_of_world"]

QUANTITIES = ("rel_pos", "pos", "vel", "good_vel", "comm", "color", "index", "holding", "cargo", "type",
              "seen_rel_pos", "seen_vel", "in_forest")
_P = 2  # mpe2's dim_p


@dataclasses.dataclass(frozen=True)
class Field:
    """One quantity of an entity in an observation: ``obs[start:start + width]``.

    ``quantity``: ``rel_pos`` (entity position minus the observer's), ``pos``, ``vel``, ``good_vel``
    (the velocity of a good agent, zero for an adversary: simple_tag), ``comm`` (the entity's
    message ``state.c``), ``color`` (its RGB colour, which names a goal in simple_push,
    simple_reference and simple_speaker_listener), ``index`` (one-hot of the entity's number ``i``), collect_treasure's
    one-hots: ``holding`` (the treasure type a collector holds, zero when empty), ``cargo``
    (``[deposit type | held type]`` of any agent) and ``type`` (a treasure's type), and
    simple_world_comm's forests: ``seen_rel_pos`` / ``seen_vel`` (``rel_pos`` / ``vel``, zero while
    a forest hides the entity from the observer) and ``in_forest`` (``+1`` / ``-1`` per forest: the
    entity is in it or not).
    """

    quantity: str
    start: int
    width: int

    def __post_init__(self):
        if self.quantity not in QUANTITIES:
            raise ValueError(f"unknown quantity {self.quantity!r}; known: {', '.join(QUANTITIES)}")
        if self.start < 0 or self.width < 1:
            raise ValueError(f"a field needs start >= 0 and width >= 1, got {self.start}, {self.width}")


@dataclasses.dataclass(frozen=True)
class Token:
    """One entity slot of an observation.

    Args:
        kind: the entity type (tokens of one kind share an encoder): ``self``, ``landmark``,
            ``agent``, ``adversary``, ``goal``, ``partner``, ``treasure``, ``key``, ``food``, ``forest``, ``leader``.
        ref: which entity: ``("self",)``, ``("landmark", k)`` (k-th landmark, boundaries skipped),
            ``("other", j)`` (j-th other agent in world order, the observer skipped), ``("key",)`` (the
            landmark whose colour is the speaker's key: simple_crypto),
            ``("nearest_landmark", r)`` / ``("nearest_other", r)`` (r-th nearest, closest first),
            ``("nearest_live_landmark", r)`` (the r-th nearest landmark still alive, collect_treasure's
            treasures: dead ones come last and read as zeros), or ``("attr", name)`` (the
            observer's attribute, e.g. its goal).
        fields: where its quantities sit in the observation.
        padding: the slot is always zero (partial observability with fewer entities than slots).
    """

    kind: str
    ref: tuple
    fields: tuple[Field, ...]
    padding: bool = False

    @property
    def width(self) -> int:
        """Number of observation entries of this token."""
        return sum(f.width for f in self.fields)

    @property
    def index(self) -> list[int]:
        """The observation entries of this token, field by field."""
        return [i for f in self.fields for i in range(f.start, f.start + f.width)]


@dataclasses.dataclass(frozen=True)
class EntityLayout:
    """The entity slots of one agent group's observation (see the module docstring).

    Args:
        n_agents: agents in the group (they share the layout; who "other agent j" is depends on
            the observer).
        obs_dim: length of one agent's observation.
        tokens: the self token (if the observation has one) and the entities, in observation order.

    Raises:
        ValueError: fields overlap or leave part of the observation undescribed; tokens of one
            kind differ in width; more than one self token.

    Example:
        >>> from torchrl_actor_attn.envs import ObservationLayout
        >>> layout = ObservationLayout(3).entities()
        >>> [t.kind for t in layout.entities], layout.self_token.index
        (['landmark', 'landmark', 'landmark', 'agent', 'agent'], [0, 1, 2, 3])
        >>> layout.entities[3].index  # the first other agent: its position, then its message
        [10, 11, 14, 15]
    """

    n_agents: int
    obs_dim: int
    tokens: tuple[Token, ...]

    def __post_init__(self):
        covered = np.zeros(self.obs_dim, dtype=int)
        widths: dict[str, int] = {}
        for t in self.tokens:
            for f in t.fields:
                if f.start + f.width > self.obs_dim:
                    raise ValueError(f"token {t.kind} {t.ref}: field {f.quantity} ends past obs_dim={self.obs_dim}")
                covered[f.start:f.start + f.width] += 1
            if widths.setdefault(t.kind, t.width) != t.width:
                raise ValueError(f"tokens of kind {t.kind!r} differ in width ({widths[t.kind]} and {t.width})")
        if (covered != 1).any():
            bad = np.flatnonzero(covered != 1).tolist()
            raise ValueError(f"the fields must cover every observation entry exactly once; entries {bad} are not")
        if sum(t.kind == "self" for t in self.tokens) > 1:
            raise ValueError("a layout has at most one self token")

    @property
    def self_token(self) -> Token | None:
        """The observer's own state (velocity, position), or ``None`` where it observes none."""
        return next((t for t in self.tokens if t.kind == "self"), None)

    @property
    def entities(self) -> tuple[Token, ...]:
        """The tokens the observer sees of other entities, in observation order (attention's key axis)."""
        return tuple(t for t in self.tokens if t.kind != "self")

    @property
    def partial(self) -> bool:
        """Some slots hold the nearest entities (mpe2's partial observability)."""
        return any(t.ref[0].startswith("nearest") for t in self.tokens)

    def entity_names(self, agent: int, agent_names: list[str] | None = None) -> list[str]:
        """A label for each entity slot of agent ``agent``'s observation (``agent_names``: the
        world's agents in order, for naming other agents).

        Example:
            >>> from torchrl_actor_attn.envs import ObservationLayout
            >>> ObservationLayout(3).entities().entity_names(1, ["a0", "a1", "a2"])
            ['landmark 0', 'landmark 1', 'landmark 2', 'a0', 'a2']
        """
        names = []
        for t in self.entities:
            what, *arg = t.ref
            if what == "other" and agent_names is not None:
                others = [n for k, n in enumerate(agent_names) if k != agent]
                names.append(others[arg[0]])
            elif what == "attr":
                names.append(arg[0])
            else:
                names.append(" ".join([what.replace("_", " "), *map(str, arg)]) + (" (padding)" if t.padding else ""))
        return names

    def resolve(self, agent, world) -> list:
        """The mpe2 entity in each of :attr:`entities`' slots of ``agent``'s observation in the world's
        current state (``None`` for padding); under partial observability the nearest ones."""
        others = [a for a in world.agents if a is not agent]
        landmarks = [lm for lm in world.landmarks if not getattr(lm, "boundary", False)]
        return [_resolve(t.ref, agent, others, landmarks) for t in self.entities]

    def rebuild(self, agent, world) -> np.ndarray:
        """The observation of mpe2 agent ``agent`` computed from the world state and this layout
        alone (the tests compare it with the scenario's own observation function)."""
        obs = np.zeros(self.obs_dim)
        others = [a for a in world.agents if a is not agent]
        landmarks = [lm for lm in world.landmarks if not getattr(lm, "boundary", False)]
        for t in self.tokens:
            entity = _resolve(t.ref, agent, others, landmarks)
            if entity is None:
                continue  # a padded slot stays zero
            for f in t.fields:
                obs[f.start:f.start + f.width] = _quantity(f, entity, agent, world)
        return obs


def _resolve(ref: tuple, agent, others: list, landmarks: list):
    what, *arg = ref
    if what == "self":
        return agent
    if what == "attr":
        return getattr(agent, arg[0])
    if what == "key":  # simple_crypto: the key is a landmark's colour (its one-hot)
        key = next(a for a in [agent, *others] if a.speaker).key  # alice's (mpe2 keeps the others' unset)
        return next(lm for lm in landmarks if np.array_equal(lm.color, key))
    pool = {"landmark": landmarks, "other": others, "nearest_landmark": landmarks, "nearest_other": others,
            "nearest_live_landmark": landmarks}[what]
    if what.startswith("nearest"):
        # mpe2 sorts with Python's stable sort; so does a stable argsort, which keeps ties in order.
        dist = [np.linalg.norm(e.state.p_pos - agent.state.p_pos) for e in pool]
        if what == "nearest_live_landmark":
            dist = [d if e.alive else np.inf for d, e in zip(dist, pool)]
        pool = [pool[i] for i in np.argsort(dist, kind="stable")] if pool else []
    entity = pool[arg[0]] if arg[0] < len(pool) else None
    return None if what == "nearest_live_landmark" and entity is not None and not entity.alive else entity


def _forests_holding(entity, world) -> list[bool]:
    """simple_world_comm's ``is_collision(entity, forest)`` for each forest, computed as mpe2 does."""
    return [bool(np.sqrt(np.sum(np.square(entity.state.p_pos - f.state.p_pos))) < entity.size + f.size)
            for f in world.forests]


def _seen(entity, agent, world) -> bool:
    """simple_world_comm: the observer sees ``entity`` when both share a forest, when neither is in
    one, or when the observer is the leader (mpe2's ``observation``)."""
    mine, theirs = _forests_holding(agent, world), _forests_holding(entity, world)
    return agent.leader or any(a and b for a, b in zip(mine, theirs)) or not (any(mine) or any(theirs))


def _quantity(field: Field, entity, agent, world) -> np.ndarray:
    if field.quantity in ("seen_rel_pos", "seen_vel"):
        if not _seen(entity, agent, world):
            return 0.0
        return entity.state.p_vel if field.quantity == "seen_vel" else entity.state.p_pos - agent.state.p_pos
    if field.quantity == "in_forest":
        return np.where(_forests_holding(entity, world), 1.0, -1.0)
    if field.quantity == "rel_pos":
        return entity.state.p_pos - agent.state.p_pos
    if field.quantity == "pos":
        return entity.state.p_pos
    if field.quantity == "vel":
        return entity.state.p_vel
    if field.quantity == "good_vel":
        return 0.0 if entity.adversary else entity.state.p_vel
    if field.quantity == "comm":
        return entity.state.c
    if field.quantity == "color":
        return entity.color
    if field.quantity == "index":
        return np.arange(field.width) == entity.i
    if field.quantity == "holding":
        return np.arange(field.width) == entity.holding  # None (empty-handed): all zero
    if field.quantity == "type":
        return np.arange(field.width) == entity.type
    n = field.width // 2  # cargo: [deposit type | held type], one of them zero
    if entity.collector:
        return np.concatenate([np.zeros(n), np.arange(n) == entity.holding])
    return np.concatenate([np.arange(n) == entity.d_i, np.zeros(n)])


class _Builder:
    """Appends fields at the running offset of an observation and groups them into tokens."""

    def __init__(self):
        self.offset, self.tokens = 0, []

    def field(self, quantity: str, width: int = _P) -> Field:
        f = Field(quantity, self.offset, width)
        self.offset += width
        return f

    def token(self, kind: str, ref: tuple, *fields: Field, padding: bool = False) -> int:
        self.tokens.append(Token(kind, ref, tuple(fields), padding))
        return len(self.tokens) - 1

    def extend(self, k: int, *fields: Field) -> None:
        t = self.tokens[k]
        self.tokens[k] = dataclasses.replace(t, fields=t.fields + fields)

    def slots(self, kind: str, pool: str, count: int, limit: int | None, quantity: str = "rel_pos") -> list[int]:
        """One token per entity of ``pool`` (``limit``: mpe2's ``num_*_neighbors``, nearest first)."""
        if limit is None:
            return [self.token(kind, (pool, j), self.field(quantity)) for j in range(count)]
        return [self.token(kind, (f"nearest_{pool}", r), self.field(quantity), padding=r >= count)
                for r in range(limit)]

    def layout(self, n_agents: int) -> EntityLayout:
        return EntityLayout(n_agents, self.offset, tuple(self.tokens))


def _self(b: _Builder, *quantities: str) -> None:
    b.token("self", ("self",), *(b.field(q) for q in quantities))


def _spread(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    n, dim_c = len(world.agents), world.dim_c
    b = _Builder()
    _self(b, "vel", "pos")
    b.slots("landmark", "landmark", len(world.landmarks), scenario.num_landmark_neighbors)
    agents = b.slots("agent", "other", n - 1, scenario.num_agent_neighbors)
    for k in agents:
        b.extend(k, b.field("comm", dim_c))
    return {g: b.layout(len(a)) for g, a in group_agents.items()}


def _tag(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts = {}
    landmarks = [lm for lm in world.landmarks if not lm.boundary]
    for group, agents in group_agents.items():
        observer = agents[0]
        others = [a for a in world.agents if a is not observer]
        b = _Builder()
        _self(b, "vel", "pos")
        b.slots("landmark", "landmark", len(landmarks), scenario.num_landmark_neighbors)
        if scenario.num_agent_neighbors is None:
            # Every other agent's position; then the velocities of the good (non-adversary) ones only.
            slots = [b.token("adversary" if o.adversary else "agent", ("other", j), b.field("rel_pos"))
                     for j, o in enumerate(others)]
            for k, o in zip(slots, others):
                if not o.adversary:
                    b.extend(k, b.field("vel"))
        else:
            # The nearest agents' positions, then their velocities (zero for adversaries), aligned.
            slots = b.slots("agent", "other", len(others), scenario.num_agent_neighbors)
            for k in slots:
                b.extend(k, b.field("good_vel"))
        layouts[group] = b.layout(len(agents))
    return layouts


def _adversary(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts = {}
    for group, agents in group_agents.items():
        b = _Builder()
        if not agents[0].adversary:  # good agents see the goal first (private, never filtered)
            b.token("goal", ("attr", "goal_a"), b.field("rel_pos"))
        b.slots("landmark", "landmark", len(world.landmarks), scenario.num_landmark_neighbors)
        b.slots("agent", "other", len(world.agents) - 1, scenario.num_agent_neighbors)
        layouts[group] = b.layout(len(agents))
    return layouts


def _rover_tower(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts = {}
    for group, agents in group_agents.items():
        b = _Builder()
        if agents[0].movable:  # a rover: its tower (number, message), then its own position and velocity
            b.token("partner", ("attr", "tower"), b.field("index", scenario.n_pairs), b.field("comm", world.dim_c))
            _self(b, "pos", "vel")
        else:  # a tower: its rover (number, position), then the goal's position
            b.token("partner", ("attr", "rover"), b.field("index", scenario.n_pairs), b.field("pos"))
            b.token("goal", ("attr", "goal"), b.field("pos"))
        layouts[group] = b.layout(len(agents))
    return layouts


def _collect_treasure(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts, n_types = {}, len(world.treasure_types)
    for group, agents in group_agents.items():
        b = _Builder()
        fields = [b.field("pos"), b.field("vel")]
        if agents[0].collector:  # a collector also sees what it holds
            fields.append(b.field("holding", n_types))
        b.token("self", ("self",), *fields)
        # Every other agent, nearest first, then every treasure, live ones nearest first.
        for r in range(len(world.agents) - 1):
            b.token("agent", ("nearest_other", r), b.field("rel_pos"), b.field("vel"), b.field("cargo", 2 * n_types))
        for r in range(len(world.landmarks)):
            b.token("treasure", ("nearest_live_landmark", r), b.field("rel_pos"), b.field("type", n_types))
        layouts[group] = b.layout(len(agents))
    return layouts


def _landmarks_only(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    """simple_formation and simple_line: the agent's velocity and position, then every landmark."""
    b = _Builder()
    _self(b, "vel", "pos")
    b.slots("landmark", "landmark", len(world.landmarks), None)
    return {g: b.layout(len(a)) for g, a in group_agents.items()}


def _push(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts = {}
    for group, agents in group_agents.items():
        observer = agents[0]
        others = [a for a in world.agents if a is not observer]
        b = _Builder()
        me = b.token("self", ("self",), b.field("vel"))
        if not observer.adversary:  # a good agent: its goal, its own colour, the landmarks' colours
            b.token("goal", ("attr", "goal_a"), b.field("rel_pos"))
            b.extend(me, b.field("color", world.dim_color))
            landmarks = b.slots("landmark", "landmark", len(world.landmarks), None)
            for k in landmarks:
                b.extend(k, b.field("color", world.dim_color))
        else:
            b.slots("landmark", "landmark", len(world.landmarks), None)
        for j, o in enumerate(others):
            b.token("adversary" if o.adversary else "agent", ("other", j), b.field("rel_pos"))
        layouts[group] = b.layout(len(agents))
    return layouts


def _reference(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    """simple_reference: velocity, the landmarks, the colour of the landmark the other agent must
    reach (the observer's ``goal_b``, which it should tell), the other agent's message."""
    b = _Builder()
    _self(b, "vel")
    b.slots("landmark", "landmark", len(world.landmarks), None)
    b.token("goal", ("attr", "goal_b"), b.field("color", world.dim_color))
    for j in range(len(world.agents) - 1):
        b.token("agent", ("other", j), b.field("comm", world.dim_c))
    return {g: b.layout(len(a)) for g, a in group_agents.items()}


def _speaker_listener(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    layouts = {}
    for group, agents in group_agents.items():
        b = _Builder()
        if not agents[0].movable:  # the speaker sees only the colour of the listener's target
            b.token("goal", ("attr", "goal_b"), b.field("color", world.dim_color))
        else:  # the listener: its velocity, the landmarks, the speaker's message
            _self(b, "vel")
            b.slots("landmark", "landmark", len(world.landmarks), None)
            b.token("agent", ("other", 0), b.field("comm", world.dim_c))
        layouts[group] = b.layout(len(agents))
    return layouts


def _crypto(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    """simple_crypto: alice (the speaker) sees the goal's colour and the key, bob the key and alice's
    message, eve alice's message only. The goal and the key are landmark colours, so both map to a
    landmark; nothing has a position or a self slot."""
    layouts, width = {}, len(world.landmarks[0].color)
    for group, agents in group_agents.items():
        observer = agents[0]
        others = [a for a in world.agents if a is not observer]
        speaker = next((j for j, o in enumerate(others) if o.speaker), None)  # None: alice herself
        b = _Builder()
        if observer.speaker:
            b.token("goal", ("attr", "goal_a"), b.field("color", width))
        if not observer.adversary:
            b.token("key", ("key",), b.field("color", width))
        if speaker is not None:
            b.token("agent", ("other", speaker), b.field("comm", world.dim_c))
        layouts[group] = b.layout(len(agents))
    return layouts


def _world_comm(scenario, world, group_agents: dict[str, list]) -> dict[str, EntityLayout]:
    """simple_world_comm: as simple_tag, with food and forests among the landmarks, other agents hidden
    by forests (zeros), the observer's own forest flags and, for the adversaries, the leader's message."""
    layouts = {}
    kinds = ["landmark"] * (len(world.landmarks) - len(world.food) - len(world.forests)) \
        + ["food"] * len(world.food) + ["forest"] * len(world.forests)
    for group, agents in group_agents.items():
        observer = agents[0]
        others = [a for a in world.agents if a is not observer]
        b = _Builder()
        me = b.token("self", ("self",), b.field("vel"), b.field("pos"))
        for k, kind in enumerate(kinds):
            b.token(kind, ("landmark", k), b.field("rel_pos"))
        # The leader is a kind of its own: the other adversaries also read its message.
        slots = [b.token("leader" if o.leader and observer.adversary else "adversary" if o.adversary else "agent",
                         ("other", j), b.field("seen_rel_pos")) for j, o in enumerate(others)]

        good = [k for k, o in zip(slots, others) if not o.adversary]  # whose velocities follow
        if observer.adversary:
            for k in good:
                b.extend(k, b.field("seen_vel"))
            b.extend(me, b.field("in_forest", len(world.forests)))
            # The leader's message (world.agents[0]): its own for the leader, another agent's for the rest.
            b.extend(me if observer.leader else slots[0], b.field("comm", world.dim_c))
        else:
            b.extend(me, b.field("in_forest", len(world.forests)))
            for k in good:
                b.extend(k, b.field("seen_vel"))
        layouts[group] = b.layout(len(agents))
    return layouts


#: Scenario name -> (the module of its mpe2 ``Scenario`` class, the layout builder).
_BUILDERS = {
    "simple_spread": ("mpe2.simple_spread.simple_spread", _spread),
    "simple_tag": ("mpe2.simple_tag.simple_tag", _tag),
    "simple_adversary": ("mpe2.simple_adversary.simple_adversary", _adversary),
    "rover_tower": ("torchrl_actor_attn.envs.rover_tower", _rover_tower),
    "collect_treasure": ("mpe2.collect_treasure.collect_treasure", _collect_treasure),
    "simple_formation": ("mpe2.simple_formation.simple_formation", _landmarks_only),
    "simple_line": ("mpe2.simple_line.simple_line", _landmarks_only),
    "simple_push": ("mpe2.simple_push.simple_push", _push),
    "simple_reference": ("mpe2.simple_reference.simple_reference", _reference),
    "simple_speaker_listener": ("mpe2.simple_speaker_listener.simple_speaker_listener", _speaker_listener),
    "simple_crypto": ("mpe2.simple_crypto.simple_crypto", _crypto),
    "simple_world_comm": ("mpe2.simple_world_comm.simple_world_comm", _world_comm),
}
#: The scenarios with declared entity layouts.
LAYOUT_SCENARIOS = tuple(sorted(_BUILDERS))


def layouts_of_world(scenario: Any, world: Any, group_map: dict[str, list[str]]) -> dict[str, EntityLayout]:
    """``{group: EntityLayout}`` of an mpe2 scenario object and its world (``group_map``: TorchRL's,
    group -> agent names).

    Raises:
        ValueError: the scenario has no declared layout (the message lists those that do).
    """
    module = type(scenario).__module__
    for scenario_module, build in _BUILDERS.values():
        if module == scenario_module:
            by_name = {a.name: a for a in world.agents}
            return build(scenario, world, {g: [by_name[n] for n in names] for g, names in group_map.items()})
    raise ValueError(f"no entity layout is declared for the scenario of {module!r}; declared: "
                     f"{', '.join(LAYOUT_SCENARIOS)}")


def entity_layouts(env) -> dict[str, EntityLayout]:
    """``{group: EntityLayout}`` of a TorchRL env built by :func:`~torchrl_actor_attn.envs.make_env`
    (also through :class:`~torchrl.envs.SerialEnv` or the batched simple_spread env).

    Raises:
        ValueError: the env's scenario has no declared layout.
        TypeError: no mpe2 env can be found behind ``env``.

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> layouts = entity_layouts(make_env("simple_tag"))
        >>> [(t.kind, t.width) for t in layouts["agent"].entities]
        [('landmark', 2), ('landmark', 2), ('adversary', 2), ('adversary', 2), ('adversary', 2)]
        >>> layouts = entity_layouts(make_env("simple_spread", N=4, num_agent_neighbors=2))
        >>> [t.ref for t in layouts["agent"].entities][-2:]
        [('nearest_other', 0), ('nearest_other', 1)]
    """
    base = env
    while hasattr(base, "base_env"):  # a TransformedEnv: the env below it (envs.utils.base_env, which imports this)
        base = base.base_env
    group_map = {g: list(a) for g, a in base.group_map.items()}
    raw = _raw_env(base)
    return layouts_of_world(raw.scenario, raw.world, group_map)


def _raw_env(base):
    for get in (lambda e: e._raw, lambda e: e._env.unwrapped, lambda e: e._envs[0]._raw):
        try:
            raw = get(base)
        except (AttributeError, IndexError, TypeError):
            continue
        if hasattr(raw, "scenario") and hasattr(raw, "world"):
            return raw
    create = getattr(base, "create_env_fn", None)  # SerialEnv / ParallelEnv: a fresh sub-env shows it
    if create:
        kwargs = (getattr(base, "create_env_kwargs", None) or [{}])[0]
        return _raw_env(create[0](**kwargs))
    raise TypeError(f"cannot find the mpe2 env behind {type(base).__name__}")
