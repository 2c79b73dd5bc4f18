"""The one user-error type SUBTA raises, and how it is printed.

Everything a user can get wrong (a YAML file, a config key, a CLI flag, a recording)
raises :class:`UserError`. The CLI catches it in one place, prints it and exits with
code 2; a traceback is shown only with ``--debug``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["UserError", "Problem", "EXIT_USER_ERROR"]

EXIT_USER_ERROR = 2


@dataclass
class Problem:
    """One thing wrong with an input: where it is, what it is, how to fix it."""

    message: str
    file: str | None = None
    line: int | None = None
    field: str | None = None
    hint: str | None = None

    def render(self) -> str:
        where = ""
        if self.file:
            where = self.file + (f":{self.line}" if self.line else "")
        parts = [p for p in (where, f"field '{self.field}'" if self.field else "") if p]
        head = ": ".join(parts)
        text = f"{head}: {self.message}" if head else self.message
        if self.hint:
            text += f"\n    hint: {self.hint}"
        return text


@dataclass
class UserError(Exception):
    """A problem with the user's input. Printed without a traceback, exit code 2."""

    problems: list[Problem] = field(default_factory=list)

    def __init__(self, message: str | list[Problem], *, file: str | None = None,
                 line: int | None = None, field: str | None = None, hint: str | None = None):
        if isinstance(message, list):
            self.problems = message
        else:
            self.problems = [Problem(message, file=file, line=line, field=field, hint=hint)]
        super().__init__(self.render())

    def render(self) -> str:
        return "\n".join("error: " + p.render() for p in self.problems)

    def __str__(self) -> str:
        return self.render()
