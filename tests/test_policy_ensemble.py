"""``ensemble:A+B``: the chunk mean (properties of the math), the policy around it, its SPEC, and
a real ensemble of two scripted pushers evaluated through the CLI on ``sim``."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from s2r_cli.cli.app import app
from s2r_cli.errors import InputError, PolicyError
from s2r_cli.geometry.chunks import check_chunk
from s2r_cli.geometry.pose import quat_angle, quat_from_axis_angle
from s2r_cli.policy.base import EpisodeContext
from s2r_cli.policy.ensemble import EnsemblePolicy, mean_chunk
from s2r_cli.policy.spec import REGISTRY, PolicyResources, make_policy, parse_spec

CTX = EpisodeContext("push_left_red", "push the red cube to the left")


def _chunk(rng: np.random.Generator, k: int = 4, angle_rad: float = 0.05) -> np.ndarray:
    out = np.zeros((k, 8))
    out[:, :3] = rng.normal(0.0, 0.01, (k, 3))
    for i in range(k):
        q = quat_from_axis_angle(rng.normal(size=3), rng.uniform(0.0, angle_rad))
        out[i, 3:7] = q if q[3] >= 0 else -q
    out[:, 7] = rng.integers(0, 2, k)
    return out


@pytest.mark.parametrize("seed", range(20))
def test_mean_of_copies_is_the_chunk_and_the_mean_is_a_valid_chunk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a = _chunk(rng)
    np.testing.assert_allclose(mean_chunk([a, a, a]), a, atol=1e-12)
    members = [_chunk(rng) for _ in range(int(rng.integers(2, 6)))]
    mean = mean_chunk(members)
    check_chunk(mean)  # unit rotations, gripper in {0, 1}
    assert np.all(mean[:, 6] >= 0.0)
    np.testing.assert_allclose(mean[:, :3], np.mean([m[:, :3] for m in members], axis=0))
    # the mean rotation lies within the members' spread of the first member
    for i in range(len(mean)):
        spread = max(quat_angle(m[i, 3:7], members[0][i, 3:7]) for m in members)
        assert quat_angle(mean[i, 3:7], members[0][i, 3:7]) <= spread + 1e-9


def test_rotation_mean_ignores_the_quaternion_sign_and_halves_the_angle() -> None:
    a = np.zeros((1, 8))
    a[0, 3:7] = quat_from_axis_angle([0, 0, 1], 0.2)
    b = a.copy()
    b[0, 3:7] = -a[0, 3:7]  # the same rotation
    np.testing.assert_allclose(mean_chunk([a, b])[0, 3:7], a[0, 3:7], atol=1e-12)
    c = np.zeros((1, 8))
    c[0, 6] = 1.0  # identity
    half = quat_from_axis_angle([0, 0, 1], 0.1)
    np.testing.assert_allclose(mean_chunk([a, c])[0, 3:7], half, atol=1e-12)


def test_gripper_is_the_majority_and_a_tie_goes_to_the_first_member() -> None:
    def grip(*g: float) -> np.ndarray:
        out = np.zeros((len(g), 8))
        out[:, 6] = 1.0
        out[:, 7] = g
        return out

    assert mean_chunk([grip(1, 0), grip(0, 0), grip(1, 1)])[:, 7].tolist() == [1.0, 0.0]
    assert mean_chunk([grip(1, 0), grip(0, 1)])[:, 7].tolist() == [1.0, 0.0]
    assert mean_chunk([grip(0, 1), grip(1, 0)])[:, 7].tolist() == [0.0, 1.0]


class _Fixed:
    """A member that returns one fixed chunk and records what it was told."""

    def __init__(self, chunk: np.ndarray, needs: tuple[str, ...] = ()) -> None:
        self.chunk, self.resets, self.closes = chunk, [], 0
        self._meta: dict[str, Any] = {"policy": "fixed", "action_dim": 8, "chunk_size": len(chunk)}
        if needs:
            self._meta["needs"] = list(needs)

    @property
    def metadata(self) -> dict[str, Any]:
        return dict(self._meta)

    def infer(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        return {"actions": self.chunk.copy()}

    def reset(self, context: EpisodeContext | None = None) -> None:
        self.resets.append(context)

    def close(self) -> None:
        self.closes += 1


def test_policy_forwards_reset_and_close_once_and_averages() -> None:
    rng = np.random.default_rng(0)
    a, b = _Fixed(_chunk(rng)), _Fixed(_chunk(rng), needs=("object_poses",))
    ens = EnsemblePolicy([a, b], ["A", "B"])
    meta = ens.metadata
    assert meta["policy"] == "ensemble(A, B)" and meta["chunk_size"] == 4
    assert meta["needs"] == ["object_poses"] and len(meta["members"]) == 2
    ens.reset(CTX)
    assert a.resets == [CTX] and b.resets == [CTX]
    np.testing.assert_allclose(ens.infer({})["actions"], mean_chunk([a.chunk, b.chunk]))
    ens.close()
    ens.close()
    assert a.closes == 1 and b.closes == 1


def test_members_of_other_lengths_or_invalid_chunks_are_named() -> None:
    rng = np.random.default_rng(1)
    short = _Fixed(_chunk(rng, k=3))
    with pytest.raises(PolicyError, match="member B returned 3 actions, A 4"):
        EnsemblePolicy([_Fixed(_chunk(rng)), short], ["A", "B"]).infer({})
    bad = _chunk(rng)
    bad[2, 3:7] = [0.0, 0.0, 0.0, 2.0]
    with pytest.raises(PolicyError, match="ensemble member B rotation delta"):
        EnsemblePolicy([_Fixed(_chunk(rng)), _Fixed(bad)], ["A", "B"]).infer({})
    with pytest.raises(PolicyError, match="at least 2 members"):
        EnsemblePolicy([short], ["A"])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("ensemble:scripted", "expected ensemble:SPEC+SPEC[+...]"),
        ("ensemble:scripted+", "expected ensemble:SPEC+SPEC[+...]"),
        ("ensemble:ensemble:scripted+scripted", "member cannot be an ensemble"),
        ("ensemble:scripted+gpt", "'gpt': unknown policy"),
        ("ensemble:scripted+scripted:noise=-1", "bad option 'noise=-1'"),
    ],
)
def test_bad_ensemble_specs(text: str, message: str) -> None:
    with pytest.raises(InputError, match=message.replace("[", r"\[").replace("+", r"\+")):
        parse_spec(text)


def test_a_member_that_fails_to_build_closes_the_ones_built(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    built: list[_Fixed] = []

    def fixed(spec: object, res: object) -> _Fixed:
        built.append(_Fixed(_chunk(np.random.default_rng(3))))
        return built[-1]

    with monkeypatch.context() as m:
        m.setitem(REGISTRY, "scripted", fixed)
        with pytest.raises(InputError, match="needs an expert set"):  # the real expert builder
            make_policy("ensemble:scripted+expert", PolicyResources())
    assert [p.closes for p in built] == [1]
    ens = make_policy("ensemble:scripted+scripted:noise=0.001,seed=2")
    assert ens.metadata["needs"] == ["object_poses"] and ens.metadata["chunk_size"] == 8
    ens.close()


def test_cli_evaluates_an_ensemble_of_scripted_pushers_on_sim(tmp_path: Path) -> None:
    pytest.importorskip("pybullet")
    out = tmp_path / "eval"
    spec = "ensemble:scripted+scripted:noise=0.001,seed=4"
    args = ["evaluate", "--policy", spec, "--backend", "sim", "--trials", "1"]
    result = CliRunner().invoke(app, [*args, "--tasks", "push_left_red", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "1/1" in result.output
    assert f"evaluate {spec}" in result.output.replace("\n", "")
