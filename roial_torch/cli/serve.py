r"""``roial serve``: serve a study to the device's software and the operator's page (parsing and printing only).

The server (:mod:`roial_torch.server`) holds the study's writer lock for its life, so a second
``roial serve`` or a ``roial run`` of the same study is refused with the store's message
(exit 3). It listens on 127.0.0.1 unless ``--host`` says otherwise; any other address needs a
token, which every ``/api`` request must send (``Authorization: Bearer TOKEN``). The token
comes from (:func:`resolve_token`) the environment variable ``ROIAL_TOKEN``, or a file
(``--token-file PATH``: read when it exists, else generated and written there, readable by its
owner only, so it is the same after a restart), or ``--token`` (which every user of the
machine can read in the process list), or is generated for the run.

A token the user gave (``ROIAL_TOKEN``, a ``--token-file`` that exists, ``--token``) is never
printed, nor one generated into a ``--token-file`` (its path is printed); a token generated for
the run is printed once, in the page's address ``http://HOST:PORT/#token=...``
(:func:`start_lines`). Every request is one line on standard error
(:mod:`roial_torch.server.log`). Ctrl-C (or SIGTERM) stops it, exit 0: every acknowledged
answer is already in the study file.

This module imports nothing heavy until the command runs (``roial --help`` stays fast).
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import signal
import socket
import stat
import sys
from pathlib import Path
from typing import Any

from roial_torch.cli.common import EXIT_FILE, EXIT_OK, EXIT_USAGE, CLIError, configure_torch

__all__ = ["GENERATED", "MIN_TOKEN_LENGTH", "TOKEN_ENV", "add_parser", "cmd_serve", "listen", "resolve_token",
           "start_lines"]

#: The shortest token accepted (a generated one has 32 characters).
MIN_TOKEN_LENGTH = 16
#: The environment variable that gives the token.
TOKEN_ENV = "ROIAL_TOKEN"
#: The source :func:`resolve_token` names for a token generated for this run (printed once).
GENERATED = "generated for this run"


def add_parser(sub: Any) -> None:
    """Register ``roial serve`` with the subcommands' parser."""
    q = sub.add_parser("serve", help="serve a study over HTTP: a JSON API for the device's software and a live page")
    q.add_argument("study", metavar="STUDY.db", help="the study database (made by roial init); held for writing")
    q.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default: %(default)s; any other address needs a token)")
    q.add_argument("--port", type=int, default=8765, help="port (default: %(default)s; 0: any free port)")
    q.add_argument("--token-file", metavar="PATH",
                   help=f"file holding the token every /api request must send: read when it exists, else a token is "
                        f"generated and written there (mode 600), so it stays the same across restarts; or set "
                        f"the environment variable {TOKEN_ENV}. A token you give is never printed (open the page "
                        f"as http://HOST:PORT/#token=TOKEN); one written to PATH neither: its path is printed")
    q.add_argument("--token", help=f"the token itself (at least {MIN_TOKEN_LENGTH} characters); every user of the machine "
                                   f"can read it in the process list (ps): prefer {TOKEN_ENV} or --token-file. "
                                   "Without any, a server on another address than loopback generates one per run and "
                                   "prints it once, in the page's address (#token=...)")
    q.set_defaults(func=cmd_serve)


def _checked(token: str, source: str) -> str:
    if len(token) < MIN_TOKEN_LENGTH or not (token.isascii() and token.isprintable()) or " " in token:
        raise CLIError(f"{source} must be at least {MIN_TOKEN_LENGTH} printable ASCII characters without spaces",
                       EXIT_USAGE)
    return token


def _token_file(path: str) -> tuple[str, bool]:
    """The token in the file at ``path`` (and ``False``), or a new one written there (and ``True``)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
    except FileExistsError:
        pass
    except OSError as e:
        raise CLIError(f"--token-file {path}: cannot create it: {e.strerror or e}", EXIT_USAGE) from None
    else:
        token = secrets.token_urlsafe(24)
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(token + "\n")
        return token, True
    try:
        st = os.stat(p)
        text = p.read_text(encoding="ascii")
    except (OSError, UnicodeError) as e:
        raise CLIError(f"--token-file {path}: cannot read it: {getattr(e, 'strerror', None) or e}",
                       EXIT_USAGE) from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CLIError(f"--token-file {path}: other users can read it (mode {stat.S_IMODE(st.st_mode):o}); make it "
                       f"readable by its owner only: chmod 600 {path}", EXIT_USAGE)
    return _checked(text.strip(), f"the token in --token-file {path}"), False


def resolve_token(token: str | None, *, loopback: bool, token_file: str | None = None,
                  environ: dict[str, str] | None = None) -> tuple[str | None, str | None]:
    """The token the server requires and where it came from.

    From one of: ``token`` (``--token``), ``token_file`` (``--token-file``: the token in the
    file, or a new one written there when there is no file), the environment variable
    :data:`TOKEN_ENV`. With none, a loopback server needs no token and any other server
    generates one (``secrets.token_urlsafe``, 32 characters) for this run.

    Returns:
        ``(token, source)``: ``source`` says where the token came from (``"--token"``,
        ``"ROIAL_TOKEN"``, ``"--token-file PATH"``, ``"written to --token-file PATH"``,
        ``"generated for this run"``), ``None`` with no token.

    Raises:
        CLIError: when more than one source gives a token, or a token is too short or not
            printable ASCII without spaces, or the token file cannot be read or written, or
            other users can read it.
    """
    environ = os.environ if environ is None else environ
    from_env = environ.get(TOKEN_ENV) or None
    given = [name for name, value in (("--token", token), ("--token-file", token_file), (TOKEN_ENV, from_env))
             if value is not None]
    if len(given) > 1:
        raise CLIError(f"give the token one way, not {' and '.join(given)}", EXIT_USAGE)
    if token is not None:
        return _checked(token, "--token"), "--token"
    if from_env is not None:
        return _checked(from_env, TOKEN_ENV), TOKEN_ENV
    if token_file is not None:
        value, written = _token_file(token_file)
        return value, ("written to " if written else "") + f"--token-file {token_file}"
    if loopback:
        return None, None
    return secrets.token_urlsafe(24), GENERATED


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


def start_lines(url: str, token: str | None, source: str | None) -> list[str]:
    """What ``roial serve`` prints about its addresses and its token once it listens.

    The token is printed only when it was generated for this run (``source`` is
    :data:`GENERATED`), and then once: in the page's address. A token the user gave, or one
    written to a ``--token-file``, is never printed; the lines say where it is.

    Args:
        url: The server's base URL (``http://HOST:PORT``).
        token: The token every ``/api`` request must send, or ``None``.
        source: Where the token came from (as :func:`resolve_token` returns it).
    """
    shown = token if source == GENERATED else None
    lines = [f"  page: {url}/" + (f"#token={shown}" if shown else ""),
             f"  API:  {url}/api/status  (reference: {url}/docs)"]
    if token:
        header = "every /api request sends the header 'Authorization: Bearer TOKEN'"
        if shown:
            where = "generated for this run, shown once: in the page's address above"
        elif source.startswith("written to --token-file "):
            where = f"generated and written to {source.removeprefix('written to --token-file ')} (mode 600), not shown"
        else:
            where = f"from {source}, not shown"
        lines.append(f"  token: {where}; {header}")
        if not shown:
            lines.append(f"  open the page as {url}/#token=TOKEN with that token (or add #token=TOKEN to the "
                         "address of an open page)")
    return lines


class _Stopped(Exception):
    """SIGTERM: stop as Ctrl-C does."""


def _stop(signum: int, frame: Any) -> None:
    raise _Stopped


def cmd_serve(args: argparse.Namespace) -> int:
    configure_torch()
    sock = listen(args.host, args.port)
    try:
        url, loopback = _url(sock)
        token, source = resolve_token(args.token, loopback=loopback, token_file=args.token_file)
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
        from roial_torch.server.log import write_log_to

        # the names of a loopback server: the usual ones and the address it listens on (127.0.0.2, say)
        hosts = (*LOOPBACK_HOSTS, url.removeprefix("http://").rsplit(":", 1)[0]) if loopback else None
        app = create_app(service, token=token, allowed_hosts=hosts)
        about, done = service.about, service.num_trials
        print(f"Serving study {about['name']!r} ({done} of {about['total_trials']} trials recorded) from {args.study}")
        print("\n".join(start_lines(url, token, source)))
        print("Stop with Ctrl-C: every acknowledged answer is already in the study file.")
        sys.stdout.flush()
        write_log_to(sys.stderr)
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                               log_config=None))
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
