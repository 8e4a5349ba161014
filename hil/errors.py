"""The one exception type the hil CLI turns into a clean one-line error."""


class UserError(Exception):
    """Something the user can fix (a missing channel, a bad path); printed without a traceback."""
