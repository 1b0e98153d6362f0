"""One exception type for problems the user can fix; the CLI turns it into a message and exit 1."""

from __future__ import annotations


class KbplanError(Exception):
    """A problem with the user's input (scenario, crane, path), stated in plain words."""


class ScenarioError(KbplanError):
    """A scenario file failed validation. ``problems`` lists every problem found, one per line."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        lines = "\n".join(f"  {p}" for p in problems)
        n = len(problems)
        super().__init__(f"{source}: {n} problem{'s' if n != 1 else ''}\n{lines}")


class UnreachableError(KbplanError):
    """A payload position the crane cannot reach at rest inside its joint bounds."""


class UsageError(KbplanError):
    """The command was called wrongly (an unknown backend, figure format or option value):
    exit code 2, as for Typer's own usage errors."""


class OverrideSyntaxError(ScenarioError, UsageError):
    """A ``--set`` that is not ``key.path=value`` (no '=', not a field path, a value that is
    not YAML): a usage error, exit code 2."""
