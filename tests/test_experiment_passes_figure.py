"""experiments/passes_figure.py: the committed results' test scores against passes, drawn."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from scripts import load_script

pf = load_script("experiments/passes_figure.py")


def test_the_points_are_the_committed_test_scores_and_the_figure_is_drawn(tmp_path: Path) -> None:
    protocol = tmp_path / "protocol.json"
    protocol.write_text(json.dumps({"chosen": "s16000",
                                    "test": {"successes": 50, "n": 80, "ci95": [0.5, 0.7]}}))  # fmt: skip
    label = pf.RUNS[2].label
    out, table = tmp_path / "passes.png", tmp_path / "passes.json"
    points = pf.main(["--out", str(out), "--json", str(table),
                      "--protocol", f"{label}={protocol}:79000"])  # fmt: skip
    by = {(p.run, p.step): p for p in points}
    run8 = by[(pf.RUNS[0].label, 6000)]
    assert (run8.successes, run8.n) == (42, 80)  # docs/results.md, run 8 at step 6000
    assert run8.passes == pytest.approx(6000 * 32 / 29_080)
    assert run8.low < 42 / 80 < run8.high
    assert (by[(label, 16000)].successes, by[(label, 16000)].passes) == (50, 16000 * 32 / 79000)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    assert len(json.loads(table.read_text())) == len(points)


def test_a_malformed_protocol_argument_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        pf.main(["--out", str(tmp_path / "x.png"), "--protocol", "no-frames.json"])
    assert exit_.value.code == 2
    assert "expected LABEL=PROTOCOL_JSON:FRAMES" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
