"""The pages of the operator application.

Every page is server-rendered from ``web/templates`` and talks to the JSON API
(``/api/v1``) with small scripts from ``web/static``. A page needs the session cookie (or a
bearer token, for scripts): without one it redirects to ``/login?next=…``; with a role the
page does not admit it answers 403 with a page in the app's layout (header, navigation) that
says which roles the page is for, why, and where this user can go instead; an unknown page or
object is the 404 page in the same layout. The API keeps answering problem+json. The CSRF
token of the session is rendered into the page (``<meta name="csrf-token">``) so scripts can
send it on every change.

Pages carry a permission marker like the API routes (:func:`page`), so the app's check that
every route declares its permission covers them too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote, unquote, urlsplit

from fastapi import Depends, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import PERMISSION_ATTR, SESSION_ID, SessionDep, public
from app.api.problems import _http_exception
from app.api.routing import api_router
from app.db import SessionLocal
from app.models import ROLES, User
from app.security import authenticate_token, authenticate_web_session

WEB_DIR = Path(__file__).resolve().parent
TEMPLATES = Jinja2Templates(directory=str(WEB_DIR / "templates"))
STATIC_DIR = WEB_DIR / "static"

router = api_router(include_in_schema=False)

ALL = ROLES
#: Who may use which page; the API behind each page checks again.
TEACH_ROLES = ("operator", "admin")
ENGINEER_ROLES = ("engineer", "admin")


class LoginRequiredError(Exception):
    """No credential on a page request: go to the login page and come back."""

    def __init__(self, next_url: str) -> None:
        self.next_url = next_url


#: Roles as the 403 page names them.
ROLE_WORDS = {
    "operator": "operators",
    "engineer": "process engineers",
    "admin": "admins",
    "mes": "MES accounts",
}

#: One user of each role, as the 403 page says who is looking.
ROLE_WORD = {
    "operator": "an operator",
    "engineer": "a process engineer",
    "admin": "an admin",
    "mes": "an MES account",
}

#: Where a refused page sends its viewer instead: ``request → (link text, path)``.
Instead = Callable[[Request], tuple[str, str]]


def roles_in_words(roles: tuple[str, ...]) -> str:
    """``("operator", "admin")`` → ``"operators and admins"``."""
    words = [ROLE_WORDS[r] for r in roles]
    return words[0] if len(words) == 1 else ", ".join(words[:-1]) + " and " + words[-1]


class PageRefusedError(HTTPException):
    """403 of a page: the viewer is known, so the page keeps the header and says where to go."""

    def __init__(
        self, ctx: PageContext, roles: tuple[str, ...], why: str, instead: tuple[str, str] | None
    ) -> None:
        detail = f"This page is for {roles_in_words(roles)}"
        detail += f": {why}." if why else "."
        role = ROLE_WORD.get(ctx.user.role, ctx.user.role)
        detail += f" You are signed in as {ctx.user.username}, {role}."
        super().__init__(403, detail)
        # Copied now: the request's session rolls back on this error and expires the row.
        self.user = ErrorPageUser(ctx.user.username, ctx.user.role)
        self.csrf_token = ctx.csrf_token
        self.instead = instead


@dataclass(frozen=True)
class ErrorPageUser:
    """Who the header of an error page shows (not a database row: none is open by then)."""

    username: str
    role: str


class PageContext:
    """Who is looking, and the CSRF token their scripts send."""

    def __init__(self, user: User, csrf_token: str) -> None:
        self.user = user
        self.csrf_token = csrf_token


def _identify(request: Request, session: SessionDep) -> PageContext | None:
    header = request.headers.get("authorization")
    if header is not None:
        scheme, _, token = header.partition(" ")
        found = authenticate_token(session, token.strip()) if scheme.lower() == "bearer" else None
        return None if found is None else PageContext(found[0], "")
    sid = request.session.get(SESSION_ID)
    if not isinstance(sid, str) or not sid:
        return None
    live = authenticate_web_session(session, sid)
    if live is None:
        request.session.clear()
        return None
    return PageContext(live[0], live[1].csrf_token)


def page(*roles: str, why: str = "", instead: Instead | None = None) -> Any:
    """The dependency (and permission marker) of a page admitting ``roles``.

    Refused, the 403 page says ``why`` the page is for those roles and links to ``instead``
    (what this viewer may open in its place), besides the pages of the navigation.
    """
    unknown = [r for r in roles if r not in ROLES]
    if not roles or unknown:
        raise ValueError(f"page: unknown or no roles {unknown or roles}")

    def _page(request: Request, session: SessionDep) -> PageContext:
        ctx = _identify(request, session)
        if ctx is None:
            target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
            raise LoginRequiredError(target)
        if ctx.user.role not in roles:
            raise PageRefusedError(ctx, roles, why, None if instead is None else instead(request))
        return ctx

    setattr(_page, PERMISSION_ATTR, tuple(roles))
    return Depends(_page)


Viewer = Annotated[PageContext, page(*ALL)]


def render(request: Request, template: str, ctx: PageContext | None, **values: Any) -> Response:
    """A page: the template with the viewer and the cell's name in its context."""
    context = {
        "user": None if ctx is None else ctx.user,
        "csrf_token": "" if ctx is None else ctx.csrf_token,
        "cell_name": request.app.state.cell.name,
        **values,
    }
    return TEMPLATES.TemplateResponse(request, template, context)


async def login_redirect(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, LoginRequiredError)
    return RedirectResponse(f"/login?next={quote(exc.next_url, safe='')}", status_code=303)


def _is_page(request: Request) -> bool:
    return not request.url.path.startswith(("/api/", "/static/", "/scene/", "/healthz", "/readyz"))


def _viewer(request: Request) -> tuple[ErrorPageUser | None, str]:
    """Who asks for a page that failed before or after its own check (an unknown address or
    object), and their CSRF token: read on a session of its own, so the error page can keep
    the header."""
    session = SessionLocal(bind=request.app.state.engine)
    try:
        ctx = _identify(request, session)
        if ctx is None:
            return None, ""
        return ErrorPageUser(ctx.user.username, ctx.user.role), ctx.csrf_token
    finally:
        session.close()


async def page_error(request: Request, exc: Exception) -> Response:
    """403/404 of a page as a page in the app's layout; anything else (and the API) as
    problem details."""
    assert isinstance(exc, StarletteHTTPException)
    if not (_is_page(request) and exc.status_code in (403, 404)):
        return await _http_exception(request, exc)
    user: ErrorPageUser | None
    instead: tuple[str, str] | None = None
    if isinstance(exc, PageRefusedError):
        user, csrf_token, instead = exc.user, exc.csrf_token, exc.instead
    else:
        user, csrf_token = await run_in_threadpool(_viewer, request)
    return TEMPLATES.TemplateResponse(
        request,
        "error.html",
        {
            "user": user,
            "csrf_token": csrf_token,
            "cell_name": request.app.state.cell.name,
            "status": exc.status_code,
            "detail": exc.detail,
            "instead": instead,
        },
        status_code=exc.status_code,
    )


# --- pages ------------------------------------------------------------------------------------


#: Longest ``next`` kept; a longer one goes home (it is an input, so it has a bound).
MAX_NEXT_CHARS = 2048
#: Percent-decodings tried: a target that still changes after this many is refused.
_MAX_DECODINGS = 4


def same_site_path(target: str) -> str:
    """``target`` if it can only be a path on this site, else ``/``.

    An open redirect would make the login page a phishing aid. Browsers read ``/\\host`` as
    ``//host`` and drop tabs and newlines inside a URL, and a target may be percent-encoded
    more than once, so every decoding must be a plain path: one leading ``/`` (not ``//``), no
    backslash, control character or whitespace anywhere, and no scheme or host.
    """
    if not target or len(target) > MAX_NEXT_CHARS:
        return "/"
    decoded = target
    for _ in range(_MAX_DECODINGS + 1):
        if not _plain_path(decoded):
            return "/"
        once = unquote(decoded)
        if once == decoded:
            return target
        decoded = once
    return "/"


def _plain_path(path: str) -> bool:
    if not path.startswith("/") or path.startswith("//") or "\\" in path:
        return False
    if any(c.isspace() or not c.isprintable() for c in path):
        return False
    parts = urlsplit(path)
    return not parts.scheme and not parts.netloc


@router.get("/login", response_class=HTMLResponse, dependencies=[public()])
def login_page(request: Request, next: str = "/") -> Response:
    return render(request, "login.html", None, next=same_site_path(next))


@router.get("/", response_class=HTMLResponse)
def home(request: Request, ctx: Viewer) -> Response:
    return render(request, "home.html", ctx)
