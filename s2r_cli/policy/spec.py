"""Policy SPEC strings (``--policy SPEC``) and the explicit registry that builds them.

Valid forms:

* ``expert`` — the chunks of the matching expert episode (needs the expert set);
* ``scripted`` — the closed-loop pusher reading object poses (sim / lab);
  ``scripted:noise=0.01[,seed=N]`` adds seeded Gaussian noise to each action's translation
  (standard deviation in metres per action and axis): a graded policy family;
* ``lerobot:DIR`` — a LeRobot pretrained policy folder;
* ``ws://HOST:PORT`` (or ``wss://``) — a policy server;
* ``ensemble:A+B[+...]`` — two or more of the forms above (not an ensemble), each asked every
  observation, their chunks averaged (:mod:`s2r_cli.policy.ensemble`); ``+`` separates members,
  so a member's folder may not contain one.

The registry is a plain dict from a form's name to a builder; importing this module builds
nothing and imports neither torch nor lerobot.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from s2r_cli.config import Config
from s2r_cli.errors import InputError, RequestError, choices
from s2r_cli.policy.base import Policy


@dataclass(frozen=True)
class PolicySpec:
    """A parsed SPEC: ``kind`` (a registry key) and its ``arg`` (folder, URI, or empty)."""

    kind: str
    arg: str = ""

    def __str__(self) -> str:
        if self.kind in ("lerobot", "scripted", "ensemble") and self.arg:
            return f"{self.kind}:{self.arg}"
        return self.arg if self.kind == "ws" else self.kind


@dataclass(frozen=True)
class PolicyResources:
    """What some policies need besides their SPEC.

    ``expert_set``: the expert-set folder (``expert``); ``config``: the run's configuration
    (``scripted`` plans with its expert, task and scene sections; ``None``: defaults);
    ``device``: torch device for a LeRobot policy (``None``: the checkpoint's, or what is
    available); ``open_timeout_s`` / ``infer_timeout_s`` / ``api_key`` for a server (``api_key``
    ``None``: the ``S2R_API_KEY`` environment variable, if set).
    """

    expert_set: Path | None = None
    config: Config | None = None
    device: str | None = None
    open_timeout_s: float = 5.0
    infer_timeout_s: float = 120.0
    api_key: str | None = field(default=None, repr=False)  # never printed


VALID_FORMS = (
    "expert",
    "scripted[:noise=M,seed=N]",
    "lerobot:DIR",
    "ws://HOST:PORT",
    "ensemble:SPEC+SPEC[+...]",
)
ENSEMBLE_SEPARATOR = "+"


def scripted_options(spec: str, arg: str) -> tuple[float, int]:
    """``(noise_m, seed)`` of ``scripted:noise=M[,seed=N]``; :class:`InputError` in one line."""
    noise, seed = 0.0, 0
    expected = "expected scripted:noise=M[,seed=N] (M metres per action, >= 0; N an integer)"
    for item in arg.split(","):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            if key.strip() == "noise":
                noise = float(value)
                if not (noise >= 0.0 and noise < 1.0):
                    raise ValueError
            elif key.strip() == "seed":
                seed = int(value)
            else:
                raise ValueError
        except ValueError:
            raise RequestError(f"{{policy}} {spec!r}: bad option {item!r}; {expected}") from None
    return noise, seed


def _scripted_arg(noise: float, seed: int) -> str:
    return f"noise={noise:g}" + (f",seed={seed}" if seed else "")


def parse_spec(spec: str) -> PolicySpec:
    """Parse a SPEC string; raises :class:`InputError` listing the valid forms."""
    text = spec.strip()
    if text in ("expert", "scripted"):
        return PolicySpec(text)
    if text.startswith("scripted:"):
        noise, seed = scripted_options(spec, text[len("scripted:") :])
        return PolicySpec("scripted", _scripted_arg(noise, seed))
    if text.startswith("lerobot:"):
        folder = text[len("lerobot:") :]
        if not folder:
            raise RequestError(f"{{policy}} {spec!r}: lerobot:DIR needs a checkpoint folder")
        return PolicySpec("lerobot", folder)
    if text.startswith("ensemble:"):
        members = ensemble_members(spec, text[len("ensemble:") :])
        return PolicySpec("ensemble", ENSEMBLE_SEPARATOR.join(str(m) for m in members))
    if text.startswith(("ws://", "wss://")):
        rest = text.split("://", 1)[1]
        if not rest or rest.startswith(("/", ":")):
            raise RequestError(f"{{policy}} {spec!r}: expected ws://HOST:PORT")
        return PolicySpec("ws", text)
    raise RequestError(
        f"{{policy}} {spec!r}: unknown policy; valid forms are {choices(VALID_FORMS)}"
    )


def ensemble_members(spec: str, arg: str) -> tuple[PolicySpec, ...]:
    """The parsed members of ``ensemble:A+B[+...]``: two or more, none an ensemble itself."""
    parts = [part.strip() for part in arg.split(ENSEMBLE_SEPARATOR)]
    if len(parts) < 2 or not all(parts):
        raise RequestError(
            f"{{policy}} {spec!r}: expected ensemble:SPEC+SPEC[+...] (two or more policies "
            "separated by '+')"
        )
    if any(part.startswith("ensemble:") for part in parts):
        raise RequestError(f"{{policy}} {spec!r}: an ensemble member cannot be an ensemble")
    return tuple(parse_spec(part) for part in parts)


def _build_expert(spec: PolicySpec, res: PolicyResources) -> Policy:
    from s2r_cli.policy.expert_policy import ExpertPolicy

    if res.expert_set is None:
        raise RequestError(
            "{policy} expert needs an expert set ({experts}: the folder written by "
            "s2r generate-experts)"
        )
    return ExpertPolicy.from_expert_set(res.expert_set)


def _build_scripted(spec: PolicySpec, res: PolicyResources) -> Policy:
    from s2r_cli.policy.scripted_policy import ScriptedPolicy, expert_planner

    config = res.config if res.config is not None else Config()
    noise, seed = scripted_options(str(spec), spec.arg) if spec.arg else (0.0, 0)
    return ScriptedPolicy(
        expert_planner(config), chunk_size=config.expert.k_actions, noise_m=noise, seed=seed
    )


def _build_lerobot(spec: PolicySpec, res: PolicyResources) -> Policy:
    from s2r_cli.policy.lerobot_policy import load_lerobot_policy

    config = res.config if res.config is not None else Config()
    names = tuple(c.name for c in config.scene.cubes)
    return load_lerobot_policy(
        spec.arg,
        device=res.device,
        object_names=names,
        actions_per_request=config.expert.k_actions,
    )


def _build_ws(spec: PolicySpec, res: PolicyResources) -> Policy:
    from s2r_cli.policy.client import WebsocketPolicy

    return WebsocketPolicy(
        spec.arg,
        open_timeout_s=res.open_timeout_s,
        infer_timeout_s=res.infer_timeout_s,
        api_key=res.api_key,
    )


def _build_ensemble(spec: PolicySpec, res: PolicyResources) -> Policy:
    from s2r_cli.policy.ensemble import EnsemblePolicy

    built: list[Policy] = []
    members = ensemble_members(str(spec), spec.arg)
    try:
        for member in members:
            built.append(make_policy(member, res))
        return EnsemblePolicy(built, [str(m) for m in members])
    except BaseException:
        for policy in built:
            policy.close()
        raise


Builder = Callable[[PolicySpec, PolicyResources], Policy]

#: SPEC kind -> builder. Add a policy kind here (and to :func:`parse_spec`).
REGISTRY: dict[str, Builder] = {
    "expert": _build_expert,
    "scripted": _build_scripted,
    "lerobot": _build_lerobot,
    "ws": _build_ws,
    "ensemble": _build_ensemble,
}


def make_policy(spec: str | PolicySpec, resources: PolicyResources | None = None) -> Policy:
    """Build the policy a SPEC names. Raises :class:`~s2r_cli.errors.S2RError` subclasses only."""
    parsed = parse_spec(spec) if isinstance(spec, str) else spec
    builder = REGISTRY.get(parsed.kind)
    if builder is None:
        raise InputError(
            f"policy kind {parsed.kind!r} is not registered; valid forms are {choices(VALID_FORMS)}"
        )
    return builder(parsed, resources or PolicyResources())
