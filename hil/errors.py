"""The exceptions the hil CLI turns into a clean one-line error and an exit status."""


class UserError(Exception):
    """Something the user can fix (a missing channel, a bad path); printed without a traceback."""
    exit_status = 2


class RunCut(UserError):
    """A run over the bus cut short after it started (a node died, the run stalled): what
    ran is written, marked interrupted (analysis.run_end's `cut`); `hil` exits 3."""
    exit_status = 3
