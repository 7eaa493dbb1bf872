"""Errors that mean 'the input is wrong', as opposed to a bug.

Core code raises InputError (a ValueError) with a message that says what to fix; the CLI prints it as one line and
exits non-zero, nodes log it as one line and answer the service with it.
"""


class InputError(ValueError):
    """Bad user input (file, image, parameter): the message names the thing and what is wrong with it."""


class UserError(InputError):
    """Bad command-line usage detected by a subcommand."""
