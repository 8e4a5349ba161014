"""The exceptions the hil CLI turns into a clean one-line error and an exit status."""


class UserError(Exception):
    """Something the user can fix (a missing channel, a bad path); printed without a traceback."""
    exit_status = 2


class RunCut(UserError):
    """A run over the bus cut short after it started (a node died, the run stalled): what
    ran is written, marked interrupted (analysis.run_end's `cut`); `hil` exits 3."""
    exit_status = 3


class Terminated(KeyboardInterrupt):
    """SIGTERM: stops what runs as Ctrl-C does (every `except KeyboardInterrupt` that keeps
    what ran keeps it), and `hil` exits 143 (128 + SIGTERM) instead of 130."""
    signal = "SIGTERM"


def stop_signal(exc: BaseException) -> str:
    """The signal a KeyboardInterrupt stands for: SIGTERM (Terminated) or SIGINT."""
    return getattr(exc, "signal", "SIGINT")


def interrupt_for(signal_name: str | None) -> KeyboardInterrupt:
    """The exception that ends a stop asked for by this signal (None: Ctrl-C)."""
    return Terminated() if signal_name == "SIGTERM" else KeyboardInterrupt()
