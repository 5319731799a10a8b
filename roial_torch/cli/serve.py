r"""``roial serve``: serve a study to the device's software and the operator's page (parsing and printing only).

The server (:mod:`roial_torch.server`) holds the study's writer lock for its life, so a second
``roial serve`` or a ``roial run`` of the same study is refused with the store's message
(exit 3). It listens on 127.0.0.1 unless ``--host`` says otherwise; any other address needs a
token, given with ``--token`` or generated and printed at start, which every ``/api`` request
must send (``Authorization: Bearer TOKEN``). Ctrl-C (or SIGTERM) stops it, exit 0: every
acknowledged answer is already in the study file.

This module imports nothing heavy until the command runs (``roial --help`` stays fast).
"""

from __future__ import annotations

import argparse
import ipaddress
import secrets
import signal
import socket
import sys
from typing import Any

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch

__all__ = ["MIN_TOKEN_LENGTH", "add_parser", "cmd_serve", "listen", "resolve_token"]

#: The shortest token accepted with ``--token`` (a generated one has 32 characters).
MIN_TOKEN_LENGTH = 16


def add_parser(sub: Any) -> None:
    """Register ``roial serve`` with the subcommands' parser."""
    q = sub.add_parser("serve", help="serve a study over HTTP: a JSON API for the device's software and a live page")
    q.add_argument("study", metavar="STUDY.db", help="the study database (made by roial init); held for writing")
    q.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s; any other address needs a token)")
    q.add_argument("--port", type=int, default=8765, help="port (default: %(default)s; 0: any free port)")
    q.add_argument("--token", help=f"token every /api request must send (at least {MIN_TOKEN_LENGTH} characters; "
                                   "generated and printed when another address than loopback has none)")
    q.set_defaults(func=cmd_serve)


def resolve_token(token: str | None, *, loopback: bool) -> tuple[str | None, bool]:
    """The token the server requires and whether it was generated here.

    A loopback server needs one only if it is given; any other needs one, generated
    (``secrets.token_urlsafe``, 32 characters) when none is given.

    Raises:
        CLIError: for a given token that is too short or not printable ASCII without spaces.
    """
    if token is not None:
        if len(token) < MIN_TOKEN_LENGTH or not (token.isascii() and token.isprintable()) or " " in token:
            raise CLIError(f"--token must be at least {MIN_TOKEN_LENGTH} printable ASCII characters without spaces",
                           EXIT_USAGE)
        return token, False
    if loopback:
        return None, False
    return secrets.token_urlsafe(24), True


def listen(host: str, port: int) -> socket.socket:
    """A socket bound to ``host:port`` and listening (``port`` 0: a free port).

    Raises:
        CLIError: naming the address when it cannot be used (in use, not this machine's).
    """
    if not 0 <= port <= 65535:
        raise CLIError(f"--port must be 0..65535, got {port}", EXIT_USAGE)
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
        sock = socket.socket(family, kind, proto)
    except (OSError, UnicodeError) as e:
        raise CLIError(f"cannot listen on {host}:{port}: {getattr(e, 'strerror', None) or e}", EXIT_USAGE) from None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(128)
    except OSError as e:
        sock.close()
        raise CLIError(f"cannot listen on {host}:{port}: {e.strerror or e}", EXIT_USAGE) from None
    return sock


def _url(sock: socket.socket) -> tuple[str, bool]:
    """The server's base URL and whether its address is a loopback one."""
    host, port = sock.getsockname()[:2]
    address = ipaddress.ip_address(host)
    shown = socket.gethostname() if address.is_unspecified else host
    if ":" in shown:
        shown = f"[{shown}]"
    return f"http://{shown}:{port}", address.is_loopback


class _Stopped(Exception):
    """SIGTERM: stop as Ctrl-C does."""


def _stop(signum: int, frame: Any) -> None:
    raise _Stopped


def cmd_serve(args: argparse.Namespace) -> int:
    configure_torch()
    sock = listen(args.host, args.port)
    try:
        url, loopback = _url(sock)
        token, generated = resolve_token(args.token, loopback=loopback)
        from roial_torch.server.study import StudyService

        try:
            service = StudyService(args.study)  # the writer lock, the replay, a first write
        except FileNotFoundError as e:
            raise CLIError(str(e), EXIT_FILE) from None
    except BaseException:
        sock.close()
        raise
    try:
        import uvicorn

        from roial_torch.server.app import LOOPBACK_HOSTS, create_app

        # the names of a loopback server: the usual ones and the address it listens on (127.0.0.2, say)
        hosts = (*LOOPBACK_HOSTS, url.removeprefix("http://").rsplit(":", 1)[0]) if loopback else None
        app = create_app(service, token=token, allowed_hosts=hosts)
        about, done = service.about, service.num_trials
        print(f"Serving study {about['name']!r} ({done} of {about['total_trials']} trials recorded) from {args.study}")
        print(f"  page: {url}/" + (f"#token={token}" if token else ""))
        print(f"  API:  {url}/api/status  (reference: {url}/docs)")
        if token:
            how = "generated for this run; " if generated else ""
            print(f"  token: {token} ({how}every /api request sends the header 'Authorization: Bearer {token}')")
        print("Stop with Ctrl-C: every acknowledged answer is already in the study file.")
        sys.stdout.flush()
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off"))
        previous = signal.signal(signal.SIGTERM, _stop)
        try:
            server.run(sockets=[sock])
        except (KeyboardInterrupt, _Stopped):
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
    finally:
        service.close()
        sock.close()
    print(f"Stopped: {service.num_trials} of {about['total_trials']} trials recorded in {args.study}")
    return EXIT_OK
