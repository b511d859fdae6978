"""``s2r identify``'s engine: the parameter space, the split, the comparison, and the method
itself on a world whose true physics is known (a ``sim`` replay under other ``sim.physics``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from s2r_cli.config import Config, SimPhysicsConfig, config_from_dict
from s2r_cli.errors import ConfigError, InputError
from s2r_cli.experts.generate import GenerateRequest, generate_expert_set
from s2r_cli.identify.engine import IdentifyRequest, identify
from s2r_cli.identify.episodes import MeasuredEpisode, load_measured
from s2r_cli.identify.held_out import compare
from s2r_cli.identify.objective import episode_error
from s2r_cli.identify.params import DEFAULT_KEYS, PARAMETERS, parse_space
from s2r_cli.identify.replay import PhysicsReplayer
from s2r_cli.identify.split import split_episodes
from s2r_cli.progress import Progress
from s2r_cli.rollout import ReplayRequest, replay_session
from s2r_cli.tasks import ALL_TASKS

#: the "real" world of these tests: PyBullet with other friction than the experts' simulator
TRUE = {"table_lateral_friction": 2.0, "cube_lateral_friction": 0.3}


# -- the parameter space --------------------------------------------------------------------------


def test_the_default_space_and_explicit_bounds():
    assert parse_space([]).keys == DEFAULT_KEYS
    space = parse_space(["cube_mass_kg=0.05:0.5", "cube_restitution"])
    assert space.keys == ("cube_mass_kg", "cube_restitution")
    assert space.parameters[0].low == 0.05 and space.parameters[0].high == 0.5


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("cube_colour", "unknown parameter; valid: 'cube_lateral_friction'"),
        ("cube_mass_kg=0:1", "outside the physical bounds of cube_mass_kg [0.001, 10] kg"),
        ("cube_restitution=0:2", "outside the physical bounds of cube_restitution [0, 1]"),
        ("cube_mass_kg=1:0.5", "expected finite bounds with LOW < HIGH"),
        ("cube_mass_kg=heavy", "expected KEY=LOW:HIGH, e.g. cube_mass_kg=0.02:1.0"),
    ],
)
def test_bad_parameters_are_one_line_errors(spec, message):
    with pytest.raises(InputError, match=None) as err:
        parse_space([spec])
    assert message in str(err.value) and "\n" not in str(err.value)


@given(st.sampled_from(sorted(PARAMETERS)), st.floats(0.0, 1.0))
def test_unit_cube_round_trip(key, u):
    p = PARAMETERS[key]
    v = p.value(u)
    assert p.low - 1e-12 <= v <= p.high * (1 + 1e-12)
    assert math.isclose(p.unit_of(v), u, abs_tol=1e-9)


def test_a_soft_contact_needs_both_keys():
    with pytest.raises(ValueError, match="contact_damping: expected both set"):
        SimPhysicsConfig(contact_stiffness_n_m=1e4)
    space = parse_space(["contact_stiffness_n_m"])
    phys = space.physics(SimPhysicsConfig(), {"contact_stiffness_n_m": 5e4})
    assert phys.contact_stiffness_n_m == 5e4 and phys.contact_damping is not None


def test_a_config_saved_before_the_split_keeps_its_physics_in_both_worlds():
    old = Config().model_dump(mode="json")
    old["scene"].update(cube_friction=0.7, table_friction=0.4, cube_mass_kg=0.2)
    cfg = config_from_dict(old, "manifest.json: config")
    assert cfg.sim.physics.cube_lateral_friction == 0.7
    assert cfg.sim.physics.table_lateral_friction == 0.4
    assert cfg.lab.physics.cube_friction == (0.7, 0.005, 0.0001)
    assert cfg.lab.physics.cube_mass_kg == 0.2 == cfg.sim.physics.cube_mass_kg


def test_lab_physics_is_checked():
    with pytest.raises(ConfigError, match=r"lab.physics.cube_friction=\(-0.5"):
        from s2r_cli.config import load_config

        load_config(overrides=["lab.physics.cube_friction=[-0.5, 0.005, 0.0001]"])


# -- split and comparison -------------------------------------------------------------------------


def _fake_episode(eid: int, task: str) -> MeasuredEpisode:
    t = np.array([0.0, 1.0])
    return MeasuredEpisode(
        episode_id=eid, task=task, object_names=("red", "blue"), pushed=0,
        joint_t_s=t, q_rad=np.zeros((2, 7)), gripper_t_s=t, gripper_width_m=np.zeros(2),
        object_t_s=t, object_poses=np.zeros((2, 2, 7)),
    )  # fmt: skip


def test_split_is_seeded_and_per_task():
    eps = [_fake_episode(i, ALL_TASKS[i // 4].name) for i in range(16)]
    fit, held = split_episodes(eps, 0.5, seed=3)
    assert len(fit) == len(held) == 8
    assert {e.episode_id for e in fit} | {e.episode_id for e in held} == set(range(16))
    for task in ALL_TASKS:
        assert sum(e.task == task.name for e in held) == 2
    assert split_episodes(eps, 0.5, seed=3) == (fit, held)
    assert split_episodes(eps, 0.5, seed=4) != (fit, held)
    with pytest.raises(InputError, match=r"held_out_fraction 1.0: expected a fraction in \[0, 1\)"):
        split_episodes(eps, 1.0, 0)


def test_compare_is_a_paired_ratio_of_means():
    c = compare([0.02, 0.04, 0.06], [0.01, 0.02, 0.03], seed=0)
    assert c is not None and c.ratio == pytest.approx(0.5)
    assert c.ratio_ci == pytest.approx((0.5, 0.5))  # every resample halves
    assert c.before_ci_m[0] <= c.before_m <= c.before_ci_m[1]
    assert (c.before_median_m, c.after_median_m) == (0.04, 0.02)
    assert compare([], [], 0) is None


# -- the method on a world with known physics -----------------------------------------------------


@pytest.fixture(scope="module")
def known_world(tmp_path_factory) -> tuple[Path, Path]:
    """Experts in default PyBullet; their replay in PyBullet with the TRUE friction."""
    root = tmp_path_factory.mktemp("identify")
    experts = root / "experts"
    generate_expert_set(GenerateRequest(experts, Config(), ALL_TASKS[:2], 2, seed=0))
    real = Config.model_validate({"sim": {"physics": TRUE}, "camera": {"width": 64, "height": 64}})
    replay_session(ReplayRequest(experts, root / "real", "sim", real, guide=False))
    return experts, root / "real"


def test_the_physics_replay_reproduces_the_world_it_was_measured_in(known_world):
    experts, real = known_world
    measured = load_measured(experts, real)
    replayer = PhysicsReplayer(Config())
    true_err = [
        episode_error(ep, replayer.simulate(ep, SimPhysicsConfig(**TRUE))).final_m
        for ep in measured.episodes
    ]
    start_err = [
        episode_error(ep, replayer.simulate(ep, SimPhysicsConfig())).final_m
        for ep in measured.episodes
    ]
    replayer.close()
    # measured joints at ~120 Hz drive the arm: the true physics puts the cubes within mm
    assert max(true_err) < 0.004
    assert np.mean(true_err) < 0.5 * np.mean(start_err)


def test_identification_shrinks_the_held_out_error_and_resumes(known_world, tmp_path):
    experts, real = known_world
    space = parse_space(["table_lateral_friction", "cube_lateral_friction"])
    req = IdentifyRequest(experts, real, tmp_path / "fit", space, generations=3, population=6)
    result = identify(req)
    final = json.loads((tmp_path / "fit" / "identify.json").read_text())["held_out"]["final_m"]
    assert final["ratio"] < 0.8 and final["n"] == 2
    for name in ("identified.yaml", "report.md", "figures/objective.png", "figures/cube_paths.png"):
        assert (tmp_path / "fit" / name).is_file(), name

    # Ctrl-C in the middle of the second generation, then --resume: the same study
    cut = IdentifyRequest(experts, real, tmp_path / "cut", space, generations=3, population=6)

    def interrupt(p: Progress) -> None:
        if p.stage == "trials" and p.done == 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        identify(cut, interrupt)
    assert not (tmp_path / "cut" / "identify.json").exists()
    lines = (tmp_path / "cut" / "study" / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 8
    resumed = identify(IdentifyRequest(**{**cut.__dict__, "resume": True}))
    assert resumed.best.number == result.best.number
    assert resumed.best.values == result.best.values
    assert len(resumed.trials) == len(result.trials) == 18

    with pytest.raises(InputError, match="started with other generations"):
        identify(IdentifyRequest(**{**cut.__dict__, "resume": True, "generations": 4}))


def test_sensitivity_measures_the_spread_and_leaves_chaotic_episodes_out(known_world, tmp_path):
    from s2r_cli.identify.sensitivity import placement_spread_m, shifted

    experts, real = known_world
    ep = load_measured(experts, real).episodes[0]
    moved = shifted(ep, 0.001, -0.002)
    assert moved.object_poses[0, ep.pushed, :2] == pytest.approx(
        ep.object_poses[0, ep.pushed, :2] + [0.001, -0.002]
    )
    assert np.array_equal(moved.object_poses[1:], ep.object_poses[1:])
    replayer = PhysicsReplayer(Config())
    spread = placement_spread_m(replayer, ep, SimPhysicsConfig())
    replayer.close()
    assert 0.0 < spread < 0.05
    space = parse_space(["cube_mass_kg"])
    with pytest.raises(InputError, match="every fit episode's outcome moves more than that"):
        identify(
            IdentifyRequest(
                experts, real, tmp_path / "f", space, generations=1, chaotic_above_m=1e-9
            )
        )
