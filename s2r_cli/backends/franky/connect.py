"""Failing fast on a wrong robot address: libfranka's Connect handshake with a timeout.

libfranka waits for the Connect reply without a timeout (a silent host blocked ``franky.Robot``
for minutes), so :func:`probe_libfranka` does the handshake itself before franky connects: a
wrong, dead or non-Franka address fails within seconds, with host, port and what to check in
one line (``tests/test_fr3_connect.py``).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from typing import TYPE_CHECKING, Any

from s2r_cli.errors import BackendError
from s2r_cli.scheduling import calling_thread_scheduling_kept

if TYPE_CHECKING:
    from s2r_cli.backends.franky.config import FrankyDriverConfig

#: libfranka's TCP command ports (robot, gripper).
ROBOT_PORT = 1337
GRIPPER_PORT = 1338


#: What to check when the robot's FCI does not answer (appended to every connect error).
FCI_CHECKS = (
    "check that the FCI is enabled in Desk, the PC's cable is in the control box's LAN port "
    "(not the arm base's) and the PC is on the robot's subnet"
)

#: libfranka's first message per port: the Connect command (id 0) with the research-interface
#: version, ``(header struct, version)``; the bytes franky 2.0 (libfranka 0.21) sends, captured
#: from ``franky.Robot``/``franky.Gripper``. A server of another version still answers (status
#: ``kIncompatibleLibraryVersion``), which proves a libfranka server as well; franky then
#: reports the version clash itself.
_CONNECT: dict[int, tuple[str, int]] = {ROBOT_PORT: ("<III", 10), GRIPPER_PORT: ("<HII", 3)}


def probe_libfranka(host: str, port: int, timeout_s: float, what: str = "robot") -> None:
    """Raise :class:`BackendError` naming ``host:port`` unless a libfranka server answers there.

    franky's own connect has no timeout for the reply (a host that accepts TCP and stays silent
    blocks it for minutes), so this sends libfranka's Connect command itself: TCP connect within
    ``timeout_s``, the reply's header within another ``timeout_s``, then a clean hang-up (FIN,
    and up to 1 s for the server to close its side, so the server has dropped this session
    before franky connects: franky-sim serves one client at a time). The request is the one
    libfranka sends; its UDP port (where a server streams state once connected) is a socket
    bound for the probe and closed with it. Measured against franky-sim: 2-7 ms.
    """
    where = f"{what} at {host}:{port}"
    hdr_fmt, version = _CONNECT.get(port, _CONNECT[ROBOT_PORT])
    hdr_size = struct.calcsize(hdr_fmt)
    try:
        sock = socket.create_connection((host, port), timeout=timeout_s)
    except ConnectionRefusedError:
        raise BackendError(
            f"{where}: connection refused (nothing listens there); {FCI_CHECKS}"
        ) from None
    except TimeoutError:
        raise BackendError(
            f"{where}: no answer within {timeout_s:g} s (no host at that address?); {FCI_CHECKS}"
        ) from None
    except socket.gaierror as exc:
        raise BackendError(
            f"{what} at {host}: cannot resolve the name ({exc.strerror}); give the robot's IP "
            "address, e.g. 172.16.0.2"
        ) from None
    except OSError as exc:
        raise BackendError(
            f"{where}: cannot connect: {exc.strerror or exc}; {FCI_CHECKS}"
        ) from None
    with sock, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        try:
            udp.bind(("0.0.0.0", 0))
            request = struct.pack(hdr_fmt, 0, 0, hdr_size + 4) + struct.pack(
                "<HH", version, udp.getsockname()[1]
            )
            sock.settimeout(timeout_s)
            sock.sendall(request)
            reply = b""
            deadline = time.monotonic() + timeout_s
            while len(reply) < hdr_size:
                sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                chunk = sock.recv(hdr_size - len(reply))
                if not chunk:
                    raise ConnectionResetError
                reply += chunk
        except (ConnectionResetError, BrokenPipeError):
            raise BackendError(
                f"{where}: accepted TCP but closed it without a libfranka reply "
                f"(not a Franka robot?); {FCI_CHECKS}"
            ) from None
        except TimeoutError:
            raise BackendError(
                f"{where}: accepted TCP but sent no libfranka reply within {timeout_s:g} s "
                f"(not a Franka robot?); {FCI_CHECKS}"
            ) from None
        except OSError as exc:
            raise BackendError(
                f"{where}: connection lost before a libfranka reply: {exc.strerror or exc}; "
                f"{FCI_CHECKS}"
            ) from None
        command, command_id, size = struct.unpack(hdr_fmt, reply)
        if (command, command_id) != (0, 0) or not hdr_size < size <= 4096:
            raise BackendError(
                f"{where}: answered, but not in libfranka's protocol (reply header "
                f"{reply.hex()}); is this the robot's FCI address?"
            )
        with contextlib.suppress(OSError):  # hang up; wait for the server to drop the session
            sock.shutdown(socket.SHUT_WR)
            deadline = time.monotonic() + min(timeout_s, 1.0)
            while time.monotonic() < deadline:
                sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                if not sock.recv(4096):
                    break


def open_robot(
    franky: Any, config: FrankyDriverConfig, errors: tuple[type[BaseException], ...]
) -> tuple[Any, Any]:
    """``franky.Robot`` and ``franky.Gripper`` at ``config.host``, each after
    :func:`probe_libfranka` of its port; a franky error (one of ``errors``) raises
    :class:`BackendError` naming host and port."""
    host = config.host
    probe_libfranka(host, ROBOT_PORT, config.connect_timeout_s)
    rt = franky.RealtimeConfig.Enforce if config.enforce_realtime else franky.RealtimeConfig.Ignore
    try:
        with calling_thread_scheduling_kept():
            robot = franky.Robot(host, realtime_config=rt)
    except errors as exc:
        raise BackendError(f"robot at {host}:{ROBOT_PORT}: {type(exc).__name__}: {exc}") from None
    probe_libfranka(host, GRIPPER_PORT, config.connect_timeout_s, what="gripper")
    try:
        gripper = franky.Gripper(host)
    except errors as exc:
        raise BackendError(
            f"gripper at {host}:{GRIPPER_PORT}: {type(exc).__name__}: {exc}"
        ) from None
    return robot, gripper
