"""What the subcommands share: flags of :class:`TrainConfig`, the policy source (CHECKPOINT or
``--pretrained NAME``) and the command line recorded in every report.

Torch-free at import time, like the whole CLI: ``actor-attn --help`` answers in a fraction of a second.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import types
import typing
from pathlib import Path
from typing import Any

from .._paths import portable_arg
from ..pretrained import available_pretrained, check_pretrained_name
from ..training.config import PRESETS, TrainConfig


def parse_bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def parse_json_object(text: str) -> dict[str, Any]:
    """A JSON object given on the command line, e.g. ``'{"num_adversaries": 2}'``."""
    import json

    try:
        value = json.loads(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"expected a JSON object such as '{{\"N\": 4}}', got {text!r} ({err})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object such as '{{\"N\": 4}}', got {text!r}")
    return value


def parse_optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def add_config_arguments(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """One ``--flag`` per :class:`TrainConfig` field (but ``skip``), documented by the field's help text."""
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        if f.name in skip:
            continue
        hint = hints[f.name]
        if hint is bool:
            kind = parse_bool
        elif typing.get_origin(hint) is dict:
            kind = parse_json_object
        elif typing.get_origin(hint) in (typing.Union, types.UnionType):
            kind = parse_optional_float if float in typing.get_args(hint) else str
        else:
            kind = hint
        parser.add_argument(
            "--" + f.name.replace("_", "-"), dest=f.name, type=kind, default=None,
            help=f"{f.metadata['help']} (default: {f.default_factory() if f.default is dataclasses.MISSING else f.default})",
        )
    parser.add_argument("--preset", choices=sorted(PRESETS), default=None,
                        help="start from a named set of settings, under any flag given: "
                             + "; ".join(f"{k}: {', '.join(f'{n}={v}' for n, v in p.items())}"
                                         for k, p in PRESETS.items()))


def config_from_args(args: argparse.Namespace, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """The :class:`TrainConfig` settings given on the command line (``--preset`` first, then every
    flag given explicitly), as a dict; the one place that turns flags into settings.

    Example:
        >>> p = argparse.ArgumentParser(); add_config_arguments(p)
        >>> config_from_args(p.parse_args(["--preset", "maac", "--batch-size", "512"]))
        {'num_envs': 1, 'batch_size': 512, 'precision': 'float32'}
    """
    preset = getattr(args, "preset", None)
    settings = dict(PRESETS[preset]) if preset is not None else {}
    settings.update({f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                     if f.name not in skip and getattr(args, f.name, None) is not None})
    return settings


def command_line(args: argparse.Namespace) -> str:
    """The command line as run, for reports and ``command.txt``, with repository-relative paths."""
    return shlex.join(["actor-attn", *(portable_arg(a) for a in getattr(args, "argv", sys.argv[1:]))])


# -- the policy of eval/explain/scenes/faithfulness/cooperate: CHECKPOINT or --pretrained NAME ----


def add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the policy source of a subcommand: positional CHECKPOINT or ``--pretrained NAME`` (exactly one)."""
    names = ", ".join(available_pretrained())
    parser.add_argument("checkpoint", nargs="?", default=None,
                        help="a training checkpoint (RUN_DIR/best.pt or last.pt); or use --pretrained")
    parser.add_argument("--pretrained", metavar="NAME", default=None,
                        help=f"a trained policy shipped with the package instead of CHECKPOINT ({names}); "
                             "default outputs go to the working directory")


def check_policy_source(args: argparse.Namespace) -> None:
    """Exactly one of CHECKPOINT and ``--pretrained NAME``, NAME a shipped model (torch-free, before any work)."""
    if args.checkpoint is None and args.pretrained is None:
        raise ValueError("the following arguments are required: checkpoint (or --pretrained NAME, one of "
                         f"{', '.join(available_pretrained())})")
    if args.checkpoint is not None and args.pretrained is not None:
        raise ValueError(f"give CHECKPOINT or --pretrained NAME, not both (got {args.checkpoint!r} and "
                         f"--pretrained {args.pretrained!r})")
    if args.pretrained is not None:
        check_pretrained_name(args.pretrained)


def default_policy_output(args: argparse.Namespace, suffix: str) -> Path:
    """A default output file: beside CHECKPOINT, or ``NAME<suffix>`` in the working directory for a
    pretrained policy (never inside the installed package).

    Example:
        >>> ns = argparse.Namespace
        >>> default_policy_output(ns(checkpoint="runs/a/best.pt", pretrained=None), ".eval.json").as_posix()
        'runs/a/best.eval.json'
        >>> default_policy_output(ns(checkpoint=None, pretrained="ac-head"), ".eval.json").as_posix()
        'ac-head.eval.json'
    """
    if args.pretrained is not None:
        return Path(f"{args.pretrained}{suffix}")
    return Path(args.checkpoint).with_suffix(suffix)


def load_policy_from_args(args: argparse.Namespace, *, simple_spread_only: str | None = None):
    """The policy a subcommand runs: ``(policy, env, config, source)`` from CHECKPOINT or ``--pretrained``.

    ``source`` is what the reports record: ``{"checkpoint": PATH}`` or
    ``{"checkpoint": None, "pretrained": NAME}``. Wire a new subcommand with
    :func:`add_policy_arguments` and this function. ``simple_spread_only``: the command's name,
    for a command that measures simple_spread only; a checkpoint of another scenario is refused.
    """
    check_policy_source(args)
    if args.pretrained is not None:
        from ..pretrained import load_pretrained

        policy, env, config = load_pretrained(args.pretrained)
        return policy, env, config, {"checkpoint": None, "pretrained": args.pretrained}
    from ..checkpoint import CheckpointError
    from ..training.restore import load_policy

    if not Path(args.checkpoint).exists() and args.checkpoint in available_pretrained():
        raise CheckpointError(f"checkpoint {args.checkpoint!r} does not exist; for the shipped model of that "
                              f"name use --pretrained {args.checkpoint}")
    policy, env, config = load_policy(args.checkpoint)
    if simple_spread_only and config.scenario != "simple_spread":
        raise ValueError(f"actor-attn {simple_spread_only} works on simple_spread runs; {args.checkpoint!r} trained on "
                         f"{config.scenario!r} (actor-attn eval measures every scenario)")
    return policy, env, config, {"checkpoint": str(args.checkpoint)}


def load_critic_from_args(args: argparse.Namespace, env):
    """The trained critic of CHECKPOINT (``None`` without a critic head); ``None`` for ``--pretrained``,
    whose exports hold no critic, and with ``--no-critic``."""
    if args.pretrained is not None or args.no_critic:
        return None
    from ..checkpoint import CheckpointError
    from ..training.restore import load_critic

    try:
        return load_critic(args.checkpoint, env)
    except CheckpointError as err:  # e.g. the policy-only policy.pt that report --out keeps
        raise CheckpointError(f"{err}; pass --no-critic to leave the critic's attention out") from err


def no_critic_note(args: argparse.Namespace) -> None:
    if args.pretrained is not None:
        print(f"note: pretrained {args.pretrained!r} ships no critic; the critic's attention is not recorded")
