"""Drives openpi's own client (``openpi_client``, in its own venv) against a policy server.

Run by tests/test_openpi_client.py with the openpi venv's python (``make install`` builds it), not
by pytest. Reads a plan from stdin, JSON::

    {"host": "127.0.0.1", "port": 8000,
     "steps": [{"op": "connect", "api_key": "..." | null},
               {"op": "infer", "obs": {"prompt": ..., "state": [8], "joints": [7],
                                       "image_hw": [h, w], "object_poses": {name: [7]}}}]}

and prints one JSON line: a result per step, ``{"ok": true, ...}`` or ``{"ok": false, "type":
exception class name, "message": ..., "status": HTTP status of a refused handshake | null}``.
"""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np
from openpi_client.websocket_client_policy import WebsocketClientPolicy


def _observation(spec: dict[str, Any]) -> dict[str, Any]:
    h, w = spec.get("image_hw", [16, 16])
    obs: dict[str, Any] = {
        "observation/image": np.zeros((h, w, 3), np.uint8),
        "observation/state": np.asarray(spec["state"], dtype=np.float64),
        "observation/joints": np.asarray(spec["joints"], dtype=np.float64),
        "prompt": spec["prompt"],
    }
    for name, pose in spec.get("object_poses", {}).items():
        obs[f"observation/object_poses/{name}"] = np.asarray(pose, dtype=np.float64)
    return obs


def _failure(exc: BaseException) -> dict[str, Any]:
    response = getattr(exc, "response", None)
    return {
        "ok": False,
        "type": type(exc).__name__,
        "message": str(exc),
        "status": getattr(response, "status_code", None),
    }


def main() -> None:
    plan = json.load(sys.stdin)
    client: WebsocketClientPolicy | None = None
    results: list[dict[str, Any]] = []
    for step in plan["steps"]:
        try:
            if step["op"] == "connect":
                if client is not None:
                    client._ws.close()
                client = None
                client = WebsocketClientPolicy(plan["host"], plan["port"], step.get("api_key"))
                results.append({"ok": True, "metadata": client.get_server_metadata()})
            elif step["op"] == "infer":
                assert client is not None, "infer before connect"
                client.reset()  # openpi's reset: a no-op, nothing is sent
                reply = client.infer(_observation(step["obs"]))
                actions = reply["actions"]
                results.append(
                    {
                        "ok": True,
                        "keys": sorted(reply),
                        "shape": list(actions.shape),
                        "dtype": str(actions.dtype),
                        "actions": actions.tolist(),
                    }
                )
            else:
                raise ValueError(f"unknown op {step['op']!r}")
        except Exception as exc:
            results.append(_failure(exc))
    if client is not None:
        client._ws.close()
    print(json.dumps(results))


if __name__ == "__main__":
    main()
