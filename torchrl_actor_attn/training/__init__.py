"""Training on simple_spread with MAAC's schedule: config, components, trainer, TensorBoard monitoring.

Names are imported on first use (as in the top-level package), so that the CLI can read
:class:`TrainConfig` for ``actor-attn --help`` without importing torch and TorchRL.
"""

import importlib

# public name -> module that defines it (relative to the package)
_EXPORTS = {
    "MAACUpdater": ".training.components",
    "RewardNormalizer": ".training.components",
    "build_components": ".training.components",
    "clip_grad_norm_per_agent": ".training.components",
    "make_maac_updater": ".training.components",
    "resolve_device": ".training.components",
    "TensorboardLogger": ".training.monitoring",
    "TrainingMonitor": ".training.monitoring",
    "TrainConfig": ".training.config",
    "Trainer": ".training.trainer",
    "load_policy": ".checkpoint",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module, "torchrl_actor_attn"), name)
    globals()[name] = value  # later look-ups skip this hook
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
