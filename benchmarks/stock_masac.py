"""TorchRL's stock multi-agent SAC on a continuous-action scenario, trained by this package's Trainer.

The baseline of docs/continuous.md: the modules of TorchRL's ``sota-implementations/multiagent/sac.py``
(an MLP actor per agent, ``MultiAgentMLP`` with shared parameters and Tanh, a ``TanhNormal`` head;
a centralised ``MultiAgentMLP`` critic on every agent's observation and action) in the stock
``SACLoss``, run by :class:`~torchrl_actor_attn.training.Trainer` (``modules=``), so that collection,
replay, updates, evaluation and the run folder are those of ``actor-attn train`` with the same
flags. Only the two modules differ from the ac-head and c-head runs beside it.

Usage (the flags of ``actor-attn train``; ``--variant`` only names the run, ``no-head`` by default):
    python benchmarks/stock_masac.py --scenario-kwargs '{"continuous_actions": true}' --episodes 20000 \\
        --num-qvalue-nets 2 --seed 0 --run-dir runs/continuous/stock-masac__s0
    python benchmarks/stock_masac.py --resume runs/continuous/stock-masac__s0
    python benchmarks/stock_masac.py --eval runs/continuous/stock-masac__s0/best.pt --episodes 100
        (what ``actor-attn eval`` writes, beside the checkpoint: it cannot rebuild these modules)
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys


def stock_modules(env, hidden: int):
    """TorchRL multi-agent SAC's policy and centralised critic for ``env``'s one continuous group."""
    import torch
    from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal

    (group,) = env.group_map
    spec = env.full_action_spec[group, "action"]
    n, d = spec.shape[-2:]
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    actor_net = torch.nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=2 * d, n_agents=n, centralised=False, share_params=True,
                      depth=2, num_cells=hidden, activation_class=torch.nn.Tanh),
        NormalParamExtractor(),
    )
    low, high = (b.reshape(-1, n, d)[0].clone() for b in (spec.space.low, spec.space.high))
    policy = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[(group, "observation")], out_keys=[(group, "loc"), (group, "scale")]),
        spec=spec, in_keys=[(group, "loc"), (group, "scale")], out_keys=[(group, "action")],
        distribution_class=TanhNormal, distribution_kwargs={"low": low, "high": high},
        return_log_prob=True, log_prob_key=(group, "action_log_prob"),
    )
    critic = TensorDictSequential(
        TensorDictModule(lambda obs, act: torch.cat([obs, act], dim=-1),
                         in_keys=[(group, "observation"), (group, "action")], out_keys=[(group, "obs_action")]),
        TensorDictModule(
            MultiAgentMLP(n_agent_inputs=obs_dim + d, n_agent_outputs=1, n_agents=n, centralised=True, share_params=True,
                          depth=2, num_cells=hidden, activation_class=torch.nn.Tanh),
            in_keys=[(group, "obs_action")], out_keys=[(group, "state_action_value")]),
    )
    return policy, critic


def evaluate_checkpoint(checkpoint: str, episodes: int, seed: int, command: str) -> dict:
    """``actor-attn eval``'s report for a checkpoint of this script: the policy rebuilt from the stock
    modules, evaluated on the same seeded simple_spread episodes."""
    from torchrl_actor_attn.checkpoint import load_checkpoint, load_state_dict_checked
    from torchrl_actor_attn.evaluation.evaluator import evaluate
    from torchrl_actor_attn.training import TrainConfig
    from torchrl_actor_attn.training.components import make_training_env

    state = load_checkpoint(checkpoint)
    config = TrainConfig.from_dict(state["config"], strict=False)
    env = make_training_env(config)
    policy, _ = stock_modules(env, config.hidden)
    load_state_dict_checked(policy, state.get("policy"), checkpoint, "stock multi-agent SAC policy")
    result = evaluate(policy, env=env, episodes=episodes, seed=seed)
    return {"checkpoint": checkpoint, "variant": "stock-masac", "command": command, **result.to_dict()}


def main(argv: list[str] | None = None) -> int:
    from torchrl_actor_attn.cli._common import (
        add_config_arguments,
        config_from_args,
        portable_arg,
    )
    from torchrl_actor_attn.training.config import TrainConfig, resumed_config

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_config_arguments(parser)
    parser.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue the run in RUN_DIR")
    parser.add_argument("--eval", metavar="CHECKPOINT", default=None,
                        help="evaluate a checkpoint of this script instead (writes CHECKPOINT's .eval.json)")
    parser.add_argument("--seed-eval", type=int, default=0, help="first episode seed of --eval")
    args = parser.parse_args(argv)
    command = shlex.join(["python", "benchmarks/stock_masac.py", *map(portable_arg, sys.argv[1:] if argv is None else argv)])
    if args.eval is not None:
        from pathlib import Path

        from torchrl_actor_attn.checkpoint import atomic_write_text

        episodes = 100 if args.episodes is None else args.episodes
        report = evaluate_checkpoint(args.eval, episodes, args.seed_eval, command)
        out = Path(args.eval).with_suffix(".eval.json")
        atomic_write_text(out, json.dumps(report, indent=2))
        print(f"stock-masac: paper_mean_reward {report['paper_mean_reward']:.3f} over {episodes} episodes; written: {out}")
        return 0
    settings = config_from_args(args)
    settings.setdefault("variant", "no-head")
    config = resumed_config(args.resume, settings) if args.resume else TrainConfig.from_dict(settings).validate()
    if not config.continuous:
        parser.error("the stock multi-agent SAC is for continuous actions: --scenario-kwargs '{\"continuous_actions\": true}'")

    from torchrl_actor_attn.training import Trainer

    trainer = Trainer(config, resume=args.resume is not None, modules=lambda env: stock_modules(env, config.hidden))
    print(f"run folder: {trainer.run_dir}")
    summary = trainer.run(command=command)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, dict)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
