"""Errors that carry a one-line, user-facing reason."""


class TwinfitError(Exception):
    """Base of twinfit's expected errors: bad input, infeasible requests.

    Its message is one line a user can act on; the CLI prints it and exits
    non-zero, the ROS nodes put it in the response's ``message``.
    """


class InputError(TwinfitError, ValueError):
    """A request, file or configuration value is invalid."""
