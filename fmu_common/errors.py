"""The project's one base exception.

Every error the project raises for a problem its user can fix -- a parameter
out of range, an unknown name, a file that is missing or not what it should
be, a compiler that does not work -- derives from :class:`SdmracError` and
carries a one-line message that names the problem.  The ``sdmrac`` command
line prints that line and exits with code 2; anything else that escapes a
command is a software failure (exit code 1, traceback with ``--debug``).

Inside an FMU nothing is raised to the host: the FMU adapters turn these
errors into an FMI status and a log message.
"""
from __future__ import annotations


class SdmracError(Exception):
    """A problem the user can fix, described in one line (see the module docstring)."""
