"""Domain errors: the CLI maps each to a one-line message and an exit code."""


class ScanalignError(Exception):
    """Base of every error that is the user's input, not a bug (exit code 2)."""


class InputError(ScanalignError):
    """A file or folder that cannot be used; the message names it and the fault."""


class RegistrationError(ScanalignError):
    """A sequence that cannot be aligned (with --strict, or nothing aligns at all)."""


class OutputError(ScanalignError):
    """An output that could not be written (a full disk, no permission); the message
    names it."""
