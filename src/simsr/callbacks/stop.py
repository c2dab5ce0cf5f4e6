"""The request to stop a run: SIGINT, SIGTERM or the launcher's requeue signal, caught while it fits.

Every loop over environment steps (the seed steps, an evaluation's episodes, the training
loop's one step per update) reads it after each step, so that a signal is served within one
environment step, whatever the run is doing (the one exception: ``agent.seed_end_updates``'
burst, one training step of that many updates, is served after it); the Checkpointer then
saves and stops the run.
"""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator

from simsr.config import requeue_signal
from simsr.errors import ConfigError


class StopRequest:
    # The signal submitit (hydra/launcher=slurm, submitit_local) sends before a time limit or a
    # pre-emption: USR2 unless SUBMITIT_PREEMPT_SIGNAL names another. After the checkpoint it is
    # handed on to the handler it replaced (submitit's), which requeues the job and exits; the
    # requeued job continues this run directory from that checkpoint.
    # A name that is no signal, or KILL, is refused in one line when a StopRequest is made (and
    # by the command line's preflight before that), not here at import.
    try:
        REQUEUE_SIGNAL = requeue_signal()
    except ConfigError:
        REQUEUE_SIGNAL = None
    SIGNALS = tuple(dict.fromkeys(s for s in (signal.SIGINT, signal.SIGTERM, REQUEUE_SIGNAL) if s))

    def __init__(self) -> None:
        if self.REQUEUE_SIGNAL is None:
            requeue_signal()  # raises the line that says which names are valid
        self.signal: int | None = None
        self.served: str | None = None  # once served: the line that says where the run stopped
        self._previous: dict = {}

    def __bool__(self) -> bool:
        return self.signal is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signal).name

    @contextlib.contextmanager
    def caught(self) -> Iterator[StopRequest]:
        """Catch the signals for the ``with`` block (the fit), then restore the handlers they had."""
        for sig in self.SIGNALS:
            self._previous[sig] = signal.signal(sig, self._request)
        try:
            yield self
        finally:
            self._restore()

    def take_over(self) -> None:
        """Catch the signals again (inside the fit, once Lightning has set its own handlers:
        its SIGTERM handling ends the fit with an exception, not a checkpoint)."""
        if self._previous:
            for sig in self.SIGNALS:
                signal.signal(sig, self._request)

    def requeue_handler(self):
        """The handler the requeue signal had before (submitit's), if this is the signal and
        there is one; the signals' own handlers are back once it is returned."""
        previous = self._previous.get(self.signal)
        if self.signal != self.REQUEUE_SIGNAL or not callable(previous):
            return None
        self._restore()
        return previous

    def _request(self, signum, frame) -> None:
        if self.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # a second Ctrl+C: stop now
        self.signal = signum

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
