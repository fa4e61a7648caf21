"""Stopping on a signal without losing work: SIGTERM, SIGINT and SIGUSR1 ask a run to checkpoint and exit.

Schedulers send one of these before they kill a job (SLURM: SIGTERM, or SIGUSR1 with
``--signal``; Ray and Kubernetes: SIGTERM), and Ctrl-C is SIGINT. While
:meth:`~torchrl_actor_attn.training.Trainer.run` trains, the first such signal is only noted: the
current step finishes, ``last.pt`` is written at the next episode boundary (where a resume is
exact) and :class:`TrainingInterrupted` is raised; ``actor-attn train`` then exits with
:data:`INTERRUPTED_EXIT_CODE`. A second signal of the same kind stops at once (the previous
checkpoint stands), for a user who does not want to wait.
"""

from __future__ import annotations

import os
import signal
import threading

#: ``actor-attn train`` exits with this after checkpointing on a signal: EX_TEMPFAIL of sysexits.h,
#: "try again later" (resume it). 143 (killed by SIGTERM) would say that nothing was saved.
INTERRUPTED_EXIT_CODE = 75

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)


class TrainingInterrupted(RuntimeError):
    """A stop signal arrived: the run checkpointed at an episode boundary and stopped.

    Attributes:
        signal_name: ``"SIGTERM"``, ``"SIGINT"`` or ``"SIGUSR1"``.
        episodes: the episodes in the checkpoint it wrote.
        checkpoint: that checkpoint (``RUN_DIR/last.pt``).
    """

    def __init__(self, signal_name: str, episodes: int, checkpoint) -> None:
        self.signal_name, self.episodes, self.checkpoint = signal_name, episodes, checkpoint
        super().__init__(f"{signal_name} received: checkpointed at episode {episodes} in {str(checkpoint)!r}; "
                         f"continue with actor-attn train --resume {os.path.dirname(str(checkpoint)) or '.'}")


class StopRequest:
    """``with StopRequest() as stop:`` notes the first stop signal in ``stop.signal_name``.

    Outside the main thread (where Python cannot install handlers) it notes nothing and the
    signals keep their handlers. The previous handlers come back on exit.

    Example:
        >>> with StopRequest() as stop:
        ...     os.kill(os.getpid(), signal.SIGUSR1)
        ...     stop.signal_name
        'SIGUSR1'
    """

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, object] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._note)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _note(self, signum: int, frame) -> None:
        name = signal.Signals(signum).name
        if self.signal_name == name:  # the second one: give up waiting for the boundary
            signal.signal(signum, self._previous.get(signum, signal.SIG_DFL))
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            os.kill(os.getpid(), signum)
            return
        self.signal_name = self.signal_name or name
