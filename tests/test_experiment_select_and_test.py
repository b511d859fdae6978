"""experiments/select_and_test.py: the validation-then-test protocol as one command."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from scripts import ROOT, load_script

sat = load_script("experiments/select_and_test.py")
SCRIPT = ROOT / "experiments" / "select_and_test.py"


def test_the_most_successes_win_and_a_tie_goes_to_the_later_candidate() -> None:
    assert sat.choose([3, 7, 5]) == 1
    assert sat.choose([7, 2, 7, 1]) == 2  # the later of the two 7s
    assert sat.choose([0]) == 0
    with pytest.raises(ValueError, match="no candidates"):
        sat.choose([])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--candidate", "a=x", "--candidate", "a=y", "--validation", "7:1", "--test", "8:1"],
         "--candidate names must differ: ['a', 'a']"),
        (["--candidate", "a=x", "--validation", "7", "--test", "8:1"],
         "argument --validation: '7': expected SEED:TRIALS, e.g. 7:5"),
        (["--candidate", "a", "--validation", "7:1", "--test", "8:1"],
         "argument --candidate: 'a': expected NAME=POLICY (NAME without '/')"),
        (["--candidate", "a=x", "--validation", "7:1", "--test", "8:1", "--test", "7:2"],
         "the validation and test seeds must all differ: [7, 8, 7]"),
        (["--candidate", "a=x", "--validation", "7:0", "--test", "8:1"],
         "argument --validation: '7:0': expected SEED:TRIALS"),
    ],
)  # fmt: skip
def test_a_malformed_protocol_is_refused_before_any_evaluation(
    tmp_path: Path, args: list[str], message: str
) -> None:
    out = tmp_path / "p"
    done = subprocess.run(
        [sys.executable, str(SCRIPT), "--out", str(out), *args],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 2 and message in done.stderr, done.stderr
    assert not out.exists()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_validation_chooses_and_only_the_chosen_candidate_meets_the_test_seeds(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Real ``s2r evaluate`` runs on sim: the exact scripted pusher against one with 3 cm of
    Gaussian noise on every target (it misses the cubes), one trial per task on each seed."""
    out = tmp_path / "protocol"
    argv = ["--out", str(out), "--backend", "sim", "--jobs", "2",
            "--candidate", "good=scripted:noise=0",
            "--candidate", "bad=scripted:noise=0.03,seed=1",
            "--validation", "7:1", "--test", "23:1", "--json", str(tmp_path / "doc.json")]  # fmt: skip
    doc = sat.main(argv)
    val = doc["validation"]["sessions"]
    assert val["good"]["successes"] > val["bad"]["successes"], val
    assert doc["chosen"] == "good" and val["good"]["n"] == 4
    assert (out / "good_seed23").is_dir() and not (out / "bad_seed23").exists()
    test = doc["test"]
    assert test["n"] == 4 and test["successes"] == test["sessions"]["23"]["successes"]
    assert 0 <= test["ci95"][0] <= test["successes"] / 4 <= test["ci95"][1] <= 1
    written = json.loads((out / "protocol.json").read_text())
    assert written == json.loads((tmp_path / "doc.json").read_text()) == doc
    assert "<- chosen" in capsys.readouterr().out

    # a rerun resumes: every session finished, nothing is evaluated again, the same document
    again = sat.main(argv)
    assert again == doc
    log = (out / "good_seed7.log").read_text()
    assert log.count("$ ") == 2  # the two runs' commands, the second had nothing left to do
