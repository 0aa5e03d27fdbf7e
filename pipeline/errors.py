"""Errors a user can cause. The CLI turns these into one line on stderr and exit code 2."""


class UserError(Exception):
    """Bad input: a path, a format, an option. The message is the whole story (no traceback)."""


class NotImplementedYet(UserError):
    """A stage that a later issue fills in."""
