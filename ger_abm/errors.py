"""The project's exception hierarchy.

Every error ger-abm raises on purpose derives from :class:`GerAbmError`.  Bad input raises
:class:`ConfigError`, which is also a :class:`ValueError`, so callers that only know the
standard library can still catch it.  Validation collects every problem it finds and raises
once, with one line per problem, each naming the field and the value.
"""

from __future__ import annotations

from collections.abc import Iterable


class GerAbmError(Exception):
    """Base class of every error ger-abm raises on purpose."""


class ConfigError(GerAbmError, ValueError):
    """Bad input: a field with a value outside its domain.

    Attributes:
        problems: one human-readable line per problem, each naming the field and the value.
    """

    def __init__(self, problems: Iterable[str], context: str = "") -> None:
        self.problems: tuple[str, ...] = tuple(problems)
        self.context = context
        head = f"{context}: " if context else ""
        if len(self.problems) == 1:
            message = head + self.problems[0]
        else:
            message = head + f"{len(self.problems)} problems: " + "; ".join(self.problems)
        super().__init__(message)
        self.message = message
        # args rebuild the error: SimPy re-raises a process's exception as type(e)(*e.args).
        self.args = (self.problems, self.context)

    def __str__(self) -> str:
        return self.message


class SolverError(GerAbmError, RuntimeError):
    """A numerical solver failed in a way that no result object can describe."""


class Problems:
    """Collects validation problems, then raises them together.

    Example:
        >>> p = Problems("MmpcProblem")
        >>> p.check(1.0 > 0, "alpha", 1.0, "must be > 0")
        >>> p.raise_if_any()
    """

    def __init__(self, context: str) -> None:
        self.context = context
        self.items: list[str] = []

    def add(self, field: str, value: object, why: str) -> None:
        """Record that ``field`` has ``value``, which is bad because ``why``."""
        self.items.append(f"{field} = {_fmt(value)} {why}")

    def check(self, ok: bool, field: str, value: object, why: str) -> None:
        """Record a problem unless ``ok``."""
        if not ok:
            self.add(field, value, why)

    def raise_if_any(self) -> None:
        """Raise :class:`ConfigError` with every recorded problem, if there is one."""
        if self.items:
            raise ConfigError(self.items, self.context)


def _fmt(value: object) -> str:
    text = repr(value)
    if len(text) > 80:
        text = text[:77] + "..."
    return text
