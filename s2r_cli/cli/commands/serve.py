"""``s2r serve-policy``."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from types import FrameType
from typing import Annotated

import typer

from s2r_cli.cli.common import ConfigOpt, SetOpt, build_config, console
from s2r_cli.policy.protocol import API_KEY_ENV, check_api_key
from s2r_cli.policy.server import DEFAULT_HOST, DEFAULT_PORT, PolicyServer, check_exposure
from s2r_cli.policy.spec import PolicyResources, make_policy


def serve_policy(
    policy: Annotated[
        str,
        typer.Option(
            "--policy",
            "-p",
            help="expert | scripted | lerobot:DIR | ws://HOST:PORT (a relay)",
            show_default=False,
        ),
    ],
    host: Annotated[
        str,
        typer.Option(help="Address to bind; anything but loopback (e.g. 0.0.0.0) needs --api-key."),
    ] = DEFAULT_HOST,
    port: Annotated[int, typer.Option(help="TCP port (0: any free port, printed).")] = DEFAULT_PORT,
    experts: Annotated[
        Path | None,
        typer.Option(
            "--experts", "-e", help="Expert set (for --policy expert).", show_default=False
        ),
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(help="torch device of a lerobot: policy (cpu, cuda).", show_default=False),
    ] = None,
    api_key: Annotated[
        str | None,
        typer.Option(
            "--api-key",
            envvar=API_KEY_ENV,
            help="Key every client must send as 'Authorization: Api-Key <key>' (openpi's header); "
            "required off loopback. Prefer the environment variable: a command line is visible "
            "to other users.",
            show_default=False,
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
    cfg = build_config(config, set_)
    if max_message_mb <= 0:
        from s2r_cli.errors import InputError

        raise InputError(f"--max-message-mb {max_message_mb}: expected a positive size")
    key = api_key or None  # an empty S2R_API_KEY is no key
    if key is not None:
        check_api_key(key, f"--api-key / {API_KEY_ENV}")
    check_exposure(host, key)  # before the policy loads or anything binds
    model = make_policy(policy, PolicyResources(expert_set=experts, config=cfg, device=device))
    try:
        server = PolicyServer(
            model,
            host=host,
            port=port,
            max_message_bytes=int(max_message_mb * 1024 * 1024),
            api_key=key,
        )
        server.start()
        previous = signal.signal(
            signal.SIGTERM, _interrupt
        )  # docker stop / systemd: same as Ctrl-C
        try:
            meta = server.metadata
            console.print(
                f"serving [bold]{meta.get('policy', policy)}[/] ({policy}) on [bold]{server.uri}[/] "
                f"· action_dim {meta.get('action_dim')}, chunk_size {meta.get('chunk_size')} "
                f"· {'API key required' if server.requires_api_key else 'no API key'} "
                "· Ctrl-C to stop",
                highlight=False,
            )
            threading.Event().wait()  # until Ctrl-C
        except KeyboardInterrupt:
            console.print("stopped", highlight=False)
        finally:
            signal.signal(signal.SIGTERM, previous)
            server.stop()
    finally:
        model.close()


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt
