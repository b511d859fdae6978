"""The policy server behind ``s2r serve-policy``: any :class:`Policy` over the inference protocol.

One WebSocket server (the ``websockets`` library's threaded, synchronous implementation): a
thread per connection, one lock around the policy (models are rarely thread-safe). Per
connection: send the metadata, then answer each binary msgpack request with a reply. A request
that cannot be served (not msgpack, not an observation, too large, the policy raised) gets an
``{"error": "..."}`` reply and the connection stays open; the server never stops because of a
request.

Two size limits: a request above ``max_message_bytes`` is read and answered with an error; one
above the transport limit (twice that) is not even read: the connection is closed with code 1009
(message too big), the server keeps serving the other connections and new ones.

Binds 127.0.0.1 unless told otherwise. ``GET /healthz`` answers ``OK`` (as openpi's server).
"""

from __future__ import annotations

import http
import logging
import threading
import time
import traceback
from collections.abc import Mapping
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.sync.server import Server, ServerConnection, serve

from s2r_cli.errors import PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.spec import PolicyResources, make_policy

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


def _health_check(connection: ServerConnection, request: Request) -> Response | None:
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None


class PolicyServer:
    """Serve ``policy`` on ``ws://host:port``.

    ``port=0`` lets the OS choose (read :attr:`port` after :meth:`start`). Use :meth:`start` /
    :meth:`stop` (or ``with``) to run it in a background thread, :meth:`serve_forever` to block.
    """

    def __init__(
        self,
        policy: Policy,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        max_message_bytes: int = protocol.DEFAULT_MAX_MESSAGE_BYTES,
    ) -> None:
        if max_message_bytes < 1:
            raise PolicyError(f"max_message_bytes must be >= 1, got {max_message_bytes}")
        self._policy = policy
        self._host = host
        self._requested_port = port
        self._max_bytes = max_message_bytes
        self._lock = threading.Lock()
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self.metadata: dict[str, Any] = {
            **dict(policy.metadata),
            "protocol": protocol.PROTOCOL_NAME,
            "protocol_version": protocol.PROTOCOL_VERSION,
            "max_message_bytes": max_message_bytes,
        }
        self._metadata_msg = protocol.pack(self.metadata)  # fails early on unpackable metadata

    # --- lifecycle ----------------------------------------------------------------------------

    def _bind(self) -> Server:
        if self._server is not None:
            raise PolicyError(f"policy server on {self.uri} is already running")
        try:
            self._server = serve(
                self._handle,
                self._host,
                self._requested_port,
                max_size=2 * self._max_bytes,
                compression=None,
                process_request=_health_check,
            )
        except OSError as exc:
            raise PolicyError(
                f"cannot listen on {self._host}:{self._requested_port}: {exc.strerror or exc}"
            ) from exc
        log.info("policy server %r listening on %s", self.metadata.get("policy"), self.uri)
        return self._server

    @property
    def port(self) -> int:
        """The bound port (the requested one until the server is bound)."""
        if self._server is None:
            return self._requested_port
        return int(self._server.socket.getsockname()[1])

    @property
    def uri(self) -> str:
        host = f"[{self._host}]" if ":" in self._host else self._host
        return f"ws://{host}:{self.port}"

    def start(self) -> PolicyServer:
        """Bind and serve in a daemon thread; returns ``self`` (the port is bound on return)."""
        server = self._bind()
        self._thread = threading.Thread(
            target=server.serve_forever, name="s2r-policy-server", daemon=True
        )
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Bind and serve in this thread until :meth:`stop` or KeyboardInterrupt."""
        server = self._bind()
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            log.info("policy server interrupted")
        finally:
            self.stop()

    def stop(self) -> None:
        """Close open connections, stop listening, wait for the handlers. Idempotent."""
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=10.0)
        self._thread = None

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # --- serving ------------------------------------------------------------------------------

    def _handle(self, ws: ServerConnection) -> None:
        peer = ws.remote_address
        log.info("connection from %s", peer)
        try:
            ws.send(self._metadata_msg)
            prev_total_ms: float | None = None
            while True:
                message = ws.recv()
                t0 = time.perf_counter()
                reply = self._serve_one(message, prev_total_ms)
                ws.send(reply)
                prev_total_ms = (time.perf_counter() - t0) * 1000.0
        except ConnectionClosed as exc:
            log.info("connection from %s closed (%s)", peer, exc)

    def _serve_one(self, message: str | bytes, prev_total_ms: float | None) -> bytes:
        """One reply (packed); never raises for a bad request."""
        try:
            if isinstance(message, str):
                raise protocol.ProtocolError("expected a binary msgpack message, got a text frame")
            request = protocol.unpack(message, self._max_bytes)
            if protocol.is_control(request):
                return protocol.pack(self._control(request))
            obs = protocol.check_observation(request)
            t_infer = time.perf_counter()
            with self._lock:
                result = self._policy.infer(obs)
            infer_ms = (time.perf_counter() - t_infer) * 1000.0
            if not isinstance(result, Mapping):
                raise PolicyError(
                    f"policy returned {type(result).__name__}, expected a map with 'actions'"
                )
            reply = dict(result)
            reply["actions"] = protocol.check_actions(reply.get("actions"), what="policy")
            timing: dict[str, float] = {"infer_ms": infer_ms}
            if prev_total_ms is not None:
                timing["prev_total_ms"] = prev_total_ms
            reply["server_timing"] = timing
            return protocol.pack(reply)
        except PolicyError as exc:
            log.warning("request refused: %s", exc)
            return protocol.pack(protocol.error_reply(str(exc)))
        except Exception as exc:  # a bug in the policy must not take the server down
            log.error("policy failed:\n%s", traceback.format_exc())
            return protocol.pack(
                protocol.error_reply(f"policy failed: {type(exc).__name__}: {exc}")
            )

    def _control(self, request: Mapping[str, Any]) -> dict[str, Any]:
        ctrl = request.get(protocol.CTRL_KEY)
        if ctrl != protocol.CTRL_RESET:
            raise protocol.ProtocolError(
                f"unknown control message {ctrl!r}; expected {protocol.CTRL_RESET!r}"
            )
        raw = request.get("context")
        context = None if raw is None else EpisodeContext.from_message(raw)
        with self._lock:
            self._policy.reset(context)
        return {protocol.ACK_KEY: protocol.CTRL_RESET}


def serve_policy(
    spec: str,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    resources: PolicyResources | None = None,
    max_message_bytes: int = protocol.DEFAULT_MAX_MESSAGE_BYTES,
) -> None:
    """``s2r serve-policy``: build the policy a SPEC names and serve it until interrupted."""
    policy = make_policy(spec, resources)
    try:
        PolicyServer(
            policy, host=host, port=port, max_message_bytes=max_message_bytes
        ).serve_forever()
    finally:
        policy.close()
