"""The one exception hierarchy of s2r.

Every error a user can cause (bad input, bad config, unreachable target, robot not answering)
is an :class:`S2RError`. The CLI maps it to one red line and exit code 1 in one place
(``s2r_cli.cli.app``); anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping


class S2RError(Exception):
    """Root of every error s2r reports to the user as one line.

    The message may name request fields as ``{field}`` placeholders (``"{out} runs/x: folder
    is not empty; pass {resume} to continue it"``): ``str()`` gives the field names, which is
    what a library caller set; the CLI renders them as the flags it built the request from
    (:meth:`render`), so one engine message serves both. Nothing else in a message may be a
    bare ``{identifier}``."""

    FIELD = re.compile(r"\{([a-z_][a-z0-9_]*)\}")

    def __init__(self, template: str = "") -> None:
        self.template = template
        super().__init__(self.render({}))

    @property
    def fields(self) -> tuple[str, ...]:
        """The request fields the message names, in order."""
        return tuple(dict.fromkeys(self.FIELD.findall(self.template)))

    def render(self, names: Mapping[str, str]) -> str:
        """The message with each field named by ``names`` (a field not in it: by itself)."""
        return self.FIELD.sub(lambda m: names.get(m.group(1), m.group(1)), self.template)


class ConfigError(S2RError):
    """A configuration file, key or value is wrong."""


class InputError(S2RError):
    """A command-line argument or an input folder is wrong."""


class RequestError(InputError):
    """A field of an engine request is wrong (the message names it: ``{field}``)."""


class EpisodeFileError(S2RError):
    """An expert episode file, manifest or expert set is missing, corrupt or inconsistent."""


class BagError(S2RError):
    """A rosbag2 recording is missing, corrupt, or lacks a topic."""


class SessionError(S2RError):
    """A replay/evaluation session folder is missing, corrupt or belongs to another session."""


class PoseError(S2RError):
    """A pose or quaternion is not finite or not normalisable."""


class MetricsError(S2RError):
    """A metric (``s2r_cli.metrics``) was given an invalid curve, value list or parameter."""


class SafetyError(S2RError):
    """A target violates the safety envelope; nothing was moved."""


class UnreachableError(SafetyError):
    """Inverse kinematics found no solution within joint limits."""


class BackendError(S2RError):
    """A robot backend failed: connection refused, camera missing, motion aborted."""


class PolicyError(S2RError):
    """A policy could not be loaded, did not answer, or returned an invalid chunk."""


class PolicyConnectionError(PolicyError):
    """A policy server could not be reached, dropped the connection or timed out.

    The transport failed, not the policy: ``s2r evaluate`` marks the trial aborted and stops
    the run (to be resumed once the server is back) instead of recording a failed trial.
    """


class ExportError(S2RError):
    """A dataset export failed."""


class PerceptionError(S2RError):
    """A camera frame, a table-plane model or its calibration points are unusable."""


class ClusterError(S2RError):
    """A Ray cluster could not be reached, lost the work, or the ``ray`` extra is missing."""


def choices(options: Iterable[object]) -> str:
    """Format valid options for an error message: ``'a', 'b' or 'c'``."""
    items = [repr(str(o)) for o in options]
    if not items:
        return "(none)"
    if len(items) == 1:
        return items[0]
    return ", ".join(items[:-1]) + " or " + items[-1]
