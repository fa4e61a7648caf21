"""Atomic, code-free checkpoints: write to a temp file and rename; load with ``weights_only=True``."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: truncated, tampered with, or from another configuration."""


def _file_mode() -> int:
    """The mode ``open()`` would give a new file (``0o666`` less the umask); mkstemp's is ``0o600``."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


_FILE_MODE = _file_mode()


def atomic_write_bytes(path: str | os.PathLike, write) -> Path:
    """Call ``write(file_object)`` on a temp file beside ``path``, fsync it, then rename it over ``path``.

    A crash at any point leaves either the old file or the new one, never a partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (temp file + rename).

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a.json"
        >>> _ = atomic_write_text(p, "{}")
        >>> p.read_text()
        '{}'
    """
    return atomic_write_bytes(path, lambda f: f.write(text.encode()))


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> Path:
    """Save ``state`` (tensors, state dicts, numbers, strings, lists, dicts) atomically.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "ck.pt"
        >>> _ = save_checkpoint(p, {"config": {"variant": "ac-head"}, "w": torch.ones(2)})
        >>> load_checkpoint(p, expect={"variant": "ac-head"})["w"]
        tensor([1., 1.])
    """
    payload = {"format_version": FORMAT_VERSION, **state}
    return atomic_write_bytes(path, lambda f: torch.save(payload, f))


def load_checkpoint(path: str | os.PathLike, expect: dict[str, Any] | None = None) -> dict[str, Any]:
    """Load a checkpoint without executing code and check it matches ``expect``.

    Args:
        path: the checkpoint file.
        expect: config entries (e.g. ``{"variant": "ac-head", "n_agents": 3}``) that must equal the
            checkpoint's ``config`` entries.

    Raises:
        CheckpointError: the file is missing, truncated, not a checkpoint of this format, or its
            config differs from ``expect``.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for corrupt/unsafe files
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt, truncated or unsafe to load ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''})"
        ) from err
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION or "config" not in state:
        raise CheckpointError(f"{str(path)!r} is not a torchrl_actor_attn checkpoint (format {FORMAT_VERSION})")
    config = state["config"]
    for key, value in (expect or {}).items():
        if config.get(key) != value:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was made with {key}={config.get(key)!r}, expected {key}={value!r}"
            )
    return state


# -- rebuilding trained modules from a run's checkpoint ------------------------------------


def load_policy(checkpoint: str | os.PathLike, env=None):
    """Rebuild the trained policy (and its env) from a checkpoint: ``(policy, env, config)``."""
    from .envs import make_simple_spread_env
    from .modules.actor import make_policy
    from .training.config import TrainConfig

    state = load_checkpoint(checkpoint)
    config = TrainConfig(**{k: v for k, v in state["config"].items() if k in TrainConfig.__dataclass_fields__})
    env = env or make_simple_spread_env(
        n_agents=config.n_agents, max_cycles=config.max_cycles, local_ratio=config.local_ratio
    )
    policy = make_policy(env, config.variant, hidden=config.hidden)
    try:
        policy.load_state_dict(state["policy"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r} holds no policy for {config.variant!r}: {err}") from err
    return policy, env, config


def load_critic(checkpoint: str | os.PathLike, env):
    """The *trained* attention critic of a checkpoint, or ``None`` when the variant has no critic head.

    The checkpoint's loss state holds the trained critic parameters under
    ``qvalue_network_params.*`` (stacked over the Q-networks; network 0 is taken); they are loaded
    into a fresh :func:`~torchrl_actor_attn.make_critic` of the checkpoint's variant.
    """
    from .modules.critic import make_critic
    from .variants import get_variant

    state = load_checkpoint(checkpoint)
    config = state["config"]
    if not get_variant(config["variant"]).critic_head:
        return None
    critic = make_critic(env, config["variant"], hidden=config["hidden"], n_heads=config["n_heads"])
    prefix = "qvalue_network_params."
    params = {k[len(prefix):]: v[0] for k, v in state.get("loss", {}).items() if k.startswith(prefix)}
    try:
        critic.load_state_dict(params)
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r} holds no critic for {config['variant']!r}: {err}") from err
    return critic.eval()

