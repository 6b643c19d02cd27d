"""The one exception type that reaches the user as a one-line error with exit code 2."""

from __future__ import annotations

import os


class OprlError(Exception):
    """Bad input or an impossible request.

    The CLI prints ``oprl: error: <message>`` on one line of stderr and exits with code 2.
    A good message names the file, what is wrong and how to fix it.
    """

    exit_code = 2


class FormatError(OprlError):
    """A file that is missing, unreadable, of the wrong kind or with bad contents."""

    def __init__(self, path: str | os.PathLike | None, problem: str, fix: str | None = None):
        self.path = None if path is None else str(path)
        self.problem = problem
        self.fix = fix
        msg = problem if self.path is None else f"{self.path}: {problem}"
        if fix:
            msg += f"; {fix}"
        super().__init__(msg)
