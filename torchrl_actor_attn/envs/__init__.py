"""The mpe2 ``simple_spread`` task as TorchRL environments: the factory, the lean single env,
the batched env and the observation layout."""

from .batched import BatchedSimpleSpreadEnv
from .factory import make_simple_spread_env
from .layout import ObservationLayout
from .simple_spread import SimpleSpreadEnv

__all__ = ["BatchedSimpleSpreadEnv", "ObservationLayout", "SimpleSpreadEnv", "make_simple_spread_env"]
