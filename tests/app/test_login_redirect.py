"""Where the login page sends the browser afterwards (``next``): only a path on this site."""

from __future__ import annotations

import re
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient

from web.pages import MAX_NEXT_CHARS, same_site_path

#: Each of these, after login, would leave the site (or could, in some browser).
OFF_SITE = [
    "/\\evil.example/",  # the issue's /%5Cevil.example/ once the query is decoded
    "/%5Cevil.example/",  # the same encoded once more
    "/%255Cevil.example/",  # and twice
    "\\\\evil.example",
    "//evil.example/",
    "///evil.example",
    "/%2Fevil.example",
    "/%252F%252Fevil.example",
    "https://evil.example/",
    "javascript:alert(1)",
    "evil.example",
    "/\t/evil.example",  # browsers drop the tab: //evil.example
    "/\n/evil.example",
    "/%09/evil.example",
    " /paths",
    "",
    "/" + "a" * MAX_NEXT_CHARS,
]
SAME_SITE = ["/", "/paths/3", "/scene/?path=3", "/jobs?state=done&limit=5", "/login?next=%2Fjobs"]


@pytest.mark.parametrize("target", OFF_SITE)
def test_a_target_off_the_site_goes_home(target: str) -> None:
    assert same_site_path(target) == "/"


@pytest.mark.parametrize("target", SAME_SITE)
def test_a_path_on_this_site_is_kept(target: str) -> None:
    assert same_site_path(target) == target


def _rendered_next(client: TestClient, raw_query: str) -> str:
    r = client.get(f"/login?next={raw_query}")
    assert r.status_code == 200
    found = re.search(r'data-next="([^"]*)"', r.text)
    assert found is not None
    return found.group(1)


def test_the_issues_example_renders_the_home_page_as_the_target(client: TestClient) -> None:
    # Exactly as the issue sent it: the server decodes %5C to a backslash.
    assert _rendered_next(client, "/%5Cevil.example/") == "/"
    for target in OFF_SITE[1:12]:
        assert _rendered_next(client, quote(target, safe="")) == "/", target
    assert _rendered_next(client, quote("/paths/3", safe="")) == "/paths/3"
