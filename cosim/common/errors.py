"""The one exception type for user errors (bad scenario, bad file, bad option).

The CLI turns a :class:`UserError` into one line on stderr and exit code 2; any other exception is a bug.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user gave us: a file, a key, a value.

    Parameters
    ----------
    message : what is wrong, in one line.
    file : the file concerned, if any.
    key : the dotted key concerned, if any (``camera.alpha``).
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.key = key
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.file:
            where.append(self.file)
        if self.key:
            where.append(self.key)
        prefix = ": ".join(where)
        return f"{prefix}: {self.message}" if prefix else self.message


class ComponentError(RuntimeError):
    """A planner or fusion rule raised: the trial fails, naming the component, the UAV and the time."""
