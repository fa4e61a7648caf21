"""Measuring a policy: the episode player, :func:`evaluate` (simple_spread: the paper's reward,
collisions, coverage), :func:`evaluate_returns` (any scenario: every agent group's return), the
Tables III-IV cooperation protocol (simple_spread) and the statistics every report uses.

Names are imported on first use (as in the top-level package).
"""

from .._lazy import lazy_exports

# public name -> module that defines it (relative to this package)
_EXPORTS = {
    "play_episode": "episodes",
    "episode_action_key": "episodes",
    "episode_action_keys": "episodes",
    "ReturnsResult": "returns",
    "evaluate_returns": "returns",
    "policy_device": "episodes",
    "EvaluationResult": "evaluator",
    "evaluate": "evaluator",
    "world_metrics": "evaluator",
    "COVERAGE_RADIUS": "evaluator",
    "CooperationResult": "cooperation",
    "cooperative_behaviour": "cooperation",
    "spaced_start": "cooperation",
    "summary_rows": "cooperation",
    "markdown_table": "cooperation",
    "LANDMARK_SPACING": "cooperation",
}

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
