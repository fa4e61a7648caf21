"""A trained run's networks rebuilt from its checkpoint: :func:`load_policy`, :func:`load_critic`.

They sit in :mod:`.training` (not in :mod:`~torchrl_actor_attn.checkpoint`, the file format
below every layer) because a checkpoint's config is a :class:`~.config.TrainConfig`.
"""

from __future__ import annotations

import os

import torch

from ..checkpoint import CheckpointError, load_checkpoint, load_state_dict_checked
from ..modules.actor import make_policy
from ..modules.critic import make_critic
from ..variants import get_variant
from .components import make_training_env, resolve_device
from .config import TrainConfig


def _target_device(device) -> torch.device:
    """Where a rebuilt module goes: host memory by default, else ``resolve_device(device)``."""
    if device is None:
        return torch.device("cpu")
    return resolve_device(device)


def load_policy(checkpoint: str | os.PathLike, env=None, *, device: str | torch.device | None = None):
    """Rebuild the trained policy (and its env) from a checkpoint: ``(policy, env, config)``.

    Args:
        checkpoint: a run's ``last.pt`` or ``best.pt``, written on any device.
        env: the env to build the policy for (default: a new one of the checkpoint's config).
        device: where the policy is built (``"cpu"``, ``"cuda"``, ``"cuda:K"``, ``"auto"`` or a
            ``torch.device``); default the CPU, whatever the run trained on. The env stays on the
            CPU: :func:`~torchrl_actor_attn.evaluate` and ``play_episode`` move observations to
            the policy's device and actions back.

    Example:
        >>> import tempfile
        >>> from torchrl_actor_attn.training import TrainConfig, Trainer
        >>> cfg = TrainConfig(episodes=4, batch_size=32, hidden=8, n_heads=2, eval_every=0, progress=False,
        ...                   device="cpu", run_dir=tempfile.mkdtemp())
        >>> _ = Trainer(cfg).run()
        >>> policy, env, config = load_policy(f"{cfg.run_dir}/last.pt")
        >>> next(policy.parameters()).device, config.hidden
        (device(type='cpu'), 8)
    """
    target = _target_device(device)
    state = load_checkpoint(checkpoint, map_location=target)
    config = TrainConfig.from_dict(state["config"], strict=False)
    env = env or make_training_env(config)
    policy = make_policy(env, config.variant, hidden=config.hidden, actor_attention=config.actor_attention).to(target)
    try:
        load_state_dict_checked(policy, state.get("policy"), checkpoint, f"{config.variant!r} policy")
    except CheckpointError as err:
        raise CheckpointError(f"{err} (it holds no policy for {config.variant!r})") from err
    return policy, env, config


def load_critic(checkpoint: str | os.PathLike, env, *, device: str | torch.device | None = None):
    """The *trained* attention critic of a checkpoint, or ``None`` when the variant has no critic head.

    The checkpoint's loss state holds the trained critic parameters under
    ``qvalue_network_params.*`` (stacked over the Q-networks; network 0 is taken); they are loaded
    into a fresh :func:`~torchrl_actor_attn.make_critic` of the checkpoint's variant, built on
    ``device`` (default the CPU, as :func:`load_policy`).
    """
    target = _target_device(device)
    state = load_checkpoint(checkpoint, map_location=target)
    config = state["config"]
    if not get_variant(config["variant"]).critic_head:
        return None
    critic = make_critic(env, config["variant"], hidden=config["hidden"], n_heads=config["n_heads"]).to(target)
    prefix = "qvalue_network_params."
    params = {k[len(prefix):]: v[0] for k, v in state.get("loss", {}).items() if k.startswith(prefix)}
    try:
        load_state_dict_checked(critic, params, checkpoint, f"{config['variant']!r} critic")
    except CheckpointError as err:
        raise CheckpointError(f"{err} (it holds no critic for {config['variant']!r})") from err
    return critic.eval()
