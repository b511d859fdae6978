"""Reaching a Ray cluster: the optional import, a quick check of the head, the connection.

``ray.init`` towards a head that is down waits minutes before it gives up, so a ``HOST:PORT``
is checked first: a TCP connection and the HTTP/2 greeting every gRPC server answers (Ray's
GCS is one). A port with nothing behind it, a host that does not answer, or a listener that
stays silent is one line naming the address, within :data:`PROBE_TIMEOUT_S`.
"""

from __future__ import annotations

import signal
import socket
import sys
import threading
from types import ModuleType
from typing import Any

from s2r_cli.errors import ClusterError, InputError

PROBE_TIMEOUT_S = 5.0
INSTALL_HINT = "pip install 's2r[ray]'"
# The HTTP/2 client preface and an empty SETTINGS frame; a server answers with SETTINGS.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_H2_SETTINGS = 0x4

_connected: str | None = None  # the address this process is connected to
_sigterm_before: Any = None  # ray.init installs its own SIGTERM handler; disconnect restores


def import_ray(address: str) -> ModuleType:
    """``ray``, or a one-line error saying how to install the extra."""
    try:
        import ray
    except ImportError:
        raise ClusterError(
            f"{{ray}} {address}: the Ray engine needs the optional ray extra: {INSTALL_HINT}"
        ) from None
    return ray


def split_address(address: str) -> tuple[str, int]:
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"{{ray}} {address!r}: expected 'auto' or HOST:PORT of the Ray head")
    return host.strip("[]"), int(port)


def probe_head(address: str, timeout_s: float | None = None) -> None:
    """Raise :class:`ClusterError` unless a gRPC server answers at ``HOST:PORT``."""
    host, port = split_address(address)
    timeout_s = PROBE_TIMEOUT_S if timeout_s is None else timeout_s
    why = ""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            sock.settimeout(timeout_s)
            sock.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:
                chunk = sock.recv(9 - len(head))
                if not chunk:
                    break
                head += chunk
        if len(head) < 9 or head[3] != _H2_SETTINGS:
            why = "something listens there but it is not a Ray head (no gRPC answer)"
    except TimeoutError:
        why = f"no answer within {timeout_s:g} s"
    except OSError as exc:
        why = exc.strerror or str(exc)
    if why:
        raise ClusterError(
            f"{{ray}} {address}: cannot reach the Ray head ({why.lower()}); start one with "
            f"`ray start --head` or pass its HOST:PORT"
        )


def connect(address: str) -> Any:
    """Connect this process to the cluster at ``address`` (once; again if it changes)."""
    global _connected, _sigterm_before
    ray = import_ray(address)
    if ray.is_initialized() and _connected == address:
        return ray
    if ray.is_initialized():
        ray.shutdown()
    if address != "auto" and not address.startswith("ray://"):
        probe_head(address)
    if threading.current_thread() is threading.main_thread():
        _sigterm_before = signal.getsignal(signal.SIGTERM)
    try:
        # Workers' output stays on their nodes (it would tear the progress bar); errors come
        # back as exceptions.
        ray.init(address=address, log_to_driver=False, configure_logging=False)
    except ConnectionError:
        if address != "auto":
            raise ClusterError(f"{{ray}} {address}: cannot connect to the Ray cluster") from None
        raise ClusterError(
            "{ray} auto: no Ray cluster found from this node (none started here with "
            "`ray start`, RAY_ADDRESS unset); pass the head's HOST:PORT"
        ) from None
    except Exception as exc:  # a version mismatch (RuntimeError), ...
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ClusterError(
            f"{{ray}} {address}: cannot connect to the Ray cluster ({first})"
        ) from None
    _connected = address
    return ray


def disconnect() -> None:
    """Leave the cluster (the next :func:`connect` starts anew); nothing if not connected."""
    global _connected, _sigterm_before
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()
    if _sigterm_before is not None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _sigterm_before)
    _connected, _sigterm_before = None, None
