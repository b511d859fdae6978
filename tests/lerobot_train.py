"""``lerobot-train`` itself on a tiny ACT, a few CPU steps, offline: the checkpoint of the
end-to-end tests (a real trained folder, as a user's would be)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path


def train_tiny_act(
    dataset: Path,
    repo_id: str,
    out: Path,
    *,
    dim_model: int,
    batch: int,
    steps: int,
    init: Path | None = None,
) -> Path:
    """Train on the export at ``dataset``, from scratch or from the checkpoint ``init`` (as the
    experiment runner's ``--init``); returns ``checkpoints/last/pretrained_model``."""
    train = shutil.which("lerobot-train", path=str(Path(sys.executable).parent))
    assert train is not None
    cmd = [
        train, "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
        "--policy.chunk_size=8", "--policy.n_action_steps=8",
        "--policy.pretrained_backbone_weights=null", f"--policy.dim_model={dim_model}",
        "--policy.n_heads=2", f"--policy.dim_feedforward={2 * dim_model}",
        "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1", f"--batch_size={batch}",
        f"--steps={steps}", f"--save_freq={steps}", "--num_workers=0", "--wandb.enable=false",
        f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset}",
        "--dataset.video_backend=pyav", f"--output_dir={out}",
    ]  # fmt: skip
    if init is not None:  # lerobot-train refuses --policy.type beside --policy.path
        cmd = [f"--policy.path={init}" if a == "--policy.type=act" else a for a in cmd]
    env = {**os.environ, "HF_HUB_OFFLINE": "1"}
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-4000:]
    return out / "checkpoints" / "last" / "pretrained_model"
