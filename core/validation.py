"""What every input object's ``validate()`` shares: the :class:`Issue` it reports, and checks
of a value's kind.

An :class:`Issue` names the fields it concerns, the reason, and (where known) the value given.
It is a ``str`` ("fields: reason") so that a message reads, joins and compares as text, while a
caller that shows the problem under its own name for the field (a file key, a CLI option, an
API ``loc``) reads :attr:`Issue.fields` and :attr:`Issue.reason` instead of taking the text
apart again.

A field typed with a ``Literal`` still arrives from TOML, JSON or a caller as any object:
``validate()`` must check it at run time, and a type checker that trusts the annotation calls
that check unreachable. Passing the value through a parameter typed ``object`` keeps the check
honest for both.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

_UNSET: Any = object()


class Issue(str):
    """One problem with an input: the fields it concerns, why, and the value given.

    Attributes
    ----------
    fields : tuple of str
        The input's own names for the fields (``("t_acc_s", "t_dec_s")``); empty when the
        problem belongs to the input as a whole.
    reason : str
        What is wrong, in words, without the field names.
    value : object
        The value given, when one value is at fault (else unset: :meth:`has_value`).
    """

    fields: tuple[str, ...]
    reason: str
    value: object

    def __new__(cls, fields: str | Sequence[str], reason: str, value: object = _UNSET) -> Issue:
        names = (fields,) if isinstance(fields, str) else tuple(fields)
        self = super().__new__(cls, f"{', '.join(names)}: {reason}" if names else reason)
        self.fields = names
        self.reason = reason
        self.value = value
        return self

    def __getnewargs__(self) -> tuple[Any, ...]:
        # Pickled across the worker's pipe: rebuilt from its parts, not from its text.
        return (self.fields, self.reason, self.value)

    def has_value(self) -> bool:
        return self.value is not _UNSET

    def renamed(self, names: Mapping[str, str]) -> Issue | None:
        """The same issue under other names for its fields (``names``: own name → shown name),
        or None when a field has no name there (the caller decides where it belongs then)."""
        if not self.fields or not all(f in names for f in self.fields):
            return None
        shown = tuple(dict.fromkeys(names[f] for f in self.fields))
        return Issue(shown, self.reason, self.value)

    def prefixed(self, prefix: str) -> Issue:
        """The same issue one level down, each field under ``prefix`` (``robot.rate_hz``); an
        issue of the input as a whole becomes one of ``prefix`` itself."""
        fields = tuple(f"{prefix}.{f}" for f in self.fields) or (prefix,)
        if self.has_value():
            return Issue(fields, self.reason, self.value)
        return Issue(fields, self.reason)


def as_issue(message: str) -> Issue:
    """``message`` as an Issue: itself when it is one (a check typed ``str`` that returns
    Issues), else an issue of the input as a whole whose reason is the text."""
    return message if isinstance(message, Issue) else Issue((), message)


def issue_fields(message: str) -> tuple[str, ...]:
    """The fields a message names: an :class:`Issue`'s, none for plain text."""
    return message.fields if isinstance(message, Issue) else ()


def is_one_of(value: object, choices: Sequence[str]) -> bool:
    """Whether ``value`` is one of the string ``choices`` (exact, case-sensitive)."""
    return isinstance(value, str) and value in choices


def spoken_choices(choices: Sequence[str]) -> str:
    """``"a, b or c"``: the choices as a sentence names them."""
    names = list(choices)
    if len(names) == 1:
        return names[0]
    return ", ".join(names[:-1]) + " or " + names[-1]
