"""The paper's experiments as applications of the library: a sweep of variants x seeds
(:mod:`.sweep`) and its report (:mod:`.report`; on another scenario :mod:`.scenario_report`), with the paper's reference values as package data
(``paper_reference.json``).

Nothing in the library imports this package; it builds on :mod:`~torchrl_actor_attn.training`,
:mod:`~torchrl_actor_attn.evaluation` and :mod:`~torchrl_actor_attn.pretrained`.
"""
