"""The entropy recipes of :class:`~torchrl_actor_attn.objectives.MAACLoss`, torch-free so that
:class:`~torchrl_actor_attn.training.TrainConfig` (and ``actor-attn --help``) can read them cheaply."""

from types import MappingProxyType

# The default entropy recipe, the one that learned on simple_spread: a learned alpha from 0.1 towards
# a target entropy of 1.2 nats with the exact-expectation actor loss. MAAC's fixed alpha = 0.01 with
# the sampled actor loss collapsed the policy entropy within ~200 episodes and did not learn in the
# first 1,000 (results/learning/early_recipe_check.json). TrainConfig's defaults read these names.
ALPHA_INIT = 0.1
FIXED_ALPHA = False
TARGET_ENTROPY = 1.2
ACTOR_LOSS_FORM = "expectation"

#: MAAC's exact entropy setting (Iqbal & Sha, 2019): alpha fixed at 1 / reward_scale = 0.01 and the
#: sampled actor loss. ``MAACLoss.maac(policy, critic)`` applies it.
MAAC_RECIPE = MappingProxyType({"alpha_init": 0.01, "fixed_alpha": True, "actor_loss_form": "sample"})
