"""Shared fixtures: small real expert sets, generated once per test session."""

from __future__ import annotations

import os
import signal
from collections.abc import Generator
from pathlib import Path

import pytest

from s2r_cli.config import Config
from s2r_cli.experts.generate import generate_expert_set
from s2r_cli.tasks import ALL_TASKS

# A job started in the background by a shell inherits SIGINT *ignored*, and so would every
# process the tests start (an ignored signal stays ignored across exec). The Ctrl-C tests need
# the default: installing Python's handler here makes children start with SIG_DFL again.
signal.signal(signal.SIGINT, signal.default_int_handler)


# --- CI=true: a skip is a failure ------------------------------------------------------------
# Every skip in this suite is a missing dependency (``pytest.importorskip``, an extra's venv);
# CI installs all of them, so there a skip means a broken install and must not pass silently.


def _skip_fails_in_ci(report: pytest.CollectReport | pytest.TestReport) -> None:
    if os.environ.get("CI") != "true" or not report.skipped or hasattr(report, "wasxfail"):
        return
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = f"skipped under CI=true (CI must install every dependency): {reason}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(
    item: pytest.Item, call: pytest.CallInfo[None]
) -> Generator[None, pytest.TestReport, pytest.TestReport]:
    report = yield
    _skip_fails_in_ci(report)
    return report


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(
    collector: pytest.Collector,
) -> Generator[None, pytest.CollectReport, pytest.CollectReport]:
    report = yield
    _skip_fails_in_ci(report)
    return report


# --- the lab's clock ---------------------------------------------------------------------------
# Every test that is not about real time runs the lab on its own clock (lab.clock=lockstep):
# repeatable, and untouched by whatever else loads the machine. The tests of real time itself
# (reflexes, aborts, retries, the tick under load) are marked ``wall_clock`` and keep the
# default, as a real cell does. A test's own ``--set lab.clock=...`` still wins (it comes later).

LOCKSTEP = "lab.clock=lockstep"


@pytest.fixture(autouse=True)
def _lab_on_its_own_clock(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    if request.node.get_closest_marker("wall_clock"):
        return
    import s2r_cli.cli.common as common

    real = common.load_config

    def load_config(config_file: Path | None = None, overrides=(), *args, **kwargs) -> Config:
        return real(config_file, (LOCKSTEP, *overrides), *args, **kwargs)

    monkeypatch.setattr(common, "load_config", load_config)


@pytest.fixture(scope="session")
def expert_set(tmp_path_factory) -> Path:
    """One expert per task (ids 0..3), no images."""
    out = tmp_path_factory.mktemp("experts") / "experts"
    generate_expert_set(out, Config(), ALL_TASKS, 1, seed=0)
    return out


@pytest.fixture(scope="session")
def expert_set_two(tmp_path_factory) -> Path:
    """Two experts per task (ids 0..7), no images: the replay acceptance set."""
    out = tmp_path_factory.mktemp("experts2") / "experts"
    generate_expert_set(out, Config(), ALL_TASKS, 2, seed=0)
    return out
