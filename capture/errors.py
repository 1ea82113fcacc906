"""Errors that mean the user's input is wrong (exit code 2 on the command line)."""


class InputError(ValueError):
    """Bad input: the message names the file (or value) and what is wrong with it."""
