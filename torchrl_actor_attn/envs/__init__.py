"""Every mpe2 scenario, and MAAC's Rover-Tower, as TorchRL environments with discrete actions.

* :func:`make_env` builds any scenario of :func:`list_scenarios` (mpe2's ``simple``,
  ``simple_adversary``, ``simple_crypto``, ``simple_formation``, ``simple_line``,
  ``simple_push``, ``simple_reference``, ``simple_speaker_listener``, ``simple_spread``,
  ``simple_tag``, ``simple_world_comm``, ``collect_treasure``, and ``rover_tower`` written on
  mpe2's core: :mod:`.rover_tower`), its agents in TorchRL's agent groups: one group
  (``simple_spread``: ``agent``) or several (``simple_tag``: ``adversary`` and ``agent``;
  ``rover_tower``: ``rover`` and ``tower``; ``collect_treasure``: ``collectors`` and
  ``deposits``). Scenarios other than simple_spread step through the lean PettingZoo wrapper
  (:mod:`.lean_mpe`).
* simple_spread, the paper's task, has its own fast paths: :func:`make_simple_spread_env`, the
  lean single env :class:`SimpleSpreadEnv`, the batched :class:`BatchedSimpleSpreadEnv` and its
  :class:`ObservationLayout`.
* what the models read of an env: :func:`~torchrl_actor_attn.envs.specs.group_specs` (every
  group's sizes, action spec and, for ``ac-local``, its
  :class:`~torchrl_actor_attn.envs.entities.EntityLayout`: the entity slots declared per scenario
  and group).
"""

from .batched import BatchedSimpleSpreadEnv
from .factory import make_simple_spread_env
from .layout import ObservationLayout
from .scenarios import list_scenarios, make_env
from .simple_spread import SimpleSpreadEnv

__all__ = ["BatchedSimpleSpreadEnv", "ObservationLayout", "SimpleSpreadEnv", "list_scenarios", "make_env",
           "make_simple_spread_env"]
