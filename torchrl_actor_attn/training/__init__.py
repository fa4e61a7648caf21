"""Training on simple_spread with MAAC's schedule: config, components, trainer, TensorBoard monitoring."""

from ..checkpoint import load_policy
from .components import RewardNormalizer, build_components, clip_grad_norm_per_agent
from .config import TrainConfig
from .trainer import Trainer

__all__ = ["RewardNormalizer", "TrainConfig", "Trainer", "build_components", "clip_grad_norm_per_agent", "load_policy"]
