"""experiments/policy_transfer.py plans the documented run (its --dry-run prints every command).

The full run trains policies for tens of minutes (docs/results.md); here its plan is checked:
the stage order, the noisy-rollout data of the state policy, and that every s2r command it
would run is accepted by s2r's own parser.
"""

from __future__ import annotations

import json
import shlex
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from lerobot_train import train_tiny_act
from scripts import load_script
from typer.testing import CliRunner

from s2r_cli.cli.app import app

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "policy_transfer.py"


def planned(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """The runner's ``--dry-run`` with ``args``, finished (its exit code unchecked)."""
    return subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out), "--dry-run", *args],
        capture_output=True,
        text=True,
    )


def dry_run(out: Path, *args: str) -> list[tuple[str, list[str]]]:
    done = planned(out, *args)
    assert done.returncode == 0, done.stderr
    plan = []
    for line in done.stdout.splitlines():
        if line.startswith("[run ] "):
            name, _, cmd = line.removeprefix("[run ] ").partition(": ")
            plan.append((name, shlex.split(cmd)))
    return plan


def test_the_state_row_trains_on_experts_plus_noisy_rollouts(tmp_path):
    plan = dry_run(tmp_path / "run", "--rows", "state_sim", "--worlds", "sim")
    names = [n for n, _ in plan]
    assert names.index("rollouts_state_0.002") < names.index("export_sim_state")
    assert names.index("export_sim_state") < names.index("train_state_sim")
    assert names.index("train_state_sim") < names.index("eval_act_state_sim_sim")
    exports = [cmd for n, cmd in plan if n == "export_sim_state"]
    sources = [cmd[cmd.index("--source") + 1] for cmd in exports]
    assert [Path(s).name for s in sources] == ["experts_state", "noise_0.002", "noise_0.004"]
    assert all("--resume" in cmd for cmd in exports[1:])  # appended to one dataset
    train = next(cmd for n, cmd in plan if n == "train_state_sim")
    mapping = next(a for a in train if a.startswith("--policy.normalization_mapping="))
    assert json.loads(mapping.partition("=")[2])["ENV"] == "MIN_MAX"
    assert "--policy.use_vae=false" in train and "--steps=10000" in train
    clipped = next(cmd for n, cmd in plan if n == "eval_act_state_sim_clip_sim")
    assert "safety.clip_policy_targets=true" in clipped  # the same checkpoint, clipped targets
    assert not (tmp_path / "run" / "stages" / "train_state_sim.json").exists()  # nothing ran


def test_every_s2r_command_of_the_plan_parses(tmp_path):
    plan = dry_run(
        tmp_path / "run", "--rows", "state_sim,vision_lab,vision_sim,vision_cotrain",
        "--crop", "workspace", "--randomize", "physics,visual", "--vision-rollouts-per-task", "2",
    )  # fmt: skip
    runner = CliRunner()
    seen = set()
    for name, cmd in plan:
        if "s2r_cli" not in cmd:
            continue
        argv = cmd[cmd.index("s2r_cli") + 1 :]
        seen.add(argv[0])
        # --help after the options: typer parses (and rejects unknown options) before it helps
        result = runner.invoke(app, [*argv, "--help"])
        assert result.exit_code == 0, (name, result.output)
    assert seen == {"generate-experts", "evaluate", "replay", "export-lerobot"}
    evals = [cmd for name, cmd in plan if name.startswith("eval_")]
    assert any("expert" in cmd for cmd in evals)
    assert all("--stop-on-success" in cmd for cmd in evals)  # one stop rule, the expert's too


def test_the_vision_rows_take_the_crop_randomization_and_recovery_rollouts(tmp_path):
    plan = dry_run(
        tmp_path / "run", "--rows", "vision_sim,vision_cotrain", "--worlds", "sim,lab",
        "--crop", "workspace", "--randomize", "physics,visual", "--vision-rollouts-per-task", "5",
        "--camera-size", "256x256", "--image-size", "48x192", "--colour-swap",
    )  # fmt: skip
    names = [n for n, _ in plan]
    experts = next(cmd for n, cmd in plan if n == "experts_train")
    assert experts[experts.index("--randomize") + 1] == "physics,visual"
    assert "camera.height=256" in experts and "camera.width=256" in experts  # recorded full
    rollouts = [cmd for n, cmd in plan if n.startswith("rollouts_vision_")]
    assert len(rollouts) == 2 and all("--trials" in c and "5" in c for c in rollouts)
    assert names.index("rollouts_vision_0.004") < names.index("export_sim_vision")
    for stage in ("export_sim_vision", "export_cotrain_vision"):
        exports = [cmd for n, cmd in plan if n == stage]
        assert all(cmd[cmd.index("--crop") + 1] == "workspace" for cmd in exports)
        assert all(cmd[cmd.index("--image-size") + 1] == "48x192" for cmd in exports)
        assert all("--colour-swap" in cmd for cmd in exports)
        sources = [Path(cmd[cmd.index("--source") + 1]).name for cmd in exports]
        assert sources[:3] == ["experts_train", "noise_0.002", "noise_0.004"]
    assert not any(n.startswith("rollouts_state") for n in names)  # no state row asked for


def test_the_target_colour_reaches_every_vision_export_and_a_dry_run_writes_nothing(tmp_path):
    out = tmp_path / "run"
    plan = dry_run(out, "--rows", "vision_lab,vision_cotrain", "--worlds", "lab",
                   "--crop", "workspace", "--target-colour", "red")  # fmt: skip
    exports = [cmd for n, cmd in plan if n.startswith("export_") and n.endswith("_vision")]
    assert {n for n, _ in plan if n.startswith("export_")} >= {
        "export_lab_vision",
        "export_cotrain_vision",
    }
    assert exports and all(cmd[cmd.index("--target-colour") + 1] == "red" for cmd in exports)
    assert not (out / "args.json").exists()
    wrong = planned(out, "--rows", "vision_lab", "--target-colour", "green")
    assert wrong.returncode == 2 and "invalid choice: 'green'" in wrong.stderr


def test_the_ranking_family_counts_a_checkpoint_once(tmp_path):
    module = _load_runner()
    order = ["act_state_sim", "act_state_sim_clip", "expert", "scripted_0.003"]
    pairs = module.ranking_pairs(tmp_path, order)
    names = [p.partition("=")[0] for p in pairs[1::2]]
    assert pairs[0::2] == ["--pair"] * 3 and names == ["act_state_sim", "expert", "scripted_0.003"]
    assert (
        pairs[1]
        == f"act_state_sim={tmp_path}/eval/act_state_sim_sim:{tmp_path}/eval/act_state_sim_lab"
    )


def test_no_vision_rollouts_without_a_dataset_to_put_them_in(tmp_path):
    plan = dry_run(
        tmp_path / "run",
        "--rows",
        "vision_lab",
        "--worlds",
        "lab",
        "--vision-rollouts-per-task",
        "5",
    )
    assert not any(n.startswith("rollouts_vision") for n, _ in plan)  # vision_lab takes lab data


def test_extra_sim_experts_are_scenes_of_their_own_last_in_the_sim_datasets(tmp_path):
    args = ("--rows", "vision_sim,vision_cotrain,vision_lab", "--worlds", "sim,lab",
            "--randomize", "physics,visual", "--seed", "3")  # fmt: skip
    plan = dry_run(tmp_path / "run", *args, "--extra-sim-experts-per-task", "7")
    extra = next(cmd for n, cmd in plan if n == "experts_extra")
    assert extra[extra.index("-n") + 1] == "7" and "--images" in extra
    assert extra[extra.index("--seed") + 1] == "5003"  # not the replayed experts' scenes
    assert extra[extra.index("--randomize") + 1] == "physics,visual"
    extra_out = extra[extra.index("--out") + 1]
    for stage in ("export_sim_vision", "export_cotrain_vision"):
        sources = [c[c.index("--source") + 1] for n, c in plan if n == stage]
        assert sources[-1] == extra_out and sources.count(extra_out) == 1
    lab = [c[c.index("--source") + 1] for n, c in plan if n == "export_lab_vision"]
    assert extra_out not in lab  # the lab row takes lab replays only
    assert not any(c[c.index("--experts") + 1] == extra_out for n, c in plan if n == "replay_lab")
    assert "experts_extra" not in [n for n, _ in dry_run(tmp_path / "plain", *args)]


def test_replayed_extra_experts_are_lab_scenes_last_in_the_lab_datasets(tmp_path):
    args = ("--rows", "vision_cotrain,vision_lab", "--worlds", "lab", "--lab-sessions", "2",
            "--extra-sim-experts-per-task", "7")  # fmt: skip
    plan = dry_run(tmp_path / "run", *args, "--replay-extra-experts")
    extra = next(cmd for n, cmd in plan if n == "experts_extra")
    extra_out = extra[extra.index("--out") + 1]
    replays = [cmd for n, cmd in plan if n == "replay_lab_extra"]
    assert [c[c.index("--experts") + 1] for c in replays] == [extra_out, extra_out]
    assert [c[c.index("--episodes") + 1] for c in replays] == ["0-13", "14-27"]  # 4 tasks x 7
    sessions = [c[c.index("--out") + 1] for c in replays]
    assert [Path(s).name for s in sessions] == ["replay_lab_extra_0", "replay_lab_extra_1"]
    lab = [c[c.index("--source") + 1] for n, c in plan if n == "export_lab_vision"]
    assert [Path(s).name for s in lab[:2]] == ["replay_lab_0", "replay_lab_1"]
    assert lab[2:] == sessions  # the extra lab scenes, last
    cotrain = [c[c.index("--source") + 1] for n, c in plan if n == "export_cotrain_vision"]
    assert cotrain[-3:] == [extra_out, *sessions]  # sim scenes, then their lab replays, last
    names = [n for n, _ in plan]
    assert (
        names.index("replay_lab")
        < names.index("replay_lab_extra")
        < names.index("export_lab_vision")
    )
    assert "replay_lab_extra" not in [n for n, _ in dry_run(tmp_path / "plain", *args)]
    lab_only = dry_run(tmp_path / "lab", "--rows", "vision_lab", "--worlds", "lab",
                       "--extra-sim-experts-per-task", "7", "--replay-extra-experts")  # fmt: skip
    made = next(cmd for n, cmd in lab_only if n == "experts_extra")
    assert "--images" not in made  # the lab row takes the lab's own camera only
    refused = planned(tmp_path / "bad", "--rows", "vision_lab", "--replay-extra-experts")
    assert refused.returncode == 2 and "give --extra-sim-experts-per-task" in refused.stderr


def test_lab_replays_split_into_sessions_run_at_once_and_exported_into_one_dataset(tmp_path):
    plan = dry_run(
        tmp_path / "run", "--rows", "vision_lab", "--worlds", "lab", "--experts-per-task", "3",
        "--lab-sessions", "2",
    )  # fmt: skip
    experts = next(cmd for n, cmd in plan if n == "experts_train")
    assert "--images" not in experts  # a lab replay records the lab's own camera
    assert experts[experts.index("--workers") + 1] == "2"
    replays = [cmd for n, cmd in plan if n == "replay_lab"]
    assert [c[c.index("--episodes") + 1] for c in replays] == ["0-5", "6-11"]  # 4 tasks x 3
    sessions = [c[c.index("--out") + 1] for c in replays]
    assert [Path(s).name for s in sessions] == ["replay_lab_0", "replay_lab_1"]
    exports = [cmd for n, cmd in plan if n == "export_lab_vision"]
    assert [c[c.index("--source") + 1] for c in exports] == sessions
    assert len({c[c.index("--out") + 1] for c in exports}) == 1 and all(
        "--resume" in c for c in exports
    )
    sim = dry_run(tmp_path / "sim", "--rows", "vision_sim", "--worlds", "sim")
    assert "--images" in next(cmd for n, cmd in sim if n == "experts_train")


def test_earlier_checkpoints_are_policies_of_their_own(tmp_path):
    plan = dry_run(
        tmp_path / "run", "--rows", "vision_lab", "--worlds", "sim,lab", "--no-clip",
        "--vision-steps", "1000", "--save-every", "400",
    )  # fmt: skip
    train = next(cmd for n, cmd in plan if n == "train_vision_lab")
    assert "--save_freq=400" in train and "--steps=1000" in train
    evals = {n: cmd for n, cmd in plan if n.startswith("eval_act_vision_lab")}
    assert sorted(evals) == sorted(
        f"eval_act_vision_lab{s}_{w}" for s in ("_s400", "_s800", "") for w in ("sim", "lab")
    )
    policy = evals["eval_act_vision_lab_s800_lab"]
    assert policy[policy.index("--policy") + 1].endswith("checkpoints/000800/pretrained_model")


def test_another_policy_is_evaluated_in_every_world(tmp_path):
    spec = "lerobot:runs/perceived/train/state_sim/checkpoints/last/pretrained_model"
    plan = dry_run(
        tmp_path / "run", "--rows", "state_sim", "--worlds", "sim,lab", "--no-clip",
        "--policy", f"act_state_run4={spec}",
    )  # fmt: skip
    evals = [cmd for n, cmd in plan if n.startswith("eval_act_state_run4_")]
    assert len(evals) == 2 and all(c[c.index("--policy") + 1] == spec for c in evals)
    bad = planned(tmp_path / "x", "--policy", "x")
    assert bad.returncode == 2 and "--policy: expected NAME=SPEC" in bad.stderr
    taken = planned(tmp_path / "y", "--policy", "expert=scripted")
    assert taken.returncode == 1 and "the runner's own policy expert has that name" in taken.stderr


def test_a_row_can_start_from_a_checkpoint(tmp_path):
    ckpt = "runs/vision_big/train/vision_lab/checkpoints/007500/pretrained_model"
    plan = dry_run(
        tmp_path / "run", "--rows", "vision_lab,vision_cotrain", "--worlds", "sim", "--no-clip",
        "--init", f"vision_cotrain={ckpt}",
    )  # fmt: skip
    warm = next(cmd for n, cmd in plan if n == "train_vision_cotrain")
    cold = next(cmd for n, cmd in plan if n == "train_vision_lab")
    # lerobot-train refuses --policy.type beside --policy.path; every other knob still applies
    assert f"--policy.path={ckpt}" in warm and not any(c.startswith("--policy.type") for c in warm)
    assert "--policy.type=act" in cold and not any(c.startswith("--policy.path") for c in cold)
    assert [c for c in warm if not c.startswith("--policy.path")] == [
        c.replace("vision_lab", "vision_cotrain").replace("lab_vision", "cotrain_vision")
        for c in cold
        if c != "--policy.type=act"
    ]
    bad = planned(tmp_path / "x", "--init", f"vision_real={ckpt}")
    assert bad.returncode == 2 and "--init: expected ROW=CHECKPOINT with ROW one of" in bad.stderr
    absent = planned(tmp_path / "z", "--rows", "vision_lab", "--init", f"vision_cotrain={ckpt}")
    assert absent.returncode == 2 and "ROW one of --rows: vision_lab" in absent.stderr


def _load_runner() -> ModuleType:
    return load_script("experiments/policy_transfer.py")


def test_asked_for_more_steps_a_finished_row_trains_on_from_its_last_checkpoint(
    tmp_path, monkeypatch
):
    """A row trained to step 40 and evaluated there, asked for 60: lerobot-train --resume from
    the last checkpoint, and step 40's evaluations become act_ROW_s40's (nothing rerun)."""
    out = tmp_path / "run"
    last = out / "train" / "vision_lab" / "checkpoints" / "last"
    (last / "training_state").mkdir(parents=True)
    (last / "training_state" / "training_step.json").write_text('{"step": 40}')
    (out / "stages").mkdir(parents=True)
    (out / "stages" / "train_vision_lab.json").write_text('{"commands": [], "wall_s": 7.0}')
    (out / "eval" / "act_vision_lab_lab").mkdir(parents=True)
    (out / "eval" / "act_vision_lab_lab" / "evaluation.json").write_text("{}")
    (out / "stages" / "eval_act_vision_lab_lab.json").write_text('{"commands": [], "wall_s": 1}')
    common = ["--out", str(out), "--rows", "vision_lab", "--worlds", "lab", "--no-clip",
              "--save-every", "20", "--only", "train_"]  # fmt: skip

    calls: list[list[str]] = []
    runner = _load_runner()
    monkeypatch.setattr(runner.subprocess, "call", lambda cmd, **_: calls.append(cmd) or 0)
    assert runner.main([*common, "--vision-steps", "40"]) == 0
    assert calls == []  # finished at the steps asked for: nothing to do

    # the dry run says what moves and plans as if it had: step 40's evaluations are not redone
    plan_args = ["--rows", "vision_lab", "--worlds", "lab", "--no-clip", "--save-every", "20",
                 "--vision-steps", "60"]  # fmt: skip
    dry = planned(out, *plan_args)
    assert "[move] " in dry.stdout and "[skip] eval_act_vision_lab_s40_lab" in dry.stdout
    assert (out / "eval" / "act_vision_lab_lab").is_dir()  # nothing moved
    assert [n for n, _ in dry_run(out, *plan_args) if n.startswith("eval_act_vision_lab")] == [
        "eval_act_vision_lab_s20_lab",
        "eval_act_vision_lab_lab",
    ]

    assert runner.main([*common, "--vision-steps", "60"]) == 0
    (cmd,) = calls
    assert cmd[0].endswith("lerobot-train") and "--resume=true" in cmd
    assert f"--config_path={last / 'pretrained_model' / 'train_config.json'}" in cmd
    assert "--steps=60" in cmd and "--save_freq=20" in cmd
    assert (out / "eval" / "act_vision_lab_s40_lab" / "evaluation.json").is_file()
    assert (out / "stages" / "eval_act_vision_lab_s40_lab.json").is_file()
    assert not (out / "eval" / "act_vision_lab_lab").exists()
    assert (out / "stages" / "train_vision_lab_to60.json").is_file()

    plan = dry_run(out, *plan_args)
    evals = [n for n, _ in plan if n.startswith("eval_act_vision_lab")]
    assert evals == ["eval_act_vision_lab_s20_lab", "eval_act_vision_lab_lab"]  # s40: moved


@pytest.mark.slow
def test_the_resume_trains_a_real_checkpoint_on(tmp_path, monkeypatch):
    """The runner's resume command on lerobot-train itself: a tiny image ACT trained 2 steps,
    asked for 4, ends at step 4 with its architecture."""
    pytest.importorskip("lerobot", reason="needs the lerobot extra")
    camera = ["--set", "camera.width=64", "--set", "camera.height=64"]
    experts, ds = tmp_path / "experts", tmp_path / "ds"
    cli = CliRunner()
    made = cli.invoke(app, ["generate-experts", "--out", str(experts), "-n", "1", "--images",
                            "--tasks", "push_left_red", *camera])  # fmt: skip
    assert made.exit_code == 0, made.output
    exported = cli.invoke(app, ["export-lerobot", "--source", str(experts), "--out", str(ds),
                                "--repo-id", "local/more", "--env-state", "task,time",
                                "--image-size", "16x48", "--image-storage", "images"])  # fmt: skip
    assert exported.exit_code == 0, exported.output
    out = tmp_path / "run"
    train_tiny_act(ds, "local/more", out / "train" / "vision_lab", dim_model=32, batch=4, steps=2)
    (out / "stages").mkdir()
    (out / "stages" / "train_vision_lab.json").write_text('{"commands": [], "wall_s": 1.0}')

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    runner = _load_runner()
    args = ["--out", str(out), "--rows", "vision_lab", "--worlds", "lab", "--no-clip",
            "--vision-steps", "4", "--only", "train_", "--torch-threads", "1"]  # fmt: skip
    assert runner.main(args) == 0, (out / "stages" / "log.txt").read_text()[-3000:]
    assert runner.trained_step(out, "vision_lab") == 4
    folder = runner.checkpoint(out, "vision_lab", 4)
    assert json.loads((folder / "config.json").read_text())["dim_model"] == 32
    assert (out / "stages" / "train_vision_lab_to4.json").is_file()
