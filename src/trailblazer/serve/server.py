"""``trailblazer serve``: the planning app (:mod:`trailblazer.serve.api`) on a uvicorn server.

On 127.0.0.1 (the default) only this machine can reach the server, and no token is needed.
On any other address (another loopback address such as 127.0.0.2 included, since other users
or containers may reach it) a random token is made, printed in the URL at start, and every
request must carry it.
"""

from __future__ import annotations

import errno
import logging
import os
import secrets
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import filelock
import uvicorn

from trailblazer.errors import InputError, InputFileError
from trailblazer.serve.api import LOOPBACK_HOSTS, create_app
from trailblazer.serve.session import PlanningSession
from trailblazer.site.files import BuiltSite, built_site

__all__ = ["TOKENLESS_HOST", "ServeInfo", "serve_site"]

log = logging.getLogger(__name__)

#: The one address served without a token.
TOKENLESS_HOST = "127.0.0.1"
#: Seconds Ctrl-C waits for the requests under way before the server stops anyway (a client
#: that sent half a request held it without limit).
GRACEFUL_S = 5
#: The lock a server holds on its site, in the site folder beside the observations file.
SERVE_LOCK = ".trailblazer-serve.lock"


@dataclass(frozen=True)
class ServeInfo:
    """Where the server listens.

    Attributes
    ----------
    url : str
        The page's address (with ``?token=`` when a token is needed).
    token : str or None
    """

    url: str
    token: str | None


def _listen(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (port 0: any free port)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise InputError(
            f"cannot listen on {host}:{port} ({exc.strerror or exc}): choose another --port, "
            "or an address of this machine for --host"
        ) from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def serve_site(
    site: str | os.PathLike[str],
    *,
    host: str = TOKENLESS_HOST,
    port: int = 8765,
    speed_mps: float = 2.0,
    on_ready: Callable[[ServeInfo], None] | None = None,
) -> None:
    """Serve the planning app of a built site until interrupted.

    Parameters
    ----------
    site : path-like
        A site folder ``trailblazer run`` has built (or the demo's ``demo_out``).
    host, port : str, int
        Where to listen (port 0: any free port; ``on_ready`` is told which).
    speed_mps : float
        Speed on the cheapest ground, for time estimates.
    on_ready : callable, optional
        Called with the :class:`ServeInfo` once the server listens.

    Raises
    ------
    InputFileError
        The site is not built, or its observations file is damaged.
    InputError
        The address cannot be listened on, a bad speed, or another server has the site.
    """
    built = built_site(site)
    with _site_lock(built):
        _serve(PlanningSession(built, speed_mps=speed_mps), host, port, on_ready)


@contextmanager
def _site_lock(site: BuiltSite) -> Iterator[None]:
    """Hold the site's serve lock while serving: one server a site.

    Each server keeps the site's observations in memory and writes the observations file
    whole on every edit, so a second server on the same site would drop the first one's
    observations (and the first the second's). The lock is an OS file lock
    (``filelock``: ``flock`` here), released when the process ends, however it ends. A site
    folder that cannot hold the lock file (read-only) is served without it, with a warning:
    its observations cannot be saved either, so no server can drop another's.
    """
    path = site.observations.parent / SERVE_LOCK
    lock = filelock.FileLock(path, timeout=0)
    try:
        lock.acquire()
    except filelock.Timeout:
        raise InputError(
            f"{site.observations.parent}: another `trailblazer serve` has this site open (lock "
            f"{path.name}); two servers would each write {site.observations.name} whole and drop "
            "the other's observations: stop that server, or serve a copy of the site"
        ) from None
    except OSError as exc:
        if exc.errno not in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise InputFileError(
                path, f"cannot take the site's serve lock ({exc.strerror or exc})"
            ) from None
        log.warning(
            "%s: the site folder is read-only (%s): serving it without a lock; observations "
            "made in the page cannot be saved",
            site.observations.parent,
            exc.strerror or exc,
        )
        yield
        return
    try:
        yield
    finally:
        lock.release()


def _serve(
    session: PlanningSession,
    host: str,
    port: int,
    on_ready: Callable[[ServeInfo], None] | None,
) -> None:
    """Run the app of ``session`` on ``host:port`` until interrupted (see :func:`serve_site`)."""
    token = None if host == TOKENLESS_HOST else secrets.token_urlsafe(24)
    app = create_app(session, token=token, hosts=LOOPBACK_HOSTS if token is None else None)
    sock = _listen(host, port)
    bound = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/" + (f"?token={token}" if token else "")
    config = uvicorn.Config(
        app,
        log_level="warning",
        access_log=False,
        lifespan="off",
        timeout_graceful_shutdown=GRACEFUL_S,  # a client that sends half a request: Ctrl-C waits
    )
    server = uvicorn.Server(config)
    if on_ready is not None:
        on_ready(ServeInfo(url, token))
    log.info("serving %s at %s", session.site.config.name, url)
    try:
        server.run(sockets=[sock])
    finally:
        sock.close()
