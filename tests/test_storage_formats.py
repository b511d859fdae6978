"""manifest.json and the export sidecar on the index-file base: round trip, errors, identity."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from s2r_cli.errors import EpisodeFileError, ExportError
from s2r_cli.experts.expert_set import MANIFEST, Manifest, ManifestEntry, Shard, read_manifest
from s2r_cli.export.sidecar import SIDECAR_NAME, ExportSidecar


def test_manifest_round_trip_and_errors(tmp_path: Path) -> None:
    entry = ManifestEntry(0, "push_left_red", "episode_000000.npz", True, 1)
    m = Manifest("0.1.0", {"a": 1}, 3, ("push_left_red",), 2, False, Shard(0, 2), False, (entry,))
    m.write(tmp_path)
    doc = json.loads((tmp_path / MANIFEST).read_text())
    assert doc["counts"] == {"episodes": 1} and doc["shard"] == {"index": 0, "count": 2}
    assert read_manifest(tmp_path) == m
    doc["seed"] = "3"
    doc["episodes"][0].pop("file")
    (tmp_path / MANIFEST).write_text(json.dumps(doc))
    with pytest.raises(
        EpisodeFileError, match=r"2 invalid fields: seed '3'.*episodes\[0\]\.file: missing"
    ):
        read_manifest(tmp_path)


def test_sidecar_round_trip_and_identity(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="missing; .* was not written by s2r export-lerobot"):
        ExportSidecar.read(tmp_path)
    side = ExportSidecar(repo_id="me/ds", fps=10, cameras={"front": (96, 128)})
    side = side.with_pending({"source_id": "a", "episode_index": 0})
    side = side.with_done({"source_id": "a", "episode_index": 0})
    side.save(tmp_path)
    back = ExportSidecar.read(tmp_path)
    assert back == side and back.source_ids == {"a"} and back.pending is None
    assert json.loads((tmp_path / SIDECAR_NAME).read_text())["format"] == "s2r-lerobot-export"
    with pytest.raises(ExportError, match="field repo_id is 'me/ds', this run 'x/y'; resume with"):
        back.check_same(back.model_copy(update={"repo_id": "x/y"}), tmp_path, "resume with ...")
