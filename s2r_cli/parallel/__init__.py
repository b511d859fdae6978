"""The execution layer: embarrassingly parallel work in this process, a local process pool
or on a Ray cluster (the optional ``ray`` extra), behind one call, :func:`run_unordered`."""

from s2r_cli.parallel.run import prepare, run_unordered
from s2r_cli.parallel.spec import ParallelSpec

__all__ = ["ParallelSpec", "prepare", "run_unordered"]
