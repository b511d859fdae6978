"""Shared fixtures: small real expert sets, generated once per test session."""

from __future__ import annotations

import os
import signal
from collections.abc import Generator
from pathlib import Path

import pytest

from s2r_cli.config import Config
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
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


# --- scheduling ------------------------------------------------------------------------------
# libfranka raises the threads it touches to SCHED_FIFO 99; a test thread left there makes every
# process the later tests start a real-time task (a `while True: pass` load process then starved
# the whole machine: docs/ARCHITECTURE.md, "Helper processes and the scheduler").


@pytest.fixture(autouse=True)
def _test_thread_stays_ordinary() -> Generator[None, None, None]:
    yield
    policy = os.sched_getscheduler(0)
    if policy != os.SCHED_OTHER:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # for the tests after it
        pytest.fail(f"the test left its thread on scheduling policy {policy} (SCHED_FIFO is 1)")


# --- the lab's clock ---------------------------------------------------------------------------
# Every test that is not about real time runs the lab on its own clock (lab.clock=lockstep):
# repeatable, and untouched by whatever else loads the machine. The tests of real time itself
# (reflexes, aborts, retries, the tick under load) are marked ``wall_clock`` and keep the
# default, as a real cell does. A test's own ``--set lab.clock=...`` still wins (it comes later).

LOCKSTEP = "lab.clock=lockstep"


#: the commands that drive the lab (the others' configs, an expert set's manifest for one, stay
#: exactly the defaults)
LAB_COMMANDS = ("replay", "calibrate", "evaluate")


@pytest.fixture(autouse=True)
def _lab_on_its_own_clock(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    if request.node.get_closest_marker("wall_clock"):
        return
    import importlib

    for name in LAB_COMMANDS:
        module = importlib.import_module(f"s2r_cli.cli.commands.{name}")
        real = module.build_config

        def build_config(config: Path | None, overrides=None, real=real) -> Config:
            return real(config, [LOCKSTEP, *(overrides or ())])

        monkeypatch.setattr(module, "build_config", build_config)


@pytest.fixture(scope="session")
def expert_set(tmp_path_factory) -> Path:
    """One expert per task (ids 0..3), no images."""
    out = tmp_path_factory.mktemp("experts") / "experts"
    generate_expert_set(GenerateRequest(out, Config(), ALL_TASKS, 1, seed=0))
    return out


@pytest.fixture(scope="session")
def expert_set_two(tmp_path_factory) -> Path:
    """Two experts per task (ids 0..7), no images: the replay acceptance set."""
    out = tmp_path_factory.mktemp("experts2") / "experts"
    generate_expert_set(GenerateRequest(out, Config(), ALL_TASKS, 2, seed=0))
    return out
