"""The paper's experiments as applications of the library: a sweep of variants x seeds on any
scenario (:mod:`.sweep`) and its report: simple_spread's Tables I-IV (:mod:`.report`, with the
paper's reference values as package data, ``paper_reference.json``), every agent group's return on
another scenario (:mod:`.scenario_report`).

Nothing in the library imports this package; it builds on :mod:`~torchrl_actor_attn.training`,
:mod:`~torchrl_actor_attn.evaluation` and :mod:`~torchrl_actor_attn.pretrained`.
"""
