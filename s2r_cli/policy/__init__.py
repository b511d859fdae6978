"""Chunk policies and the inference protocol (``s2r serve-policy``, ``s2r evaluate --policy``).

* :mod:`.base` — the :class:`~s2r_cli.policy.base.Policy` interface and the episode context;
* :mod:`.protocol` — msgpack + numpy messages, request/reply schemas;
* :mod:`.server` / :mod:`.client` — the WebSocket server and the ``ws://`` policy;
* :mod:`.spec` — SPEC strings and the registry; one module per policy kind.

Importing this package imports nothing else (no torch, no lerobot, no server).
"""
