"""Training with MAAC's recipe on any scenario of :func:`~torchrl_actor_attn.envs.make_env` (every
mpe2 scenario and Rover-Tower, with all their agent groups; simple_spread, the paper's task, by
default and through its lean, batched env) and any variant: config, components, trainer,
TensorBoard monitoring, preemption-safe checkpoints and resume, and the trained networks rebuilt
from a run's checkpoint (:func:`load_policy`, :func:`load_critic`).

Names are imported on first use (as in the top-level package), so that the CLI can read
:class:`TrainConfig` for ``actor-attn --help`` without importing torch and TorchRL.
"""

from .._lazy import lazy_exports

# public name -> module that defines it (relative to this package)
_EXPORTS = {
    "MAACUpdater": "components",
    "RewardNormalizer": "components",
    "build_components": "components",
    "clip_grad_norm_per_agent": "components",
    "bfloat16_gemms_in_float32": "bfloat16",
    "computes_bfloat16_in_float32": "bfloat16",
    "has_fast_bfloat16": "bfloat16",
    "resolve_precision": "bfloat16",
    "make_maac_updater": "components",
    "resolve_device": "components",
    "TensorboardLogger": "monitoring",
    "TrainingMonitor": "monitoring",
    "TrainConfig": "config",
    "Trainer": "trainer",
    "load_policy": "restore",
    "load_critic": "restore",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
