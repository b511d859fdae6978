"""Round-trip overhead of one inference request over the policy protocol, on loopback.

Baseline, measured in the same run: calling the same trivial policy in-process. The request is
what ``evaluate`` sends: one 256x256 RGB image, the 8-vector state, the 7 joints, the prompt.
The round trip is ``WebsocketPolicy.infer``: client-side checks, msgpack encoding, the WebSocket
frame each way, the server's decoding and checks, and the reply's decoding and checks.
Target (issue 6): median overhead under 10 ms.

    .venv/bin/python bench/bench_policy_roundtrip.py [--requests 300] [--size 256]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from s2r_cli.policy import protocol
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.client import WebsocketPolicy
from s2r_cli.policy.server import PolicyServer


class HoldPolicy:
    """Trivial policy: k identity actions (stay in place, gripper open)."""

    metadata: dict[str, Any] = {"policy": "hold", "action_dim": 8, "chunk_size": 8}  # noqa: RUF012

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        actions = np.zeros((8, 8))
        actions[:, 6] = 1.0
        return {"actions": actions}

    def reset(self, context: EpisodeContext | None = None) -> None:
        pass

    def close(self) -> None:
        pass


def _time_ms(fn: Callable[[], object], n: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1000.0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--requests", type=int, default=300)
    parser.add_argument("--size", type=int, default=256, help="image side in pixels")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (args.size, args.size, 3), dtype=np.uint8)
    obs = protocol.make_observation(
        image,
        [0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0],
        0.0,
        np.zeros(7),
        "push the red cube to the left",
    )
    policy = HoldPolicy()
    print(
        f"request: {args.size}x{args.size} RGB + state, {len(protocol.pack(obs))} bytes; {args.requests} requests"
    )

    local = _time_ms(lambda: policy.infer(obs), args.requests, warmup=20)
    with PolicyServer(policy, port=0) as server, WebsocketPolicy(server.uri) as client:
        remote = _time_ms(lambda: client.infer(obs), args.requests, warmup=20)

    def row(name: str, ms: np.ndarray) -> None:
        print(f"  {name:<28} median {np.median(ms):8.3f} ms   p95 {np.percentile(ms, 95):8.3f} ms")

    row("in-process (baseline)", local)
    row("websocket round trip", remote)
    overhead = remote - np.median(local)
    row("overhead (round trip - base)", overhead)
    med = float(np.median(overhead))
    print(f"  round trip / in-process median: {np.median(remote) / np.median(local):.0f}x")
    print(
        f"  target: median overhead < 10 ms -> {'met' if med < 10.0 else 'NOT met'} ({med:.2f} ms)"
    )


if __name__ == "__main__":
    main()
