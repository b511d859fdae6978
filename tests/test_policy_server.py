"""The policy server and the ws:// client, over real loopback sockets (127.0.0.x only)."""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
from typer.testing import CliRunner
from websockets.sync.client import connect
from websockets.sync.server import serve as ws_serve

from s2r_cli.cli.app import app
from s2r_cli.errors import PolicyConnectionError, PolicyError, S2RError
from s2r_cli.policy import protocol
from s2r_cli.policy import server as server_module
from s2r_cli.policy.base import EpisodeContext, Policy
from s2r_cli.policy.client import WebsocketPolicy
from s2r_cli.policy.expert_policy import ExpertPolicy
from s2r_cli.policy.protocol import RemotePolicyError
from s2r_cli.policy.server import (
    ExposedServerError,
    PolicyServer,
    is_loopback,
    scene_change,
)
from s2r_cli.policy.spec import PolicyResources, make_policy

LIMIT = 64 * 1024  # small message limit so that oversize tests stay cheap


class CountingPolicy:
    """Returns an (8, 8) chunk whose dx encodes the request count and the state's x.

    A camera named ``explode`` makes it raise a bug, one named ``refuse`` a refusal.
    """

    def __init__(self) -> None:
        self.calls = 0
        self.contexts: list[EpisodeContext | None] = []

    @property
    def metadata(self) -> dict[str, Any]:
        return {"policy": "counting", "action_dim": 8, "chunk_size": 8}

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        self.calls += 1
        if "observation/images/explode" in obs:
            raise RuntimeError("policy bug")
        if "observation/images/refuse" in obs:
            raise PolicyError("cannot do that")
        actions = np.zeros((8, 8))
        actions[:, 0] = self.calls + obs["observation/state"][0]
        actions[:, 6] = 1.0
        return {"actions": actions, "note": "hi"}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self.contexts.append(context)

    def close(self) -> None:
        pass


LEFT_RED = "push the red cube to the left"


def _obs(
    prompt: str = LEFT_RED,
    x: float = 0.5,
    trigger: str | None = None,
    z: float = 0.3,
    poses: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    image = np.zeros((16, 16, 3), np.uint8)
    return protocol.make_observation(
        image,
        [x, 0, z, 0, 0, 0, 1],
        0.0,
        np.zeros(7),
        prompt,
        images=None if trigger is None else {trigger: image},
        object_poses=poses,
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
    raw = ws.recv(timeout=5)
    assert isinstance(raw, bytes), f"expected a binary reply, got the text frame {raw!r}"
    reply = protocol.unpack(raw)
    assert isinstance(reply, dict)
    return reply


def _raw_error(ws: Any, payload: bytes | str) -> str:
    """Send ``payload``; the reply must be an error: a text frame (as openpi's server sends)."""
    ws.send(payload)
    raw = ws.recv(timeout=5)
    assert isinstance(raw, str), f"expected a text frame, got {raw!r}"
    assert "\n" not in raw  # one line
    return raw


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
        (protocol.pack(_obs(trigger="explode")), "policy failed: RuntimeError: policy bug"),
        (protocol.pack(_obs(trigger="refuse")), "cannot do that"),
        (protocol.pack(_obs(prompt="fold the towel")), "prompt 'fold the towel' names no task"),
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
        "prompt",
    ],
)
def test_malformed_requests_get_text_frame_errors_and_the_connection_keeps_serving(
    server: PolicyServer, payload: bytes | str, match: str
) -> None:
    with connect(server.uri, max_size=None) as ws:
        protocol.unpack(ws.recv(timeout=5))  # metadata
        error = _raw_error(ws, payload)
        assert re.search(match, error), error
        good = _raw_request(ws, protocol.pack(_obs()))
        assert good["actions"].shape == (8, 8)


def test_oversized_request_gets_an_error_reply_and_the_connection_keeps_serving(
    server: PolicyServer,
) -> None:
    big = protocol.pack({**_obs(), "observation/image": np.zeros((200, 200, 3), np.uint8)})
    assert LIMIT < len(big) < 2 * LIMIT
    with connect(server.uri, max_size=None) as ws:
        protocol.unpack(ws.recv(timeout=5))
        error = _raw_error(ws, big)
        assert "exceeds the limit" in error and str(LIMIT) in error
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
            RemotePolicyError, match=rf"policy server at {server.uri}: .*RuntimeError: policy bug"
        ):
            client.infer(_obs(trigger="explode"))
        with pytest.raises(RemotePolicyError, match="names no task; expected one of"):
            client.infer(_obs(prompt="fold the towel"))
        with pytest.raises(PolicyError, match="unknown key") as info:
            client.infer({**_obs(), "extra": 1})
        assert not isinstance(info.value, PolicyConnectionError)  # the server answered
        assert client.infer(_obs())["actions"].shape == (8, 8)


def test_client_raises_a_refused_reset_with_the_servers_message() -> None:
    expert = ExpertPolicy({}.__getitem__)  # no scene loader: needs an episode_id
    with PolicyServer(expert, port=0) as srv, WebsocketPolicy(srv.uri) as client:
        with pytest.raises(RemotePolicyError, match="reset failed: expert policy: .*no episode_id"):
            client.reset(EpisodeContext("push_left_red", LEFT_RED))
        client.reset(None)  # the connection still serves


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


# --- clients that never send reset (openpi's) ----------------------------------------------------

RED = np.array([0.50, 0.02, 0.025, 0, 0, 0, 1.0])
BLUE = np.array([0.45, -0.15, 0.025, 0, 0, 0, 1.0])


def _shift(pose: np.ndarray, dx: float = 0.0, dy: float = 0.0) -> np.ndarray:
    return pose + np.array([dx, dy, 0, 0, 0, 0, 0])


def _contexts_after(server: PolicyServer, policy: CountingPolicy, *requests: Any) -> list[Any]:
    """Send each observation on one raw connection (a list: on a new connection each)."""
    policy.contexts.clear()
    for batch in requests:
        with connect(server.uri, max_size=None) as ws:
            ws.recv(timeout=5)
            for obs in batch:
                _raw_request(ws, protocol.pack(obs))
    return [None if c is None else c.task for c in policy.contexts]


def test_episodes_start_on_a_new_connection_or_prompt(
    server: PolicyServer, policy: CountingPolicy
) -> None:
    blue_right = "Push the blue cube to the RIGHT."  # case, spaces and a final dot do not matter
    tasks = _contexts_after(
        server,
        policy,
        [_obs(), _obs(x=0.4), _obs(prompt=blue_right), _obs(prompt=blue_right), _obs()],
        [_obs()],
    )
    assert tasks == ["push_left_red", "push_right_blue", "push_left_red", "push_left_red"]
    assert policy.contexts[1] == EpisodeContext(
        "push_right_blue", "push the blue cube to the right"
    )


def test_episodes_start_when_the_scene_is_reset(
    server: PolicyServer, policy: CountingPolicy
) -> None:
    scene = {"red": RED, "blue": BLUE}
    pushed = {"red": _shift(RED, dy=0.04), "blue": BLUE}
    jumped = {"red": RED, "blue": _shift(BLUE, dx=0.10)}
    tasks = _contexts_after(
        server,
        policy,
        [
            _obs(poses=scene),  # new episode: first request
            _obs(poses=pushed, z=0.03),  # the hand came down by the red cube and pushed it
            _obs(poses=jumped, z=0.03),  # the blue cube moved 10 cm, 16 cm from the hand
            _obs(poses=jumped, z=0.03),
            _obs(poses={"red": RED}, z=0.03),  # other objects: new episode
        ],
    )
    assert tasks == ["push_left_red"] * 3


def test_the_policy_serving_another_connection_starts_a_new_episode(
    server: PolicyServer, policy: CountingPolicy
) -> None:
    with connect(server.uri) as a, connect(server.uri) as b:
        a.recv(timeout=5), b.recv(timeout=5)
        for ws in (a, a, b, a):
            _raw_request(ws, protocol.pack(_obs()))
    assert len(policy.contexts) == 3  # a, then b, then a again


def test_a_client_that_resets_manages_its_episodes(
    server: PolicyServer, policy: CountingPolicy
) -> None:
    context = EpisodeContext("push_left_red", LEFT_RED, episode_id=3)
    with WebsocketPolicy(server.uri) as client:
        client.reset(context)
        client.infer(_obs())
        client.infer(_obs(prompt="push the blue cube to the left"))
        client.infer(_obs(poses={"red": RED}))
    assert policy.contexts == [context]


def test_scene_change_rules() -> None:
    hand_a, hand_b = np.array([0.3, 0.0, 0.3]), np.array([0.5, 0.0, 0.03])
    before = {"red": RED}
    assert scene_change(hand_a, before, hand_a, before) is None
    small = {"red": _shift(RED, dx=0.015)}
    assert scene_change(hand_a, before, hand_a, small) is None  # below OBJECT_MOVED_M
    far = {"red": _shift(RED, dy=0.2)}
    assert "object 'red' moved 20.0 cm" in str(scene_change(hand_a, before, hand_a, far))
    # the hand's path from a to b passes the cube: the arm may have moved it
    assert scene_change(hand_a, before, hand_b, far) is None
    assert "objects changed" in str(scene_change(hand_a, before, hand_a, {}))


def test_scripted_policy_serves_a_client_that_never_resets() -> None:
    with PolicyServer(make_policy("scripted"), port=0) as srv, WebsocketPolicy(srv.uri) as client:
        poses = {"red": RED, "blue": BLUE}
        first = client.infer(_obs(poses=poses))["actions"]
        second = client.infer(_obs(poses=poses))["actions"]
    local = make_policy("scripted")
    local.reset(EpisodeContext.from_prompt(LEFT_RED))
    np.testing.assert_allclose(first, local.infer(_obs(poses=poses))["actions"])
    np.testing.assert_allclose(second, local.infer(_obs(poses=poses))["actions"])


def test_expert_policy_finds_its_episode_by_the_scene(expert_set: Path) -> None:
    from s2r_cli.experts.expert_set import load_expert_set

    experts = load_expert_set(expert_set)
    eid = next(i for i, (_, e) in experts.entries.items() if e.task == "push_right_blue")
    ep = experts.load(eid, with_images=False)
    scene = dict(zip(ep.object_names, ep.init_object_poses, strict=True))
    prompt = "push the blue cube to the right"
    near = {n: _shift(p, 0.01, -0.01) for n, p in scene.items()}  # placed by hand
    policy = make_policy("expert", PolicyResources(expert_set=expert_set))
    with PolicyServer(policy, port=0) as srv:
        with WebsocketPolicy(srv.uri) as client:
            for t in range(2):
                chunk = client.infer(_obs(prompt=prompt, poses=near))["actions"]
                np.testing.assert_allclose(chunk, ep.chunks[t])
        with WebsocketPolicy(srv.uri) as client:  # a new connection: the episode again
            np.testing.assert_allclose(
                client.infer(_obs(prompt=prompt, poses=scene))["actions"], ep.chunks[0]
            )
            off = {n: _shift(p, dy=0.3) for n, p in scene.items()}
            with pytest.raises(RemotePolicyError, match="no episode of task 'push_right_blue'"):
                client.infer(_obs(prompt=prompt, poses=off))
            with pytest.raises(RemotePolicyError, match="no object poses"):
                client.infer(_obs(prompt="push the red cube to the right"))


# --- API key and exposure ----------------------------------------------------------------------

KEY = "k3y-for-tests-only"


@pytest.fixture
def keyed(policy: CountingPolicy) -> Iterator[PolicyServer]:
    with PolicyServer(policy, port=0, api_key=KEY) as srv:
        yield srv


def _handshake_status(port: int, headers: str = "") -> bytes:
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(
            b"GET / HTTP/1.1\r\nHost: localhost\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
            + headers.encode()
            + b"\r\n"
        )
        return s.recv(4096)


def test_s2r_client_with_the_right_key_works_and_a_wrong_or_missing_one_is_refused(
    keyed: PolicyServer, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)  # not even the debug log shows the key
    monkeypatch.delenv(protocol.API_KEY_ENV, raising=False)
    assert keyed.requires_api_key
    with WebsocketPolicy(keyed.uri, api_key=KEY) as client:
        assert client.infer(_obs())["actions"].shape == (8, 8)
    with pytest.raises(PolicyConnectionError, match=r"HTTP 403\): it does not accept this API key"):
        WebsocketPolicy(keyed.uri, api_key="wrong-key")
    with pytest.raises(PolicyConnectionError, match=r"HTTP 401\): it requires an API key"):
        make_policy(keyed.uri)
    monkeypatch.setenv(protocol.API_KEY_ENV, KEY)  # what `s2r evaluate --policy ws://` reads
    client = make_policy(keyed.uri)
    assert client.infer(_obs())["actions"].shape == (8, 8)
    client.close()
    assert KEY not in caplog.text and "wrong-key" not in caplog.text
    assert "refused connection" in caplog.text


@pytest.mark.parametrize(
    ("headers", "status"),
    [
        ("", b"401"),
        ("Authorization: Bearer " + KEY + "\r\n", b"401"),
        ("Authorization: Api-Key nope\r\n", b"403"),
        ("Authorization: Api-Key " + KEY + "x\r\n", b"403"),
        (f"Authorization: Api-Key {KEY}\r\nAuthorization: Api-Key {KEY}\r\n", b"401"),
        ("Authorization: api-key " + KEY + "\r\n", b"101"),
    ],
    ids=["missing", "scheme", "wrong", "longer", "twice", "ok"],
)
def test_the_key_is_checked_at_the_handshake(
    keyed: PolicyServer, headers: str, status: bytes
) -> None:
    answer = _handshake_status(keyed.port, headers)
    assert answer.startswith(b"HTTP/1.1 " + status), answer
    if status == b"401":
        assert b"WWW-Authenticate: Api-Key" in answer


def test_health_check_needs_no_key(keyed: PolicyServer) -> None:
    with socket.create_connection(("127.0.0.1", keyed.port), timeout=5) as s:
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        assert s.recv(100).startswith(b"HTTP/1.1 200")


@pytest.fixture
def no_bind(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any attempt to open a listening socket fails the test."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError(f"tried to listen: {args}")

    monkeypatch.setattr(server_module, "serve", refuse)


@pytest.mark.parametrize(
    "host", ["0.0.0.0", "::", "", "192.0.2.1", "example.org", "::ffff:127.0.0.1"]
)
def test_non_loopback_without_a_key_is_refused_before_binding(
    host: str, policy: CountingPolicy, no_bind: None
) -> None:
    with pytest.raises(
        ExposedServerError, match=rf"host {re.escape(repr(host))} is not a loopback"
    ):
        PolicyServer(policy, host=host, port=0)
    assert issubclass(ExposedServerError, S2RError)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [("127.0.0.1", True), ("127.0.0.2", True), ("::1", True), ("[::1]", True),
     ("localhost", True), ("LOCALHOST", True), ("0.0.0.0", False), ("10.0.0.1", False),
     ("myhost", False), ("", False)],
)  # fmt: skip
def test_is_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_other_loopback_addresses_need_no_key(policy: CountingPolicy) -> None:
    with PolicyServer(policy, host="127.0.0.2", port=0) as srv, WebsocketPolicy(srv.uri) as client:
        assert srv.uri.startswith("ws://127.0.0.2:")
        assert client.infer(_obs())["actions"].shape == (8, 8)


@pytest.mark.parametrize("bad", ["", "has space", "tab\there", "é" * 4, "x" * 257])
def test_unusable_keys_are_refused_without_showing_them(bad: str, policy: CountingPolicy) -> None:
    with pytest.raises(PolicyError, match="printable ASCII") as info:
        PolicyServer(policy, port=0, api_key=bad)
    assert (bad not in str(info.value)) or not bad


runner = CliRunner()


def test_cli_refuses_a_non_loopback_host_without_a_key(
    monkeypatch: pytest.MonkeyPatch, no_bind: None
) -> None:
    monkeypatch.delenv(protocol.API_KEY_ENV, raising=False)
    result = runner.invoke(app, ["serve-policy", "--policy", "scripted", "--host", "0.0.0.0"])
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "error: --host '0.0.0.0' is not a loopback address" in lines[0]
    assert "--api-key or S2R_API_KEY" in lines[0]
    result = runner.invoke(app, ["serve-policy", "--policy", "scripted", "--api-key", "not a key"])
    assert result.exit_code == 1 and "printable ASCII" in result.output
    assert "not a key" not in result.output


def test_cli_help_never_shows_the_key(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(protocol.API_KEY_ENV, KEY)
    result = runner.invoke(app, ["serve-policy", "--help"], terminal_width=200)
    assert result.exit_code == 0
    assert "--api-key" in result.output and "S2R_API_KEY" in result.output
    assert KEY not in result.output


def test_cli_serves_with_the_key_from_the_environment_and_never_prints_it() -> None:
    env = {**os.environ, protocol.API_KEY_ENV: KEY, "COLUMNS": "200"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "s2r_cli", "serve-policy", "--policy", "scripted", "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        m = re.search(r"on (ws://127\.0\.0\.1:\d+)", first)
        assert m, first
        assert "API key required" in first
        with WebsocketPolicy(m.group(1), api_key=KEY) as client:
            assert client.infer(_obs(poses={"red": RED, "blue": BLUE}))["actions"].shape == (8, 8)
        with pytest.raises(PolicyConnectionError, match="HTTP 403"):
            WebsocketPolicy(m.group(1), api_key="wrong-key")
        proc.send_signal(signal.SIGINT)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert KEY not in first + rest


# --- an openpi server (text frame, then close) ------------------------------------------------


def test_client_reads_an_openpi_servers_traceback_and_reconnects() -> None:
    """openpi's server sends the traceback as a text frame, then closes the connection."""
    calls: list[int] = []

    def handler(ws: Any) -> None:
        ws.send(protocol.pack({"action_dim": 8}))  # openpi metadata: no protocol name
        for message in ws:
            calls.append(len(message))
            if len(calls) == 1:
                ws.send("Traceback (most recent call last):\n  ...\nValueError: bad obs\n")
                ws.close(1011)
                return
            ws.send(protocol.pack({"actions": np.zeros((8, 8))}))

    with ws_serve(handler, "127.0.0.1", 0) as srv:
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        uri = f"ws://127.0.0.1:{srv.socket.getsockname()[1]}"
        with WebsocketPolicy(uri) as client:
            with pytest.raises(RemotePolicyError, match=rf"at {uri} failed: ValueError: bad obs"):
                client.infer(_obs())
            assert client.infer(_obs())["actions"].shape == (8, 8)  # a new connection
        srv.shutdown()
