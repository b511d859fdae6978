"""The policy server behind ``s2r serve-policy``: any :class:`Policy` over the inference protocol.

One WebSocket server (the ``websockets`` library's threaded, synchronous implementation): a
thread per connection, one lock around the policy (models are rarely thread-safe). Per
connection: send the metadata, then answer each binary msgpack request with a reply. A request
that cannot be served (not msgpack, not an observation, too large, an unknown prompt, the policy
raised) is answered with a **text frame** holding the one-line error, as openpi's server does (so
openpi's client raises ``RuntimeError`` with it), and the connection stays open; the server never
stops because of a request.

Two size limits: a request above ``max_message_bytes`` is read and answered with an error; one
above the transport limit (twice that) is not even read: the connection is closed with code 1009
(message too big), the server keeps serving the other connections and new ones.

**Who may connect** (:mod:`s2r_cli.policy.server_auth`). Binds 127.0.0.1 unless told otherwise. Any
other address than a loopback one (``127.0.0.0/8``, ``::1``, ``localhost``; a host name is not
resolved, so it counts as non-loopback) is refused without an API key (:class:`ExposedServerError`,
before any socket opens). With a key, every WebSocket handshake must carry openpi's header
``Authorization: Api-Key <key>``: a missing one is answered with HTTP 401, a wrong one with 403,
before anything of the connection is decoded (keys compared with :func:`hmac.compare_digest`).
``GET /healthz`` answers ``OK`` without a key (as openpi's server; it tells nothing but that the
server is up). The key is never logged (nor is the websockets library's debug log of the request
headers emitted).

**Episodes without reset** (:mod:`s2r_cli.policy.implicit_episodes`). s2r's client sends a reset
control message with the episode context at the start of every trial; openpi's client never does.
For a connection that has not sent one, the server starts an episode by itself —
``policy.reset(EpisodeContext.from_prompt(prompt))``, the task from the request's ``prompt`` (one
of the tasks' instructions; another prompt gets an error listing them) — before a request that

1. is the connection's first, or comes after the policy served another connection (one policy
   holds one episode);
2. has another ``prompt`` than the connection's previous request;
3. shows another scene (:func:`scene_change`): the object poses (``observation/object_poses/*``,
   sent by ``sim``/``lab``) name other objects than the previous request's, or an object moved
   more than :data:`OBJECT_MOVED_M` although the hand (the TCP, from ``observation/state``, on its
   straight path since the previous request) stayed farther than :data:`REACH_M` from it: the arm
   cannot have moved it, the world was reset. Without object poses (``fr3``) only 1 and 2 apply:
   start each episode on a new connection or with a new prompt.

Once a connection sends a reset, the server leaves its episodes to it.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from s2r_cli.config import Config
from s2r_cli.errors import PolicyError, RequestError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.implicit_episodes import (
    OBJECT_MOVED_M,
    REACH_M,
    EpisodeTracker,
    scene_change,
)
from s2r_cli.policy.server_auth import (
    ExposedServerError,
    Handshake,
    check_exposure,
    handshake,
    is_loopback,
)
from s2r_cli.policy.spec import PolicyResources, make_policy
from s2r_cli.progress import Progress, ProgressFn, no_progress

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "OBJECT_MOVED_M",
    "REACH_M",
    "EpisodeTracker",
    "ExposedServerError",
    "Handshake",
    "PolicyServer",
    "ServeRequest",
    "ServeResult",
    "check_exposure",
    "is_loopback",
    "scene_change",
    "serve_policy",
]

log = logging.getLogger(__name__)
#: The websockets library's log for the server: its DEBUG records show request headers, the API
#: key among them, so it stops at INFO whatever the root logger's level.
_ws_log = logging.getLogger(f"{__name__}.websockets")
_ws_log.setLevel(logging.INFO)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8000


class PolicyServer:
    """Serve ``policy`` on ``ws://host:port``.

    ``port=0`` lets the OS choose (read :attr:`port` after :meth:`start`). Use :meth:`start` /
    :meth:`stop` (or ``with``) to run it in a background thread, :meth:`serve_forever` to block.
    ``api_key``: the key every client must send (required for a non-loopback ``host``; checked
    here, before anything is bound).
    """

    def __init__(
        self,
        policy: Policy,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        max_message_bytes: int = protocol.DEFAULT_MAX_MESSAGE_BYTES,
        api_key: str | None = None,
    ) -> None:
        if max_message_bytes < 1:
            raise PolicyError(f"max_message_bytes must be >= 1, got {max_message_bytes}")
        if api_key is not None:
            protocol.check_api_key(api_key)
        check_exposure(host, api_key)
        self._policy = policy
        self._host = host
        self._requested_port = port
        self._max_bytes = max_message_bytes
        self._api_key = api_key
        self._lock = threading.Lock()
        self._owner: EpisodeTracker | None = None  # whose episode the policy holds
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
                process_request=handshake(self._api_key),
                logger=_ws_log,
            )
        except OSError as exc:
            raise PolicyError(
                f"cannot listen on {self._host}:{self._requested_port}: {exc.strerror or exc}"
            ) from exc
        log.info(
            "policy server %r listening on %s (%s)",
            self.metadata.get("policy"),
            self.uri,
            "API key required" if self.requires_api_key else "no API key",
        )
        return self._server

    @property
    def port(self) -> int:
        """The bound port (the requested one until the server is bound)."""
        if self._server is None:
            return self._requested_port
        return int(self._server.socket.getsockname()[1])

    @property
    def requires_api_key(self) -> bool:
        return self._api_key is not None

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
        episodes = EpisodeTracker()
        try:
            ws.send(self._metadata_msg)
            prev_total_ms: float | None = None
            while True:
                message = ws.recv()
                t0 = time.perf_counter()
                reply = self._serve_one(message, prev_total_ms, episodes, peer)
                ws.send(reply)  # bytes: a binary frame; str (an error): a text frame
                prev_total_ms = (time.perf_counter() - t0) * 1000.0
        except ConnectionClosed as exc:
            log.info("connection from %s closed (%s)", peer, exc)

    def _serve_one(
        self,
        message: str | bytes,
        prev_total_ms: float | None,
        episodes: EpisodeTracker,
        peer: object,
    ) -> bytes | str:
        """One reply: packed bytes, or the error as text; never raises for a bad request."""
        try:
            if isinstance(message, str):
                raise protocol.ProtocolError("expected a binary msgpack message, got a text frame")
            request = protocol.unpack(message, self._max_bytes)
            if protocol.is_control(request):
                return protocol.pack(self._control(request, episodes))
            obs = protocol.check_observation(request)
            with self._lock:
                self._start_episode_if_new(obs, episodes, peer)
                t_infer = time.perf_counter()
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
            return protocol.error_text(str(exc))
        except Exception as exc:  # a bug in the policy must not take the server down
            log.error("policy failed:\n%s", traceback.format_exc())
            return protocol.error_text(f"policy failed: {type(exc).__name__}: {exc}")

    def _start_episode_if_new(
        self, obs: Mapping[str, Any], episodes: EpisodeTracker, peer: object
    ) -> None:
        """For a client that never sends reset; holds the policy lock."""
        reason = episodes.new_episode(obs, policy_elsewhere=self._owner is not episodes)
        if reason is not None:
            context = EpisodeContext.from_prompt(obs[protocol.PROMPT_KEY])
            self._policy.reset(context)
            log.info("%s: new episode of %s (%s)", peer, context.task, reason)
        episodes.seen(obs)
        self._owner = episodes

    def _control(self, request: Mapping[str, Any], episodes: EpisodeTracker) -> dict[str, Any]:
        ctrl = request.get(protocol.CTRL_KEY)
        if ctrl != protocol.CTRL_RESET:
            raise protocol.ProtocolError(
                f"unknown control message {ctrl!r}; expected {protocol.CTRL_RESET!r}"
            )
        raw = request.get("context")
        context = None if raw is None else EpisodeContext.from_message(raw)
        with self._lock:
            self._policy.reset(context)
            episodes.explicit = True
            self._owner = episodes
        return {protocol.ACK_KEY: protocol.CTRL_RESET}


@dataclass(frozen=True)
class ServeRequest:
    """What ``s2r serve-policy`` is asked (one field per CLI option, named as it).

    ``policy``: a SPEC (``expert`` with ``experts``, ``scripted``, ``lerobot:DIR`` on
    ``device``, ``ws://HOST:PORT`` as a relay); ``api_key``: the key every client must send
    (``""`` counts as none; required off loopback); ``max_message_mb``: the largest request or
    reply. Validated when built: nothing is loaded or bound by a refused request."""

    policy: str
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    experts: Path | None = None
    device: str | None = None
    api_key: str | None = None
    max_message_mb: float = protocol.DEFAULT_MAX_MESSAGE_BYTES / (1024 * 1024)
    config: Config = field(default_factory=Config)

    def __post_init__(self) -> None:
        if not self.max_message_mb > 0:
            raise RequestError(
                f"{{max_message_mb}} {self.max_message_mb}: expected a positive size"
            )
        if not self.api_key:
            object.__setattr__(self, "api_key", None)
        else:
            try:
                protocol.check_api_key(self.api_key, f"{{api_key}} / {protocol.API_KEY_ENV}")
            except PolicyError as exc:
                raise RequestError(str(exc)) from None
        check_exposure(self.host, self.api_key)

    @property
    def max_message_bytes(self) -> int:
        return int(self.max_message_mb * 1024 * 1024)


@dataclass(frozen=True)
class ServeResult:
    """Where the policy was served until it stopped: ``uri``, the policy's ``name`` (from its
    metadata) and whether clients had to send the key."""

    uri: str
    name: str
    requires_api_key: bool


def serve_policy(request: ServeRequest, progress: ProgressFn = no_progress) -> ServeResult:
    """``s2r serve-policy``: build the policy a SPEC names and serve it until interrupted
    (``KeyboardInterrupt``: the server stops, the policy is closed and this returns). Once the
    server listens, one :class:`Progress` (stage ``"serve"``) says where, as ``message``."""
    resources = PolicyResources(
        expert_set=request.experts, config=request.config, device=request.device
    )
    policy = make_policy(request.policy, resources)
    try:
        server = PolicyServer(
            policy,
            host=request.host,
            port=request.port,
            max_message_bytes=request.max_message_bytes,
            api_key=request.api_key,
        )
        meta = server.metadata
        name = str(meta.get("policy", request.policy))
        server.start()
        try:
            progress(
                Progress(
                    "serve",
                    0,
                    None,
                    message=f"serving {name} ({request.policy}) on {server.uri} "
                    f"· action_dim {meta.get('action_dim')}, chunk_size {meta.get('chunk_size')} "
                    f"· {'API key required' if server.requires_api_key else 'no API key'} "
                    "· Ctrl-C to stop",
                )
            )
            threading.Event().wait()  # until Ctrl-C
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
        return ServeResult(server.uri, name, server.requires_api_key)
    finally:
        policy.close()
