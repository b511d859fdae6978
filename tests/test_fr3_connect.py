"""Connecting to an FR3 fails fast: :func:`probe_libfranka` before ``franky.Robot``.

Every peer here is a loopback address of this machine (127.0.0.x; no traffic leaves it): a
listener that accepts and stays silent, one that hangs up, one that answers in another protocol,
a port nobody listens on, a listener whose queue is full (SYNs dropped: "no host answers"), and a
fake libfranka server that checks the probe's Connect request. The embedded lab (franky-sim)
connecting through the same probe is covered by ``test_lab_backend.py``. Times are measured and
only bounded loosely (hang guards), never asserted tight.
"""

from __future__ import annotations

import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from s2r_cli.backends.franky.config import FrankyDriverConfig
from s2r_cli.backends.franky.connect import GRIPPER_PORT, ROBOT_PORT, probe_libfranka
from s2r_cli.backends.franky.driver import FrankyDriver
from s2r_cli.cli.app import app
from s2r_cli.errors import BackendError

#: what every connect error tells the user to check
CHECKS = ("FCI is enabled in Desk", "control box's LAN port", "robot's subnet")


def _bind_loopback(port: int, first: int = 77) -> socket.socket:
    """A TCP socket bound to ``127.0.0.<first..>:port`` (the first free one; other test runs
    and the lab tests may hold some of these addresses)."""
    for i in range(first, first + 40):
        sock = socket.socket()
        try:
            sock.bind((f"127.0.0.{i}", port))
            return sock
        except OSError:
            sock.close()
    raise RuntimeError(f"no free 127.0.0.x:{port} from 127.0.0.{first}")  # pragma: no cover


class Peer:
    """A listener on a loopback address; ``on_accept`` handles each connection in a thread."""

    def __init__(
        self,
        on_accept: Callable[[socket.socket], None] | None,
        port: int = ROBOT_PORT,
        first: int = 77,
    ) -> None:
        self.sock = _bind_loopback(port, first)
        self.host, self.port = self.sock.getsockname()
        self.held: list[socket.socket] = []
        self.errors: list[BaseException] = []
        self.sock.listen(8)
        self.sock.settimeout(0.2)
        self._stop = threading.Event()
        self._on_accept = on_accept
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            self.held.append(conn)
            if self._on_accept is not None:
                try:
                    self._on_accept(conn)
                except BaseException as exc:  # reported by the test
                    self.errors.append(exc)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for conn in self.held:
            conn.close()
        self.sock.close()


@pytest.fixture
def silent() -> Iterator[Peer]:
    """Accepts TCP, never says a word (a host that is not a Franka robot, a stuck server)."""
    peer = Peer(None)
    yield peer
    peer.close()


def _probe_error(host: str, port: int = ROBOT_PORT, timeout_s: float = 1.0) -> tuple[str, float]:
    t0 = time.monotonic()
    with pytest.raises(BackendError) as exc:
        probe_libfranka(host, port, timeout_s)
    return str(exc.value), time.monotonic() - t0


def _assert_one_line_naming(message: str, host: str, port: int = ROBOT_PORT) -> None:
    assert "\n" not in message
    assert f"{host}:{port}" in message
    for check in CHECKS:
        assert check in message, message


def test_silent_peer_fails_after_the_reply_timeout(silent: Peer) -> None:
    message, elapsed = _probe_error(silent.host)
    _assert_one_line_naming(message, silent.host)
    assert "accepted TCP but sent no libfranka reply within 1 s" in message
    assert elapsed < 10.0  # measured ~1.0 s (the reply timeout)


def test_peer_that_hangs_up_fails_at_once() -> None:
    peer = Peer(lambda conn: conn.close())
    try:
        message, elapsed = _probe_error(peer.host)
    finally:
        peer.close()
    _assert_one_line_naming(message, peer.host)
    assert "closed it without a libfranka reply" in message
    assert elapsed < 10.0  # measured ~0.1 s


def test_peer_speaking_another_protocol_is_named() -> None:
    peer = Peer(lambda conn: conn.sendall(b"HTTP/1.1 400 Bad Request\r\n\r\n"))
    try:
        message, _ = _probe_error(peer.host)
    finally:
        peer.close()
    assert f"{peer.host}:{ROBOT_PORT}: answered, but not in libfranka's protocol" in message
    assert "\n" not in message


def test_nothing_listening_is_refused_at_once() -> None:
    reserved = _bind_loopback(ROBOT_PORT, first=117)  # bound, not listening: connect is refused
    host = reserved.getsockname()[0]
    try:
        message, elapsed = _probe_error(host)
    finally:
        reserved.close()
    _assert_one_line_naming(message, host)
    assert "connection refused (nothing listens there)" in message
    assert elapsed < 10.0


def test_no_answer_at_all_fails_after_the_connect_timeout() -> None:
    """A full accept queue drops SYNs, as a wrong address on the robot's subnet does."""
    listener = _bind_loopback(ROBOT_PORT, first=157)
    host = listener.getsockname()[0]
    listener.listen(0)
    queued = socket.create_connection((host, ROBOT_PORT), timeout=1.0)  # fills the queue
    try:
        message, elapsed = _probe_error(host, timeout_s=1.0)
    finally:
        queued.close()
        listener.close()
    _assert_one_line_naming(message, host)
    assert "no answer within 1 s" in message
    assert elapsed < 10.0  # measured ~1.0 s


def _fake_libfranka(
    header: str, version: int, seen: list[tuple[object, ...]]
) -> Callable[[socket.socket], None]:
    """A server that checks the Connect request, answers it like libfranka's, and closes its
    side once the client hangs up (what a real server does)."""
    size = struct.calcsize(header)

    def serve(conn: socket.socket) -> None:
        conn.settimeout(5.0)
        request = b""
        while len(request) < size + 4:
            chunk = conn.recv(size + 4 - len(request))
            assert chunk, "client hung up before its Connect request"
            request += chunk
        fields = struct.unpack(header + "HH", request)
        seen.append(fields)
        # status kSuccess (0), the server's version, as franky-sim answers (8 payload bytes)
        reply = struct.pack(header, 0, fields[1], size + 8) + struct.pack("<HH4x", 0, version)
        conn.sendall(reply)
        assert conn.recv(64) == b"", "expected the client to hang up after the reply"
        seen.append(("hung up",))
        conn.close()

    return serve


@pytest.mark.parametrize(
    ("port", "header", "version"), [(ROBOT_PORT, "<III", 10), (GRIPPER_PORT, "<HII", 3)]
)
def test_libfranka_server_passes_the_probe(port: int, header: str, version: int) -> None:
    seen: list[tuple[object, ...]] = []
    peer = Peer(_fake_libfranka(header, version, seen), port=port)
    try:
        probe_libfranka(peer.host, port, 2.0)
        t_end = time.monotonic() + 5.0
        while len(seen) < 2 and time.monotonic() < t_end and not peer.errors:
            time.sleep(0.01)
    finally:
        peer.close()
    assert not peer.errors, peer.errors
    command, command_id, size, sent_version, udp_port = seen[0]
    # libfranka's own first message: Connect (0), id 0, the whole message's size, the version
    assert (command, command_id, size, sent_version) == (0, 0, struct.calcsize(header) + 4, version)
    assert isinstance(udp_port, int) and 0 < udp_port < 65536
    assert seen[1] == ("hung up",)  # the probe waited for the server to drop its session


def test_driver_fails_fast_on_a_silent_peer(silent: Peer) -> None:
    t0 = time.monotonic()
    with pytest.raises(BackendError) as exc:
        FrankyDriver(FrankyDriverConfig(host=silent.host, connect_timeout_s=1.0))
    elapsed = time.monotonic() - t0
    _assert_one_line_naming(str(exc.value), silent.host)
    assert elapsed < 10.0  # measured ~1.0 s; franky.Robot alone blocked > 100 s here


@pytest.mark.timeout(60)
def test_replay_on_a_silent_fr3_is_one_line_and_quick(
    silent: Peer, expert_set: Path, tmp_path: Path
) -> None:
    t0 = time.monotonic()
    result = CliRunner().invoke(
        app,
        [
            "replay", "--experts", str(expert_set), "--backend", "fr3", "--robot-ip", silent.host,
            "--camera", "0", "--out", str(tmp_path / "real"), "--episodes", "0",
        ],
        catch_exceptions=False,
    )  # fmt: skip
    elapsed = time.monotonic() - t0
    assert result.exit_code == 1, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in result.output, result.output
    _assert_one_line_naming(errors[0], silent.host)
    assert "no libfranka reply within 3 s" in errors[0]  # the fr3 backend's connect timeout
    assert elapsed < 20.0  # measured ~3 s; a hang guard, not a timing claim


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_franky_sim_answers_the_probe_and_franky_connects_after_it() -> None:
    """The probe's Connect and hang-up leave franky-sim (one client at a time) ready for
    franky: probe both ports repeatedly, then connect the driver and read the ready pose."""
    from s2r_cli.backends.lab.server import LabServer
    from s2r_cli.config import Config

    cfg = Config()
    with LabServer(cfg.scene, cfg.camera, cfg.robot.ready_q_rad) as server:
        for _ in range(3):
            probe_libfranka(server.host, ROBOT_PORT, 3.0)
            probe_libfranka(server.host, GRIPPER_PORT, 3.0, what="gripper")
        with FrankyDriver(FrankyDriverConfig(host=server.host)) as driver:
            state = driver.state()
            assert state.q_rad == pytest.approx(cfg.robot.ready_q_rad, abs=1e-2)
            assert driver.gripper_width_m == pytest.approx(0.08, abs=1e-3)
