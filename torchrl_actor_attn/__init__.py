"""torchrl_actor_attn: explainable attention-based multi-agent RL (Itaya et al.) as TorchRL components.

The paper's actor-attention policy and its variants (:data:`VARIANTS`: Tables I-II, MAAC's
uniform-attention controls, the decentralised ``ac-local``) with MAAC's attention critic or a
centralised MLP critic, trained, evaluated and explained on every mpe2 scenario with all its agent
groups (simple_spread, the paper's task, by default; simple_tag, collect_treasure, ...) and on
MAAC's Rover-Tower.

The library mirrors TorchRL's layout, in layers that only import downwards (``tests/test_layering.py``):
:mod:`.envs` (every scenario as a TorchRL env), :mod:`.modules` (the actor-attention policy, the
critics, the scripted controllers), :mod:`.objectives` (:class:`MAACLoss`), :mod:`.evaluation`
(episodes, :func:`evaluate`, every group's return, the cooperation protocol, statistics), :mod:`.explain`, :mod:`.training` and
:mod:`.pretrained`. The paper's experiments (:mod:`.experiments`: sweep, report) and the
``actor-attn`` command (:mod:`.cli`) are applications on top of it.

Names are imported on first use, so that ``import torchrl_actor_attn`` (and ``actor-attn --help``)
does not pay for torch and TorchRL until something needs them.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys

from ._lazy import lazy_exports

# public name -> submodule that defines it
_EXPORTS = {
    "ActorAttention": "modules.actor",
    "ActorAttentionNet": "modules.actor",
    "make_policy": "modules.actor",
    "AttentionCritic": "modules.critic",
    "AttentionCriticNet": "modules.critic",
    "CentralisedMLPCriticNet": "modules.critic",
    "MLPCritic": "modules.critic",
    "make_critic": "modules.critic",
    "AgentGroupSpec": "modules.groups",
    "CrossGroupActorAttention": "modules.actor",
    "CrossGroupAttentionCritic": "modules.critic",
    "CrossGroupMLPCritic": "modules.critic",
    "BatchedSimpleSpreadEnv": "envs.batched",
    "ObservationLayout": "envs.layout",
    "SimpleSpreadEnv": "envs.simple_spread",
    "make_simple_spread_env": "envs.factory",
    "make_env": "envs.scenarios",
    "list_scenarios": "envs.scenarios",
    "MAACLoss": "objectives.maac",
    "VARIANTS": "variants",
    "Variant": "variants",
    "get_variant": "variants",
    "evaluate": "evaluation.evaluator",
    "EvaluationResult": "evaluation.evaluator",
    "play_episode": "evaluation.episodes",
    "load_pretrained": "pretrained",
    "available_pretrained": "pretrained",
    "pretrained_info": "pretrained",
    "resolve_device": "training.components",
    "load_policy": "training.restore",
    "load_critic": "training.restore",
    "cooperative_behaviour": "evaluation.cooperation",
    "CooperationResult": "evaluation.cooperation",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)


# Module paths of the flat 0.1 layout, kept importable (``from torchrl_actor_attn.env import ...``).
_MOVED = {
    "env": "envs",
    "actor": "modules.actor",
    "critic": "modules.critic",
    "loss": "objectives.maac",
    "monitoring": "training.monitoring",
    # moved in 0.2 (see CHANGELOG.md)
    "episodes": "evaluation.episodes",
    "cooperation": "evaluation.cooperation",
    "scripted": "modules.scripted",
    "sweep": "experiments.sweep",
    "report": "experiments.report",
}


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves an old module path to the module that now holds its contents."""

    def find_spec(self, fullname, path, target=None):
        prefix, _, leaf = fullname.rpartition(".")
        if prefix != __name__ or leaf not in _MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return importlib.import_module(f"{__name__}.{_MOVED[spec.name.rpartition('.')[2]]}")

    def exec_module(self, module) -> None:
        pass  # the target module is already executed


if not any(isinstance(f, _MovedModuleFinder) for f in sys.meta_path):
    sys.meta_path.append(_MovedModuleFinder())
