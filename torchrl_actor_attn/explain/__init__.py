"""Visual explanation of the actor-attention policy (Itaya et al., Fig. 4 and Section IV-D).

It explains a policy on any scenario of :func:`~torchrl_actor_attn.envs.make_env`: simple_spread
(the paper's figures, its cooperative scenes), scenarios with several agent groups (agents
coloured by group; :func:`group_attention`: attention mass per source and target group,
``simple_tag``: do the predators look at the prey?), Rover-Tower, whose attention has a right
answer (:func:`partner_attention`, :func:`ground_truth_report`: attention on each rover's true
tower), and ``ac-local``'s attention over the entity slots of each agent's own observation.

What this module gives:

* :func:`explain_episode` plays one seeded episode and records, per step, the world state from the
  simulator (agent and landmark positions), the actions, the actor-attention and, with a critic,
  the critic's attention: an :class:`ExplanationEpisode`.
* :func:`draw_attention_grid` draws the paper's Fig. 4 from it: one row per target agent (panel
  border in the target's colour), one column per step, agents coloured (agent_0 red, agent_1
  green, agent_2 blue, further agents in :data:`AGENT_COLORS`), landmarks black, an arrow from
  the target to every other agent whose shaft width is proportional to the target's attention to
  it and whose value is written on it. :func:`save_attention_gif` makes an animated GIF of the
  whole episode with the same overlay (one frame per step, all targets side by side), and
  :func:`plot_attention_over_time` plots every agent's attention to every other agent across the
  episode, the critic's attention (mean over heads) beside the actor's.
* :func:`find_cooperative_scenes` scans seeded episodes for cooperative scenes (the Table III
  criterion: the target ends at a landmark other than the one nearest its start, while another
  agent takes that one) and ranks them.
* :func:`load_episode` reads the episode file back (format :data:`EPISODE_FORMAT`, older files too), and
  :func:`~torchrl_actor_attn.explain.viewer.write_viewer` (``actor-attn view``) turns it into one
  self-contained HTML page: playback, attention arrows, the source toggle, the timeline.
* :func:`scene_image` is the TensorBoard hook: the Fig. 4 grid of one episode as an ``HxWx3``
  uint8 array (tag ``explain/scene``).
* :func:`faithfulness` checks that the attention is faithful to the policy: masking the input of
  the most-attended other agent must change the action distribution more than masking the
  least-attended one; :func:`rank_agreement` ranks every key by its Captum importance to the
  action and compares that ranking with the attention (top-1 agreement, Kendall's tau), and
  :func:`deletion_curve` masks the others one by one, most-attended first vs at random
  (:func:`plot_deletion_curves` draws both curves); :func:`critic_rank_agreement` does the same
  ranking for MAAC's critic attention, against the importance of each other agent's observation
  and action to ``Q_i``.
* :func:`key_importance` scores every key the attention ranks with Captum (Shapley value sampling,
  feature ablation, integrated gradients) against a stated baseline (``resample``, ``mean``,
  ``zeros``); :func:`cascading_randomization`, :func:`sufficiency_comprehensiveness` and
  :func:`adversarial_attention` are the field's sanity checks of an attention explanation.

**Coordinates.** Everything is drawn by matplotlib (Agg canvas, no display needed) in *fixed world
coordinates* read from the mpe2 world (``world.agents[i].state.p_pos``, ``world.landmarks[k]
.state.p_pos``), ``+x`` right and ``+y`` up, entities as discs of their true radius
(``entity.size``: 0.15 for agents, 0.05 for landmarks), one view for all panels of a figure
(square, fitted to the landmarks and the agents' positions at the drawn steps; the GIF's to every
state of the episode). mpe2's own renderer (``render_rgb``) differs: its
camera re-centres on ``max |p|`` of the current frame every step (the view zooms as the agents
move) while the disc radii stay fixed in pixels, so its frames are not metrically comparable from
step to step. Positions drawn here are the simulator's state exactly (checked by the tests against
the observations).

**Steps.** Step ``s`` (1-based, as in the paper) shows the state in which the agents chose their
``s``-th action, and the attention of that decision: ``agent_pos[s - 1]`` and
``actor_attention[s - 1]``.
"""

from .draw import (
    AGENT_COLOR_NAMES,
    AGENT_COLORS,
    ARROW_COLOR,
    AttentionFigure,
    Panel,
    draw_agent_across_episodes,
    draw_attention_grid,
    parse_steps,
    plot_attention_over_time,
    save_attention_gif,
    scene_image,
)
from .export import write_explanation
from .faithfulness import (
    actor_net,
    critic_net,
    critic_rank_agreement,
    deletion_curve,
    faithfulness,
    faithfulness_report,
    plot_deletion_curves,
    rank_agreement,
    reinitialized_actor,
    reinitialized_critic,
    sample_state_actions,
    sample_states,
)
from .ground_truth import ground_truth_report, partner_attention
from .group_attention import group_attention
from .importance import CriticKeyInputs, KeyInputs, key_importance
from .record import EPISODE_FORMAT, ExplanationEpisode, explain_episode, load_episode
from .sanity import (
    adversarial_attention,
    cascading_randomization,
    logits_given_attention,
    sufficiency_comprehensiveness,
)
from .scenes import CooperativeScene, cooperative_scenes, find_cooperative_scenes

__all__ = [
    "AGENT_COLORS",
    "AGENT_COLOR_NAMES",
    "ARROW_COLOR",
    "EPISODE_FORMAT",
    "AttentionFigure",
    "CooperativeScene",
    "CriticKeyInputs",
    "ExplanationEpisode",
    "KeyInputs",
    "Panel",
    "actor_net",
    "critic_net",
    "critic_rank_agreement",
    "adversarial_attention",
    "cascading_randomization",
    "cooperative_scenes",
    "deletion_curve",
    "draw_agent_across_episodes",
    "draw_attention_grid",
    "explain_episode",
    "faithfulness",
    "faithfulness_report",
    "find_cooperative_scenes",
    "ground_truth_report",
    "group_attention",
    "key_importance",
    "logits_given_attention",
    "load_episode",
    "parse_steps",
    "partner_attention",
    "plot_attention_over_time",
    "plot_deletion_curves",
    "rank_agreement",
    "reinitialized_actor",
    "reinitialized_critic",
    "sample_state_actions",
    "sample_states",
    "save_attention_gif",
    "scene_image",
    "sufficiency_comprehensiveness",
    "write_explanation",
]

