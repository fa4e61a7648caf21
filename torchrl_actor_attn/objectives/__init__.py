"""Losses: :class:`MAACLoss`, MAAC's soft actor-critic objective on TorchRL's ``DiscreteSACLoss``."""

from .maac import MAACLoss

__all__ = ["MAACLoss"]
