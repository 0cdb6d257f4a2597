"""Checks of a value's kind that every input object's ``validate()`` shares.

A field typed with a ``Literal`` still arrives from TOML, JSON or a caller as any object:
``validate()`` must check it at run time, and a type checker that trusts the annotation calls
that check unreachable. Passing the value through a parameter typed ``object`` keeps the check
honest for both.
"""

from __future__ import annotations

from collections.abc import Sequence


def is_one_of(value: object, choices: Sequence[str]) -> bool:
    """Whether ``value`` is one of the string ``choices`` (exact, case-sensitive)."""
    return isinstance(value, str) and value in choices


def spoken_choices(choices: Sequence[str]) -> str:
    """``"a, b or c"``: the choices as a sentence names them."""
    names = list(choices)
    if len(names) == 1:
        return names[0]
    return ", ".join(names[:-1]) + " or " + names[-1]
