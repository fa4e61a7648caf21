"""Training on simple_spread with MAAC's schedule: config, components, trainer, TensorBoard monitoring."""

from ..checkpoint import load_policy
from .components import (
    MAACUpdater,
    RewardNormalizer,
    build_components,
    clip_grad_norm_per_agent,
    make_maac_updater,
)
from .config import TrainConfig
from .monitoring import TensorboardLogger, TrainingMonitor
from .trainer import Trainer

__all__ = ["MAACUpdater", "RewardNormalizer", "TensorboardLogger", "TrainConfig", "Trainer", "TrainingMonitor",
           "build_components", "clip_grad_norm_per_agent", "load_policy", "make_maac_updater"]
