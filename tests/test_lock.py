"""The lock files agree with pyproject.toml, so a fresh machine installs what CI tested.

``make`` installs ``requirements-dev.txt`` and the container ``requirements.txt`` (both
compiled by ``make lock`` with pip-compile, hashes on every line). A requirement added to or
changed in ``pyproject.toml`` without ``make lock`` fails here, before a machine installs
something else than the lock says.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = ROOT / "pyproject.toml"
#: lock file → the extras of pyproject.toml it was compiled with.
LOCKS = {"requirements.txt": ("postgres",), "requirements-dev.txt": ("postgres", "dev")}

_PIN = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s\\;]+)")
_HASH = re.compile(r"--hash=sha256:[0-9a-f]{64}")


def _pins(text: str) -> dict[str, Version]:
    pins = {}
    for line in text.splitlines():
        m = _PIN.match(line)
        if m:
            pins[canonicalize_name(m.group(1))] = Version(m.group(2))
    return pins


def _direct(text: str) -> set[str]:
    """The packages pip-compile says are wanted by polishcell itself."""
    names, current = set(), None
    for line in text.splitlines():
        m = _PIN.match(line)
        if m:
            current = canonicalize_name(m.group(1))
        elif current and re.match(r"^\s+#\s+(via\s+)?polishcell \(pyproject\.toml\)$", line):
            names.add(current)
    return names


def _requirements(extras: tuple[str, ...]) -> list[Requirement]:
    project = tomllib.loads(PYPROJECT.read_text())["project"]
    reqs = [Requirement(r) for r in project["dependencies"]]
    for extra in extras:
        reqs += [Requirement(r) for r in project["optional-dependencies"][extra]]
    return reqs


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_every_requirement_is_locked_at_a_version_it_allows(lock: str) -> None:
    pins = _pins((ROOT / lock).read_text())
    wrong = []
    for req in _requirements(LOCKS[lock]):
        name = canonicalize_name(req.name)
        if name not in pins:
            wrong.append(f"{req}: not in {lock}")
        elif not req.specifier.contains(pins[name], prereleases=True):
            wrong.append(f"{req}: {lock} has {pins[name]}")
    assert not wrong, "run `make lock`: " + "; ".join(wrong)


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_the_lock_wants_nothing_pyproject_dropped(lock: str) -> None:
    text = (ROOT / lock).read_text()
    wanted = {canonicalize_name(r.name) for r in _requirements(LOCKS[lock])}
    stale = _direct(text) - wanted
    assert not stale, f"run `make lock`: {lock} still installs {sorted(stale)} for polishcell"


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_every_pin_has_a_hash(lock: str) -> None:
    blocks = re.split(r"\n(?=[A-Za-z0-9])", (ROOT / lock).read_text())
    unhashed = [b.split()[0] for b in blocks if _PIN.match(b) and not _HASH.search(b)]
    assert not unhashed


def test_the_runtime_lock_is_the_dev_lock_less_the_dev_tools() -> None:
    runtime = _pins((ROOT / "requirements.txt").read_text())
    dev = _pins((ROOT / "requirements-dev.txt").read_text())
    differ = {n: (v, dev.get(n)) for n, v in runtime.items() if dev.get(n) != v}
    assert not differ, f"the two locks disagree (runtime, dev): {differ}"


def test_the_helpers_see_a_disagreement() -> None:
    lock = (
        "numpy==2.0.0 \\\n    --hash=sha256:"
        + "0" * 64
        + "\n    # via polishcell (pyproject.toml)\n"
    )
    assert _pins(lock) == {"numpy": Version("2.0.0")}
    assert _direct(lock) == {"numpy"}
    assert not Requirement("numpy>=2.1").specifier.contains(_pins(lock)["numpy"])
