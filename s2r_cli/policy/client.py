"""``ws://HOST:PORT``: a policy served by ``s2r serve-policy`` (or an openpi-style server).

The client checks each observation before sending it (a bad key fails here, naming the key,
without a round trip), turns every transport failure (refused, dropped, timed out) into a
:class:`~s2r_cli.errors.PolicyConnectionError` naming the server's address — what the server
*says* (an error, sent as a text frame; invalid metadata) is a plain
:class:`~s2r_cli.errors.PolicyError` (:class:`~s2r_cli.policy.protocol.RemotePolicyError` for an
error the server answered with) — and reconnects on the next call after a connection was lost.

The API key (``api_key``, else the ``S2R_API_KEY`` environment variable) goes in openpi's header
``Authorization: Api-Key <key>``; a server that refuses it (HTTP 401/403) raises a
:class:`~s2r_cli.errors.PolicyConnectionError` saying so. Over ``ws://`` the key travels in clear
text: beyond a trusted network use ``wss://`` (a TLS proxy in front of the server) or a tunnel.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Any

from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidStatus, InvalidURI
from websockets.sync.client import ClientConnection, connect

from s2r_cli.errors import PolicyConnectionError, PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext

#: The websockets library's log for the client, capped at INFO: its DEBUG records show the
#: request headers, the API key among them.
_ws_log = logging.getLogger(f"{__name__}.websockets")
_ws_log.setLevel(logging.INFO)


class WebsocketPolicy:
    """A :class:`~s2r_cli.policy.base.Policy` whose ``infer`` runs on a remote server.

    Connects (and reads the server's metadata) on construction. ``open_timeout_s`` bounds the
    connection and the metadata; ``infer_timeout_s`` one inference round trip. ``api_key``
    (default: ``$S2R_API_KEY``, if set and not empty) is sent with every connection.
    """

    def __init__(
        self,
        uri: str,
        *,
        open_timeout_s: float = 5.0,
        infer_timeout_s: float = 120.0,
        max_message_bytes: int = protocol.DEFAULT_MAX_MESSAGE_BYTES,
        api_key: str | None = None,
    ) -> None:
        self.uri = uri
        key = api_key if api_key is not None else (os.environ.get(protocol.API_KEY_ENV) or None)
        self._api_key = (
            None
            if key is None
            else protocol.check_api_key(key, f"API key ({protocol.API_KEY_ENV})")
        )
        self._open_timeout_s = open_timeout_s
        self._infer_timeout_s = infer_timeout_s
        self._max_bytes = max_message_bytes
        self._ws: ClientConnection | None = None
        self._metadata: dict[str, Any] = {}
        self._connect()

    # --- connection ---------------------------------------------------------------------------

    def _connect(self) -> ClientConnection:
        try:
            ws = connect(
                self.uri,
                open_timeout=self._open_timeout_s,
                max_size=2 * self._max_bytes,
                compression=None,
                additional_headers=(
                    None
                    if self._api_key is None
                    else {protocol.AUTH_HEADER: protocol.auth_header_value(self._api_key)}
                ),
                legacy=True,  # a long-lived connection, closed by close()
                logger=_ws_log,
            )
        except InvalidURI as exc:
            raise PolicyError(
                f"policy server address {self.uri!r} is not a ws:// URI: {exc}"
            ) from exc
        except InvalidStatus as exc:
            raise PolicyConnectionError(self._refusal(exc.response.status_code)) from exc
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            raise PolicyConnectionError(
                f"policy server at {self.uri} does not answer: {_reason(exc)}"
            ) from exc
        try:
            raw = ws.recv(timeout=self._open_timeout_s)
        except (TimeoutError, ConnectionClosed) as exc:
            ws.close()
            raise PolicyConnectionError(
                f"policy server at {self.uri} sent no metadata within {self._open_timeout_s:g} s: {_reason(exc)}"
            ) from exc
        try:
            if isinstance(raw, str):
                raise protocol.ProtocolError("a text frame instead of a binary msgpack message")
            metadata = protocol.unpack(raw, self._max_bytes)
        except protocol.ProtocolError as exc:
            ws.close()
            raise PolicyError(f"policy server at {self.uri} sent invalid metadata: {exc}") from exc
        if not isinstance(metadata, dict):
            ws.close()
            raise PolicyError(f"policy server at {self.uri} sent metadata that is not a map")
        action_dim = metadata.get("action_dim", protocol.ACTION_DIM)
        if action_dim != protocol.ACTION_DIM:
            ws.close()
            raise PolicyError(
                f"policy server at {self.uri} serves action_dim {action_dim}, expected {protocol.ACTION_DIM} "
                "(dx, dy, dz, qx, qy, qz, qw, g)"
            )
        self._metadata = metadata
        self._ws = ws
        return ws

    def _refusal(self, status: int) -> str:
        where = f"policy server at {self.uri} refused the connection (HTTP {status})"
        if status == 401 and self._api_key is None:
            return f"{where}: it requires an API key; set {protocol.API_KEY_ENV}"
        if status in (401, 403):
            return f"{where}: it does not accept this API key ({protocol.API_KEY_ENV})"
        return f"{where}: expected a WebSocket policy server"

    def _round_trip(self, request: Mapping[str, Any], timeout_s: float, what: str = "") -> Any:
        data = protocol.pack(request)
        limit = int(self._metadata.get("max_message_bytes", self._max_bytes))
        if len(data) > limit:
            raise PolicyError(
                f"request of {len(data)} bytes exceeds the limit of {limit} bytes of {self.uri}"
            )
        ws = self._ws or self._connect()
        try:
            ws.send(data)
            raw = ws.recv(timeout=timeout_s)
        except TimeoutError as exc:
            self._drop()  # a late reply would be taken for the next one
            raise PolicyConnectionError(
                f"policy server at {self.uri} did not reply within {timeout_s:g} s"
            ) from exc
        except (ConnectionClosed, OSError) as exc:  # OSError: e.g. a reset socket on send
            self._drop()
            raise PolicyConnectionError(
                f"policy server at {self.uri} closed the connection: {_reason(exc)}"
            ) from exc
        if isinstance(raw, str):  # the server refused the request
            if self._metadata.get("protocol") == protocol.PROTOCOL_NAME:  # keeps the connection
                raise protocol.RemotePolicyError(
                    f"policy server at {self.uri}: {what}{raw.strip()}"
                )
            self._drop()  # openpi's server sends a traceback as text, then closes
            last = (raw.strip().splitlines() or ["(empty text frame)"])[-1]
            raise protocol.RemotePolicyError(f"policy server at {self.uri} failed: {what}{last}")
        return protocol.unpack(raw, 2 * self._max_bytes)

    def _drop(self) -> None:
        ws, self._ws = self._ws, None
        if ws is not None:
            ws.close()

    # --- Policy -------------------------------------------------------------------------------

    @property
    def metadata(self) -> dict[str, Any]:
        return dict(self._metadata)

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        request = protocol.check_observation(obs)
        reply = self._round_trip(request, self._infer_timeout_s)
        actions = protocol.check_reply(reply, source=f"policy server at {self.uri}")
        out = dict(reply)
        out["actions"] = actions
        return out

    def reset(self, context: EpisodeContext | None = None) -> None:
        if self._metadata.get("protocol") != protocol.PROTOCOL_NAME:
            return  # an openpi server has no reset message (openpi's client reset is a no-op too)
        request = {
            protocol.CTRL_KEY: protocol.CTRL_RESET,
            "context": None if context is None else context.to_message(),
        }
        reply = self._round_trip(request, self._infer_timeout_s, what="reset failed: ")
        if isinstance(reply, Mapping) and "error" in reply:  # a protocol-version-1 server
            raise protocol.RemotePolicyError(
                f"policy server at {self.uri}: reset failed: {reply['error']}"
            )
        if not isinstance(reply, Mapping) or reply.get(protocol.ACK_KEY) != protocol.CTRL_RESET:
            raise PolicyError(f"policy server at {self.uri}: unexpected reply to reset: {reply!r}")

    def close(self) -> None:
        self._drop()

    def __enter__(self) -> WebsocketPolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _reason(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return text if isinstance(exc, OSError | ConnectionClosed) else f"{type(exc).__name__}: {text}"
