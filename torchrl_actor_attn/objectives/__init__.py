"""Losses: :class:`MAACLoss`, MAAC's soft actor-critic objective on TorchRL's ``DiscreteSACLoss``.

Imported on first use, so that :mod:`.recipe` (read by the torch-free ``TrainConfig``) does not
pull in torch.
"""

import importlib

__all__ = ["MAACLoss"]


def __getattr__(name: str):
    if name != "MAACLoss":
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = importlib.import_module(".maac", __name__).MAACLoss
    globals()[name] = value
    return value
