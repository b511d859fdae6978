"""A run's configuration from its sources: defaults in code, ``configs/*.yaml``,
``--config FILE``, ``--set key=value``.

Precedence, lowest first: the defaults of the models (:mod:`s2r_cli.config.sections`); the YAML
files of the repository's ``configs/`` folder (one file per section, e.g.
``configs/executor.yaml``, when run from a checkout); a ``--config FILE`` holding any sections;
``--set dotted.key=value`` overrides. An unknown key is rejected with the valid ones listed, and
every validation problem is reported at once, in one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from s2r_cli.config.sections import SECTIONS, Config, LabPhysicsConfig
from s2r_cli.errors import ConfigError, choices

#: The repository's configuration folder (present in a source checkout / editable install).
REPO_CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections, got {type(data).__name__}")
    return data


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_override(item: str) -> tuple[list[str], Any]:
    if "=" not in item:
        raise ConfigError(
            f"--set {item!r}: expected dotted.key=value, e.g. executor.max_step_m=0.005"
        )
    key, raw = item.split("=", 1)
    parts = key.strip().split(".")
    if len(parts) < 2 or not all(parts):
        raise ConfigError(
            f"--set {item!r}: expected section.key=value with section one of {choices(SECTIONS)}"
        )
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return parts, value


def _check_keys(data: dict[str, Any], model: type[BaseModel], where: str, prefix: str = "") -> None:
    """Reject unknown keys with the valid ones listed (before pydantic, for a better message)."""
    for key, value in data.items():
        fields = model.model_fields
        if key not in fields:
            raise ConfigError(
                f"{where}: unknown key {prefix + key!r}; valid keys: {choices(fields)}"
            )
        ann = fields[key].annotation
        if isinstance(value, dict) and isinstance(ann, type) and issubclass(ann, BaseModel):
            _check_keys(value, ann, where, f"{prefix}{key}.")


def load_config(
    config_file: Path | None = None,
    overrides: list[str] | tuple[str, ...] = (),
    config_dir: Path | None = REPO_CONFIG_DIR,
    base: Config | None = None,
) -> Config:
    """Build the validated :class:`Config` (see the module docstring for the precedence).
    ``base``: start from this config (e.g. the one an expert set was made with) instead of
    ``config_dir``'s files; ``config_file`` and ``overrides`` apply on top of it."""
    data: dict[str, Any] = {} if base is None else base.model_dump(mode="json")
    if base is None and config_dir is not None and config_dir.is_dir():
        for section in SECTIONS:
            path = config_dir / f"{section}.yaml"
            if path.exists():
                data = _merge(data, {section: _read_yaml(path)})
                _check_keys(data, Config, str(path))
    if config_file is not None:
        file_data = _read_yaml(Path(config_file))
        _check_keys(file_data, Config, str(config_file))
        data = _merge(data, file_data)
    for item in overrides:
        parts, value = _parse_override(item)
        nested: dict[str, Any] = {parts[-1]: value}
        for part in reversed(parts[:-1]):
            nested = {part: nested}
        _check_keys(nested, Config, f"--set {item}")
        data = _merge(data, nested)
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(describe(exc)) from None


#: ``scene`` keys of s2r before 0.2 that both worlds shared -> (``sim.physics`` key, ``lab.physics``
#: key, index in the lab's friction triple or None)
_SHARED_PHYSICS_KEYS = {
    "cube_friction": ("cube_lateral_friction", "cube_friction", 0),
    "table_friction": ("table_lateral_friction", "table_friction", 0),
    "cube_mass_kg": ("cube_mass_kg", "cube_mass_kg", None),
}


def _split_shared_physics(data: dict[str, Any]) -> dict[str, Any]:
    """A config saved before ``sim.physics`` / ``lab.physics`` existed kept the cubes' friction
    and mass in ``scene``, used by both worlds: give each world its copy (same physics)."""
    scene = data.get("scene")
    if not isinstance(scene, dict) or not set(scene) & set(_SHARED_PHYSICS_KEYS):
        return data
    data = {**data, "scene": dict(scene)}
    sim = dict(data.get("sim") or {})
    lab = dict(data.get("lab") or {})
    sim_phys, lab_phys = dict(sim.get("physics") or {}), dict(lab.get("physics") or {})
    defaults = LabPhysicsConfig()
    for old, (sim_key, lab_key, index) in _SHARED_PHYSICS_KEYS.items():
        if old not in data["scene"]:
            continue
        value = data["scene"].pop(old)
        sim_phys[sim_key] = value
        if index is None:
            lab_phys[lab_key] = value
        else:
            triple = list(lab_phys.get(lab_key, getattr(defaults, lab_key)))
            triple[index] = value
            lab_phys[lab_key] = triple
    data["sim"] = {**sim, "physics": sim_phys}
    data["lab"] = {**lab, "physics": lab_phys}
    return data


def config_from_dict(data: dict[str, Any], where: str) -> Config:
    """Rebuild a saved config (manifest, session); errors name ``where``."""
    try:
        data = _split_shared_physics(data)
        _check_keys(data, Config, where)
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{where}: {describe(exc, with_input=False)}") from None


def describe(exc: ValidationError, with_input: bool = True) -> str:
    """Every error of ``exc`` in one line: a value's own error names its key (and the value);
    the models' combination checks name their keys themselves."""
    parts = []
    for err in exc.errors():
        if err["type"] == "value_error" and "error" in err.get("ctx", {}):
            parts.append(str(err["ctx"]["error"]))
            continue
        text = f"{'.'.join(str(p) for p in err['loc'])}: {err['msg']}"
        if with_input:
            text += f" (got {err.get('input')!r})"
        parts.append(text)
    return "config: " + "; ".join(" ".join(p.split()) for p in parts)
