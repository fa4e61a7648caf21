"""What a command-line process of the package sets up before it works (never the library itself)."""

from __future__ import annotations

#: Upstream warnings that a user of the command cannot act on (the library itself filters nothing).
UPSTREAM_NOISE = (
    # torchrl tests its PettingZoo wrapper with 1.24.3; this package pins and tests 1.27 (mpe2's).
    (UserWarning, r"PettingZoo in TorchRL is tested using version"),
)


def quiet_upstream() -> None:
    """Silence, for a command-line process only, what upstream prints that the user cannot act on.

    The warnings of :data:`UPSTREAM_NOISE`, and torchrl's INFO log lines ("Initialized
    LazyTensorStorage ..."), which it writes straight to the console and so through a progress bar;
    its warnings still show. An ``RL_LOGGING_LEVEL`` the user set is kept. Set before torchrl is
    imported, and inherited by worker processes through the environment.
    """
    import os
    import warnings

    for category, message in UPSTREAM_NOISE:
        warnings.filterwarnings("ignore", message=message, category=category)
    os.environ.setdefault("RL_LOGGING_LEVEL", "WARNING")
