"""``s2r serve-policy``."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from s2r_cli.cli.common import (
    ConfigOpt,
    DeviceOpt,
    SetOpt,
    api_key_option,
    build_config,
    console,
    experts_option,
    policy_option,
)
from s2r_cli.policy.server import DEFAULT_HOST, DEFAULT_PORT, ServeRequest
from s2r_cli.policy.server import serve_policy as run_server
from s2r_cli.progress import Progress


def serve_policy(
    policy: Annotated[
        str,
        policy_option(
            "expert | scripted | lerobot:DIR | ws://HOST:PORT (a relay) | ensemble:SPEC+SPEC"
        ),
    ],
    host: Annotated[
        str,
        typer.Option(help="Address to bind; anything but loopback (e.g. 0.0.0.0) needs --api-key."),
    ] = DEFAULT_HOST,
    port: Annotated[int, typer.Option(help="TCP port (0: any free port, printed).")] = DEFAULT_PORT,
    experts: Annotated[Path | None, experts_option("Expert set (for --policy expert).")] = None,
    device: DeviceOpt = None,
    api_key: Annotated[
        str | None,
        api_key_option(
            "Key every client must send as 'Authorization: Api-Key <key>' (openpi's header); "
            "required off loopback."
        ),
    ] = None,
    max_message_mb: Annotated[
        float, typer.Option(help="Largest request or reply, MB (larger ones get an error).")
    ] = 32.0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Serve a policy over the inference protocol (msgpack over WebSocket, openpi-style).

    On connect the server sends its metadata; each request is an observation map (image,
    state, joints, prompt), each reply {"actions": (H, 8), "server_timing": ...}. Malformed or
    oversized requests get an error as a text frame (openpi's client raises it) and the server
    keeps serving. No pickle anywhere. openpi's client works as is: it never resets, so the
    task comes from the prompt (a task instruction) and a new prompt, scene or connection
    starts a new episode. Off loopback, clients must send the API key. Stops on Ctrl-C or
    SIGTERM.

    Examples:

      s2r serve-policy --policy lerobot:outputs/act/pretrained_model --port 8000

      S2R_API_KEY=SECRET s2r serve-policy --policy scripted --host 0.0.0.0   # network, key required

      s2r serve-policy --policy expert --experts experts --port 0
    """
    request = ServeRequest(
        policy=policy,
        host=host,
        port=port,
        experts=experts,
        device=device,
        api_key=api_key,
        max_message_mb=max_message_mb,
        config=build_config(config, set_),
    )  # refused before the policy loads or anything binds
    with _sigterm_as_interrupt():  # docker stop / systemd: same as Ctrl-C
        run_server(request, _print_message)
    console.print("stopped", highlight=False)


def _print_message(p: Progress) -> None:
    if p.message:
        console.print(p.message, highlight=False)


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt
