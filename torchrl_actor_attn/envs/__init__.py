"""The mpe2 ``simple_spread`` task as TorchRL environments: the factory, the lean single env,
the batched env and the observation layout; every other mpe2 scenario through :func:`make_env`."""

from .batched import BatchedSimpleSpreadEnv
from .factory import make_simple_spread_env
from .layout import ObservationLayout
from .scenarios import list_scenarios, make_env
from .simple_spread import SimpleSpreadEnv

__all__ = ["BatchedSimpleSpreadEnv", "ObservationLayout", "SimpleSpreadEnv", "list_scenarios", "make_env",
           "make_simple_spread_env"]
