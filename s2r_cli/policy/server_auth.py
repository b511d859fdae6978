"""Who may connect to the policy server (:mod:`s2r_cli.policy.server`).

Binds 127.0.0.1 unless told otherwise. Any other address than a loopback one (``127.0.0.0/8``,
``::1``, ``localhost``; a host name is not resolved, so it counts as non-loopback) is refused
without an API key (:class:`ExposedServerError`, before any socket opens). With a key, every
WebSocket handshake must carry openpi's header ``Authorization: Api-Key <key>``: a missing one is
answered with HTTP 401, a wrong one with 403, before anything of the connection is decoded (keys
compared with :func:`hmac.compare_digest`). ``GET /healthz`` answers ``OK`` without a key (as
openpi's server; it tells nothing but that the server is up). The key is never logged.
"""

from __future__ import annotations

import hmac
import http
import ipaddress
import logging
from collections.abc import Callable, Sequence

from websockets.http11 import Request, Response
from websockets.sync.server import ServerConnection

from s2r_cli.errors import RequestError
from s2r_cli.policy import protocol

#: The server's log: refused connections are reported there.
log = logging.getLogger("s2r_cli.policy.server")


class ExposedServerError(RequestError):
    """A server on a non-loopback address was asked for without an API key (the message names
    the request fields ``host`` and ``api_key``)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` is a loopback address (``127.0.0.0/8``, ``::1``) or ``localhost``.

    Host names other than ``localhost`` are not resolved: they count as non-loopback.
    """
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip().strip("[]")).is_loopback
    except ValueError:
        return False


def check_exposure(host: str, api_key: str | None) -> None:
    """Refuse to serve on a non-loopback ``host`` without an API key (nothing is bound here)."""
    if api_key is None and not is_loopback(host):
        raise ExposedServerError(
            f"{{host}} {host!r} is not a loopback address: serving beyond this machine needs an "
            f"API key ({{api_key}} or {protocol.API_KEY_ENV}); expected 127.0.0.1, ::1 or "
            "localhost without one"
        )


Handshake = Callable[[ServerConnection, Request], Response | None]


def _auth_problem(values: Sequence[str], expected: bytes) -> tuple[http.HTTPStatus, str] | None:
    """Why the ``Authorization`` header values do not carry the key (``None``: they do)."""
    if not values:
        return (
            http.HTTPStatus.UNAUTHORIZED,
            f"missing API key: send the header '{protocol.AUTH_HEADER}: {protocol.AUTH_SCHEME} <key>'",
        )
    if len(values) > 1:
        return http.HTTPStatus.UNAUTHORIZED, f"{len(values)} Authorization headers, expected one"
    scheme, _, given = values[0].strip().partition(" ")
    if scheme.lower() != protocol.AUTH_SCHEME.lower():
        return (
            http.HTTPStatus.UNAUTHORIZED,
            f"Authorization scheme {scheme[:20]!r} is not supported; expected "
            f"'{protocol.AUTH_SCHEME} <key>'",
        )
    if not hmac.compare_digest(given.strip().encode("utf-8", "replace"), expected):
        return http.HTTPStatus.FORBIDDEN, "wrong API key"
    return None


def handshake(api_key: str | None) -> Handshake:
    """``process_request``: the health check, then (with a key) the key check."""
    expected = None if api_key is None else api_key.encode("ascii")

    def process_request(connection: ServerConnection, request: Request) -> Response | None:
        if request.path == "/healthz":
            return connection.respond(http.HTTPStatus.OK, "OK\n")
        if expected is None:
            return None
        problem = _auth_problem(request.headers.get_all(protocol.AUTH_HEADER), expected)
        if problem is None:
            return None
        status, reason = problem
        log.warning("refused connection from %s: %s", connection.remote_address, reason)
        response = connection.respond(status, reason + "\n")
        if status == http.HTTPStatus.UNAUTHORIZED:
            response.headers["WWW-Authenticate"] = protocol.AUTH_SCHEME
        return response

    return process_request
