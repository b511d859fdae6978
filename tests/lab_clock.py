"""The lab's clock in tests that build a :class:`Config` themselves (the CLI tests get
``lab.clock=lockstep`` from ``conftest.py``)."""

from __future__ import annotations

from s2r_cli.config import Config


def lockstep(cfg: Config) -> Config:
    """``cfg`` with the lab on its own clock (``lab.clock=lockstep``)."""
    return cfg.model_copy(update={"lab": cfg.lab.model_copy(update={"clock": "lockstep"})})
