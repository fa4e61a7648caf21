"""Trained policies shipped with the package: ``load_pretrained("ac-head")`` needs no training run.

The shipped models (``ac-head``, ``c-head``) are simple_spread policies (3 agents, the paper's task);
a run on another scenario is loaded from its own checkpoint (:func:`~torchrl_actor_attn.load_policy`).

Each model is two files in this folder, made by
``python scripts/export_pretrained.py CHECKPOINT NAME`` from a committed run:

- ``NAME.pt``: the policy alone (no critic, optimisers, replay buffer or RNG states), a plain
  dict that ``torch.load(..., weights_only=True)`` reads without running code::

      {"format": "torchrl_actor_attn.pretrained", "format_version": 1, "name": NAME,
       "config": {...the run's TrainConfig fields...},
       "policy": {...float32 state dict of make_policy(env, variant, hidden=hidden)...}}

- ``NAME.json``: its provenance — the training command, the commit that added the source
  checkpoint, the 100-episode evaluation with its 95% CI and per-episode values, and the
  export's size and sha256 (checked on every load, so a damaged install is refused).

The critic is not shipped: ``actor-attn explain --pretrained`` records no critic attention.
Importing this module does not import torch (the CLI checks names with it before any work).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from importlib import resources

FORMAT = "torchrl_actor_attn.pretrained"
FORMAT_VERSION = 1
SUPPORTED_FORMAT_VERSIONS = (1,)


def _files():
    return resources.files(__name__)


def available_pretrained() -> list[str]:
    """Names of the shipped models (each has ``NAME.pt`` and its provenance ``NAME.json``).

    Example:
        >>> "ac-head" in available_pretrained()
        True
    """
    names = {p.name[: -len(".pt")] for p in _files().iterdir() if p.name.endswith(".pt")}
    return sorted(n for n in names if _files().joinpath(f"{n}.json").is_file())


def check_pretrained_name(name) -> str:
    """``name`` if a model of that name is shipped; otherwise an error listing the ones that are.

    Example:
        >>> check_pretrained_name("ac-head")
        'ac-head'
        >>> check_pretrained_name("d-head")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: unknown pretrained model 'd-head'; available: ac-head, ...
    """
    if not isinstance(name, str):
        raise TypeError(f"pretrained model name must be a str, got {name!r} ({type(name).__name__})")
    available = available_pretrained()
    if name not in available:
        raise ValueError(f"unknown pretrained model {name!r}; available: {', '.join(available) or '(none)'}")
    return name


def pretrained_info(name: str) -> dict:
    """The provenance of a shipped model (training command, commit, evaluation, export facts).

    Example:
        >>> info = pretrained_info("ac-head")
        >>> info["variant"], info["evaluation"]["episodes"]
        ('ac-head', 100)
    """
    name = check_pretrained_name(name)
    return json.loads(_files().joinpath(f"{name}.json").read_text())


def export_policy(checkpoint: str | os.PathLike, path: str | os.PathLike, name: str) -> dict:
    """Write the policy of a training checkpoint as a pretrained export (format above), atomically.

    Only the policy's weights (as float32) and the run's config are kept. Returns facts for the
    provenance: ``{"file", "bytes", "sha256", "parameters", "dtype", "format", "format_version"}``.

    Example:
        >>> import tempfile, pathlib
        >>> from torchrl_actor_attn.checkpoint import save_checkpoint
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> env = make_simple_spread_env(seed=0)
        >>> config = {"variant": "ac-head", "hidden": 8, "n_agents": 3, "max_cycles": 25, "local_ratio": 0.5}
        >>> _ = save_checkpoint(d / "best.pt", {"config": config, "policy": make_policy(env, hidden=8).state_dict()})
        >>> facts = export_policy(d / "best.pt", d / "tiny.pt", "tiny")
        >>> facts["parameters"], facts["dtype"]
        (4431, 'float32')
        >>> policy, env, config = load_export(d / "tiny.pt", env=env)
        >>> config.hidden
        8
    """
    import torch

    from ..checkpoint import atomic_write_bytes, load_checkpoint
    from ..training.config import TrainConfig

    state = load_checkpoint(checkpoint)
    weights = state.get("policy")
    if not isinstance(weights, dict) or not weights:
        raise ValueError(f"checkpoint {str(checkpoint)!r} holds no policy weights")
    config = {k: v for k, v in state["config"].items() if k in TrainConfig.__dataclass_fields__}
    # clone: a view would save its whole storage; float32 whatever the training precision was
    policy = {k: v.detach().to(torch.float32).clone().contiguous() for k, v in weights.items()}
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "name": name, "config": config,
               "policy": policy}
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    data = buffer.getvalue()
    atomic_write_bytes(path, lambda f: f.write(data))
    return {"file": os.path.basename(os.fspath(path)), "bytes": len(data),
            "sha256": hashlib.sha256(data).hexdigest(), "parameters": sum(v.numel() for v in policy.values()),
            "dtype": "float32", "format": FORMAT, "format_version": FORMAT_VERSION}


def load_export(path: str | os.PathLike, env=None, *, sha256: str | None = None, source: str | None = None):
    """Rebuild the policy of an export file: ``(policy, env, config)``, like ``training.load_policy``.

    Args:
        path: an export written by :func:`export_policy`.
        env: the env to build the policy for; by default a new ``make_simple_spread_env`` with the
            export's ``n_agents``, ``max_cycles`` and ``local_ratio``.
        sha256: when given, the file's bytes must have this hash.
        source: how to name the file in messages (default: its path).

    Raises:
        CheckpointError: the file is missing, damaged (hash), not an export of a supported format
            version, or its weights do not fit the policy its config describes.
        ValueError: ``env`` has another number of agents than the export was trained with.
    """
    import torch

    from ..checkpoint import CheckpointError, load_state_dict_checked
    from ..envs import make_simple_spread_env
    from ..envs.utils import env_dims
    from ..modules.actor import make_policy
    from ..training.config import TrainConfig

    source = source or str(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as err:
        raise CheckpointError(f"pretrained export {source!r} cannot be read: {err.strerror or err}") from err
    if sha256 is not None and hashlib.sha256(data).hexdigest() != sha256:
        raise CheckpointError(f"pretrained export {source!r} is damaged or was replaced: its sha256 differs "
                              "from the one in its provenance file")
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for corrupt/unsafe files
        raise CheckpointError(f"pretrained export {source!r} is corrupt or unsafe to load "
                              f"({type(err).__name__})") from err
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise CheckpointError(f"{source!r} is not a pretrained export ({FORMAT})")
    if state.get("format_version") not in SUPPORTED_FORMAT_VERSIONS:
        raise CheckpointError(
            f"pretrained export {source!r} has format version {state.get('format_version')!r}; this version "
            f"reads {', '.join(map(str, SUPPORTED_FORMAT_VERSIONS))}"
        )
    config = TrainConfig.from_dict(state["config"], strict=False)
    if env is None:
        env = make_simple_spread_env(n_agents=config.n_agents, max_cycles=config.max_cycles,
                                     local_ratio=config.local_ratio)
    else:
        n_agents = env_dims(env)[1]
        if n_agents != config.n_agents:
            raise ValueError(f"pretrained export {source!r} was trained with n_agents={config.n_agents}; "
                             f"the env has {n_agents} agents")
    policy = make_policy(env, config.variant, hidden=config.hidden, actor_attention=config.actor_attention)
    load_state_dict_checked(policy, state.get("policy"), source, f"{config.variant!r} policy")
    return policy, env, config


def load_pretrained(name: str, env=None):
    """A shipped trained policy, ready to run: ``(policy, env, config)``, like ``training.load_policy``.

    Args:
        name: one of :func:`available_pretrained` (``"ac-head"``, ...); see :func:`pretrained_info`
            for its provenance and evaluation.
        env: the env to build the policy for (default: a new simple_spread env of the export's
            ``n_agents``, ``max_cycles`` and ``local_ratio``).

    Example:
        >>> from torchrl_actor_attn import evaluate
        >>> policy, env, config = load_pretrained("ac-head")
        >>> r = evaluate(policy, env=env, episodes=1, seed=0)
        >>> r.episode_paper_mean_reward == pretrained_info("ac-head")["evaluation"]["episode_paper_mean_reward"][:1]
        True
    """
    info = pretrained_info(name)
    with resources.as_file(_files().joinpath(f"{name}.pt")) as path:
        return load_export(path, env, sha256=info["export"]["sha256"], source=f"pretrained:{name}")
