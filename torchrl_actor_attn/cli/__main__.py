"""``python -m torchrl_actor_attn.cli``: the ``actor-attn`` command."""

import sys

from . import main

sys.exit(main())
