"""Losses: :class:`MAACLoss`, MAAC's soft actor-critic objective on TorchRL's ``DiscreteSACLoss``,
for one agent group or across several (an actor and critic from
:func:`~torchrl_actor_attn.make_policy` and :func:`~torchrl_actor_attn.make_critic` on any scenario),
with the entropy recipes (:mod:`.recipe`); for continuous actions, TorchRL's stock ``SACLoss``
with the group's keys set (:func:`continuous_sac_loss`; across groups its small subclass
:class:`CrossGroupSACLoss`).

Imported on first use, so that :mod:`.recipe` (read by the torch-free ``TrainConfig``) does not
pull in torch.
"""

from .._lazy import lazy_exports

__all__ = ["CrossGroupSACLoss", "MAACLoss", "continuous_sac_loss"]

__getattr__, __dir__ = lazy_exports(__name__, {"MAACLoss": "maac", "continuous_sac_loss": "sac",
                                               "CrossGroupSACLoss": "sac"})
