"""Recipe version bodies for the tests, built from the recipe page's templates
(``app/services/recipe_templates.py``) so that a field added there reaches every test body."""

from __future__ import annotations

import copy
from typing import Any

from app.services.recipe_templates import TEMPLATES

__all__ = ["template_version"]


def template_version(key: str, **changes: Any) -> dict[str, Any]:
    """A fresh copy of the template ``key``'s whole version body (a VersionCreate), with
    ``changes`` applied; KeyError naming the keys there are when no template has that key."""
    for template in TEMPLATES:
        if template["key"] == key:
            return {**copy.deepcopy(template["version"]), **changes}
    raise KeyError(f"no recipe template {key!r} (there are {[t['key'] for t in TEMPLATES]})")
