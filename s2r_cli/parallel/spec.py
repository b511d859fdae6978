"""What runs the work: this process, a local process pool, or a Ray cluster."""

from __future__ import annotations

from dataclasses import dataclass

from s2r_cli.errors import RequestError


@dataclass(frozen=True)
class ParallelSpec:
    """``workers`` local processes (1 = in this process), or Ray when ``ray_address`` is set
    (``"auto"`` or ``"HOST:PORT"``); with Ray the cluster's CPUs set the parallelism."""

    workers: int = 1
    ray_address: str | None = None

    def check(self) -> None:
        """Errors name the request fields ``workers`` and ``ray`` (the option names)."""
        if self.workers < 1:
            raise RequestError(f"{{workers}} {self.workers}: expected a positive integer")
        if self.ray_address is not None and not self.ray_address.strip():
            raise RequestError("{ray} '': expected 'auto' or HOST:PORT of the Ray head")
