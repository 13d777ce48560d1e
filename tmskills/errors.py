"""Errors that reach a user of the command line as one clear line, not a traceback."""


class UserError(ValueError):
    """Bad input from the user (a file, a flag, a skill): the message says what and where."""
