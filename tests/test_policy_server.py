"""The policy server and the ws:// client, over real loopback sockets."""

from __future__ import annotations

import re
import socket
from collections.abc import Iterator, Mapping
from typing import Any

import msgpack
import numpy as np
import pytest
from websockets.sync.client import connect

from s2r_cli.errors import PolicyConnectionError, PolicyError
from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.client import WebsocketPolicy
from s2r_cli.policy.server import PolicyServer
from s2r_cli.policy.spec import make_policy

LIMIT = 64 * 1024  # small message limit so that oversize tests stay cheap


class CountingPolicy:
    """Returns an (8, 8) chunk whose dx encodes the request count and the state's x."""

    def __init__(self) -> None:
        self.calls = 0
        self.contexts: list[EpisodeContext | None] = []

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "counting", "action_dim": 8, "chunk_size": 8}

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        self.calls += 1
        if obs["prompt"] == "explode":
            raise RuntimeError("policy bug")
        if obs["prompt"] == "refuse":
            raise PolicyError("cannot do that")
        actions = np.zeros((8, 8))
        actions[:, 0] = self.calls + obs["observation/state"][0]
        actions[:, 6] = 1.0
        return {"actions": actions, "note": "hi"}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self.contexts.append(context)

    def close(self) -> None:
        pass


def _obs(prompt: str = "push the red cube to the left", x: float = 0.5) -> dict[str, Any]:
    return protocol.make_observation(
        np.zeros((16, 16, 3), np.uint8), [x, 0, 0.3, 0, 0, 0, 1], 0.0, np.zeros(7), prompt
    )


@pytest.fixture
def policy() -> CountingPolicy:
    return CountingPolicy()


@pytest.fixture
def server(policy: CountingPolicy) -> Iterator[PolicyServer]:
    with PolicyServer(policy, port=0, max_message_bytes=LIMIT) as srv:
        yield srv


def _raw_request(ws: Any, payload: bytes | str) -> dict[str, Any]:
    ws.send(payload)
    reply = protocol.unpack(ws.recv(timeout=5))
    assert isinstance(reply, dict)
    return reply


def test_metadata_on_connect_and_infer(server: PolicyServer, policy: CountingPolicy) -> None:
    assert server.uri.startswith("ws://127.0.0.1:")
    client = make_policy(server.uri)
    assert isinstance(client, Policy)
    md = client.metadata
    assert md["action_dim"] == 8 and md["chunk_size"] == 8 and md["policy"] == "counting"
    assert md["protocol"] == protocol.PROTOCOL_NAME and md["max_message_bytes"] == LIMIT
    reply = client.infer(_obs(x=0.25))
    assert reply["actions"].shape == (8, 8)
    np.testing.assert_allclose(reply["actions"][:, 0], 1.25)
    assert reply["note"] == "hi"
    assert reply["server_timing"]["infer_ms"] >= 0.0
    reply = client.infer(_obs())
    assert "prev_total_ms" in reply["server_timing"]
    client.close()


def test_reset_forwards_the_episode_context(server: PolicyServer, policy: CountingPolicy) -> None:
    with WebsocketPolicy(server.uri) as client:
        client.reset(EpisodeContext("push_left_red", "push the red cube to the left", episode_id=3))
        client.reset(None)
    assert policy.contexts == [
        EpisodeContext("push_left_red", "push the red cube to the left", 3),
        None,
    ]


@pytest.mark.parametrize(
    ("payload", "match"),
    [
        (b"\xc1not msgpack", "not valid msgpack"),
        ("a text frame", "text frame"),
        (protocol.pack([1, 2, 3]), "expected a map"),
        (protocol.pack({"prompt": "x"}), "missing 'observation/image'"),
        (
            msgpack.packb(
                {
                    "observation/image": {
                        b"__ndarray__": True,
                        b"data": b"\0" * 8,
                        b"dtype": "|O",
                        b"shape": [1],
                    }
                }
            ),
            "not allowed",
        ),
        (protocol.pack({**_obs(), "observation/state": np.zeros(3)}), r"\(8,\) float"),
        (protocol.pack({"__ctrl__": "launch"}), "unknown control message"),
        (protocol.pack({"__ctrl__": "reset", "context": {"task": 1}}), "must be strings"),
        (protocol.pack(_obs(prompt="explode")), "policy failed: RuntimeError: policy bug"),
        (protocol.pack(_obs(prompt="refuse")), "cannot do that"),
    ],
    ids=[
        "garbage",
        "text",
        "list",
        "missing",
        "object-dtype",
        "shape",
        "ctrl",
        "context",
        "bug",
        "refusal",
    ],
)
def test_malformed_requests_get_error_replies_and_the_connection_keeps_serving(
    server: PolicyServer, payload: bytes | str, match: str
) -> None:
    with connect(server.uri, max_size=None) as ws:
        protocol.unpack(ws.recv(timeout=5))  # metadata
        reply = _raw_request(ws, payload)
        assert set(reply) == {"error"}
        assert re.search(match, reply["error"]), reply["error"]
        good = _raw_request(ws, protocol.pack(_obs()))
        assert good["actions"].shape == (8, 8)


def test_oversized_request_gets_an_error_reply_and_the_connection_keeps_serving(
    server: PolicyServer,
) -> None:
    big = protocol.pack({**_obs(), "observation/image": np.zeros((200, 200, 3), np.uint8)})
    assert LIMIT < len(big) < 2 * LIMIT
    with connect(server.uri, max_size=None) as ws:
        protocol.unpack(ws.recv(timeout=5))
        reply = _raw_request(ws, big)
        assert "exceeds the limit" in reply["error"] and str(LIMIT) in reply["error"]
        assert _raw_request(ws, protocol.pack(_obs()))["actions"].shape == (8, 8)


def test_huge_request_closes_only_that_connection(server: PolicyServer) -> None:
    huge = protocol.pack({**_obs(), "observation/image": np.zeros((300, 300, 3), np.uint8)})
    assert len(huge) > 2 * LIMIT
    with connect(server.uri, max_size=None) as ws:
        protocol.unpack(ws.recv(timeout=5))
        ws.send(huge)
        with pytest.raises(Exception) as info:
            ws.recv(timeout=5)
        assert "1009" in str(info.value)  # message too big
    with WebsocketPolicy(server.uri) as client:  # the server still serves new connections
        assert client.infer(_obs())["actions"].shape == (8, 8)


def test_client_refuses_oversized_request_before_sending(server: PolicyServer) -> None:
    with WebsocketPolicy(server.uri) as client:
        obs = _obs()
        obs["observation/image"] = np.zeros((200, 200, 3), np.uint8)
        with pytest.raises(PolicyError, match="exceeds the limit"):
            client.infer(obs)
        assert client.infer(_obs())["actions"].shape == (8, 8)


def test_client_raises_error_replies_as_policy_errors(server: PolicyServer) -> None:
    with WebsocketPolicy(server.uri) as client:
        with pytest.raises(
            PolicyError, match=rf"policy server at {server.uri}: .*RuntimeError: policy bug"
        ):
            client.infer(_obs(prompt="explode"))
        with pytest.raises(PolicyError, match="unknown key") as info:
            client.infer({**_obs(), "extra": 1})
        assert not isinstance(info.value, PolicyConnectionError)  # the server answered
        assert client.infer(_obs())["actions"].shape == (8, 8)


def test_client_reconnects_after_server_restart(policy: CountingPolicy) -> None:
    srv = PolicyServer(policy, port=0).start()
    port = srv.port
    client = WebsocketPolicy(srv.uri)
    srv.stop()
    with pytest.raises(PolicyConnectionError, match=f"policy server at ws://127.0.0.1:{port}"):
        client.infer(_obs())
    with PolicyServer(policy, port=port):
        assert client.infer(_obs())["actions"].shape == (8, 8)
    client.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_unreachable_server_names_the_address() -> None:
    uri = f"ws://127.0.0.1:{_free_port()}"
    with pytest.raises(PolicyConnectionError, match=rf"policy server at {uri} does not answer"):
        make_policy(uri)


def test_silent_server_times_out_naming_the_address() -> None:
    """A TCP listener that never completes the WebSocket handshake."""
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(1)
        uri = f"ws://127.0.0.1:{listener.getsockname()[1]}"
        with pytest.raises(PolicyConnectionError, match=rf"policy server at {uri} does not answer"):
            WebsocketPolicy(uri, open_timeout_s=0.5)


def test_health_check(server: PolicyServer) -> None:
    with socket.create_connection(("127.0.0.1", server.port), timeout=5) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        assert s.recv(100).startswith(b"HTTP/1.1 200")


def test_port_in_use_is_a_policy_error(server: PolicyServer, policy: CountingPolicy) -> None:
    with pytest.raises(PolicyError, match=f"cannot listen on 127.0.0.1:{server.port}"):
        PolicyServer(policy, port=server.port).start()
