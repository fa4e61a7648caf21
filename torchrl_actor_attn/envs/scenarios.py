"""Every mpe2 scenario (and MAAC's Rover-Tower) as a TorchRL env: :func:`make_env` and :func:`list_scenarios`.

``simple_spread`` goes through :func:`~torchrl_actor_attn.envs.make_simple_spread_env` (the lean
and batched fast paths the training uses); every other scenario is mpe2's own ``parallel_env``
with discrete actions (or, with ``continuous_actions=True``, mpe2's continuous boxes), wrapped by TorchRL's
:class:`~torchrl.envs.PettingZooWrapper` (``categorical_actions=True``; by default its lean
subclass :class:`~torchrl_actor_attn.envs.lean_mpe.LeanMPEWrapper`, same outputs), whose ``group_map``
puts agents of one kind into one group (``simple_tag``: ``adversary`` and ``agent``;
``collect_treasure``: ``collectors`` and ``deposits``, renamed from mpe2's ``collector``, which
would clash with the ``("collector", "traj_ids")`` entry of TorchRL's collectors).
Scenario arguments pass through to mpe2 and are checked against its signature first, so a typo
is named instead of failing deep inside mpe2.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any

from .._validation import check_int, check_seed

__all__ = ["attention_ground_truth", "list_scenarios", "make_env", "scenario_arguments"]

#: Scenario name -> mpe2 module (the versions mpe2 1.1 ships).
SCENARIOS = {
    "collect_treasure": "collect_treasure_v1",
    "simple": "simple_v3",
    "simple_adversary": "simple_adversary_v3",
    "simple_crypto": "simple_crypto_v3",
    "simple_formation": "simple_formation_v1",
    "simple_line": "simple_line_v1",
    "simple_push": "simple_push_v3",
    "simple_reference": "simple_reference_v3",
    "simple_speaker_listener": "simple_speaker_listener_v4",
    "simple_spread": "simple_spread_v3",
    "simple_tag": "simple_tag_v3",
    "simple_world_comm": "simple_world_comm_v3",
    # MAAC's Rover-Tower, written on mpe2's core in this package (envs/rover_tower.py).
    "rover_tower": "torchrl_actor_attn.envs.rover_tower",
}
#: :func:`make_env`'s own keywords rather than the scenario's (rendering is make_env's).
_RESERVED = ("continuous_actions", "render_mode")


def list_scenarios() -> list[str]:
    """The scenario names :func:`make_env` takes, sorted.

    Example:
        >>> "simple_tag" in list_scenarios() and "collect_treasure" in list_scenarios()
        True
    """
    return sorted(SCENARIOS)


def _module(scenario: str):
    if not isinstance(scenario, str):
        raise TypeError(f"scenario must be a str, got {type(scenario).__name__}")
    name = scenario.removesuffix(".py")
    for full in SCENARIOS.values():  # the versioned mpe2 name is accepted too
        if name == full and "." not in full:
            name = full.rsplit("_v", 1)[0]
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; the mpe2 scenarios are: {', '.join(list_scenarios())}")
    module = SCENARIOS[name]
    return name, importlib.import_module(module if "." in module else f"mpe2.{module}")


def attention_ground_truth(scenario: str):
    """Whom each agent should attend to, where the scenario says: a function of the mpe2 world
    (after a reset) -> ``{agent name: partner name}``, or ``None`` for a scenario without one.

    Example:
        >>> attention_ground_truth("rover_tower").__name__, attention_ground_truth("simple_tag")
        ('true_partners', None)
    """
    name, module = _module(scenario)
    return getattr(module, "true_partners", None)


def scenario_arguments(scenario: str) -> dict[str, Any]:
    """The keyword arguments a scenario takes, with their defaults (``max_cycles`` included).

    Example:
        >>> scenario_arguments("simple_tag")["num_adversaries"]
        3
    """
    _, module = _module(scenario)
    params = inspect.signature(module.raw_env.__init__).parameters
    return {k: p.default for k, p in params.items() if k != "self" and k not in _RESERVED}


def make_env(scenario: str = "simple_spread", *, seed: int | None = None, max_cycles: int = 25,
             device: str | None = "cpu", render: bool = False, lean: bool = True, continuous_actions: bool = False,
             **scenario_kwargs):
    """An mpe2 scenario as a TorchRL env, with discrete (categorical) or continuous actions.

    Args:
        scenario: a name of :func:`list_scenarios` (or mpe2's versioned module name, e.g.
            ``"simple_tag_v3"``).
        seed: seeds the env (``env.set_seed(seed)``); ``None`` leaves it unseeded.
        max_cycles: episode length in steps.
        device: device of the output tensors.
        render: create with ``render_mode="rgb_array"``.
        lean: the lean step (:class:`~torchrl_actor_attn.envs.lean_mpe.LeanMPEWrapper`, or
            simple_spread's own env; the same outputs as the stock wrapper, bit for bit); ``False``:
            TorchRL's stock :class:`~torchrl.envs.PettingZooWrapper`.
        continuous_actions: mpe2's continuous actions, a box per agent (simple_spread: ``[0, 1]^5``)
            that the policy's ``TanhNormal`` stays inside; simple_spread then goes through
            :class:`~torchrl_actor_attn.envs.lean_mpe.LeanMPEWrapper` too (its own lean env is discrete).
        **scenario_kwargs: the scenario's own arguments (:func:`scenario_arguments`), e.g. ``N``
            for ``simple_spread``, ``num_adversaries`` for ``simple_tag``.

    Raises:
        ValueError: an unknown scenario, an argument the scenario does not take (the message
            lists those it takes).

    Examples:
        >>> env = make_env("simple_tag", seed=0)
        >>> {g: len(a) for g, a in env.group_map.items()}
        {'adversary': 3, 'agent': 1}
        >>> make_env("simple_spread", N=4).n_agents
        4
        >>> make_env("simple_spread", continuous_actions=True).full_action_spec["agent", "action"].shape
        torch.Size([3, 5])
    """
    name, module = _module(scenario)
    max_cycles = check_int(max_cycles, "max_cycles", 1)
    if seed is not None:
        seed = check_seed(seed)
    for flag, value in (("render", render), ("lean", lean), ("continuous_actions", continuous_actions)):
        if not isinstance(value, bool):
            raise TypeError(f"{flag} must be a bool, got {type(value).__name__}")
    if "render_mode" in scenario_kwargs:
        raise ValueError("render_mode is set by make_env (render=True for rgb_array)")
    accepted = scenario_arguments(name)
    unknown = sorted(set(scenario_kwargs) - set(accepted))
    if unknown:
        raise ValueError(f"scenario {name!r} takes no argument {', '.join(map(repr, unknown))}; it takes: "
                         f"{', '.join(sorted(accepted))}")
    if (name == "simple_spread" and not continuous_actions
            and not {"num_agent_neighbors", "num_landmark_neighbors"} & set(scenario_kwargs)):
        # Full observability: the lean env. Partial observability goes through the stock wrapper below.
        from .factory import make_simple_spread_env

        kwargs = dict(scenario_kwargs)
        n_agents = kwargs.pop("N", 3)
        local_ratio = kwargs.pop("local_ratio", 0.5)
        return make_simple_spread_env(n_agents=n_agents, max_cycles=max_cycles, local_ratio=local_ratio, seed=seed,
                                      render=render, device=device, lean=lean, **kwargs)
    from torchrl.envs import PettingZooWrapper

    from .lean_mpe import LeanMPEWrapper

    pz_env = module.parallel_env(max_cycles=max_cycles, continuous_actions=continuous_actions,
                                 render_mode="rgb_array" if render else None, **scenario_kwargs)
    group_map = None
    if name == "collect_treasure":
        # TorchRL's collectors write ("collector", "traj_ids"): a group named "collector" (mpe2's
        # agents collector_0, ...) would clash with it, so both groups get a plural name.
        group_map = {f"{kind}s": [a for a in pz_env.possible_agents if a.startswith(kind)]
                     for kind in ("collector", "deposit")}
    wrapper = LeanMPEWrapper if lean else PettingZooWrapper
    env = wrapper(pz_env, categorical_actions=True, use_mask=False, device=device, group_map=group_map)
    if seed is not None:
        env.set_seed(seed)
    return env
