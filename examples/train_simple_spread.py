"""Train an actor-attention variant on PettingZoo's simple_spread with TensorBoard monitoring.

Same options as ``actor-attn train`` (see ``--help``); for example::

    python examples/train_simple_spread.py --variant ac-head --episodes 10000 --seed 0
    tensorboard --logdir runs

The run folder ``runs/simple_spread__<variant>__<seed>__<time>/`` holds ``config.json``, the
TensorBoard events (``tb/``), ``last.pt`` / ``best.pt`` and ``summary.json``. Resume a killed run
with ``--resume RUN_DIR``.
"""

import sys

from torchrl_actor_attn.cli import main

if __name__ == "__main__":  # the collector may spawn worker processes: keep the guard
    sys.exit(main(["train", *sys.argv[1:]]))
