"""Session folder + index: create, resume, put, refuse another session, atomic and Ctrl-C-safe."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from sessions import mark_episode

from s2r_cli.errors import SessionError
from s2r_cli.storage import atomic
from s2r_cli.storage.session import INDEX_NAME, EpisodeEntry, Session

IDENTITY = dict(kind="replay", backend="lab", executor="ik_joint")


def make(path: Path, experts_dir: Path, **over: object) -> Session:
    args: dict = dict(IDENTITY, experts=experts_dir, config={"speed": 0.2})
    args.update(over)
    return Session.create(path, **args)


def mark(s: Session, eid: int, status: str, **kw: object) -> EpisodeEntry:
    args: dict = dict(
        task="push_left_red",
        instruction="push the red cube to the left",
        bag=s.bag_relpath(eid),
        t_start_unix=1.7e9,
        duration_s=12.5,
        motion_s=10.0,
    )
    args.update(kw)
    return mark_episode(s, eid, status, **args)


@pytest.fixture
def experts(tmp_path: Path) -> Path:
    p = tmp_path / "experts"
    p.mkdir()
    return p


def test_create_writes_a_valid_index(tmp_path: Path, experts: Path) -> None:
    s = make(tmp_path / "runs" / "a", experts)
    doc = json.loads((tmp_path / "runs" / "a" / INDEX_NAME).read_text())
    assert doc["format"] == "s2r-session" and doc["format_version"] == 1
    assert (doc["kind"], doc["backend"], doc["executor"]) == ("replay", "lab", "ik_joint")
    assert doc["experts"] == str(experts.resolve())
    assert doc["config"] == {"speed": 0.2} and doc["episodes"] == []
    assert (s.path / "bags").is_dir()
    assert s.bag_relpath(7) == "bags/episode_000007"
    assert s.bag_path(7) == s.path / "bags" / "episode_000007"


def test_mark_resume_and_pending(tmp_path: Path, experts: Path) -> None:
    path = tmp_path / "run"
    s = make(path, experts)
    assert s.pending(range(5)) == [0, 1, 2, 3, 4]
    mark(
        s,
        0,
        "success",
        calibration={"red_cube": np.array([0.5, 0.0, 0.02])},
        placement_error_m=0.012,
    )
    mark(s, 1, "failure", reason="cube moved 2 cm,\n  needed 5 cm")
    mark(s, 3, "aborted", bag="bags/episode_000003.aborted", reason="interrupted (Ctrl-C)")

    resumed = make(path, experts)  # same experiment: resumes
    assert resumed.pending(range(5)) == [2, 3, 4]  # finished skipped, aborted redone
    e0 = resumed.entry(0)
    assert e0 is not None and e0.finished
    assert dict(e0.calibration or {}) == {"red_cube": [0.5, 0.0, 0.02]}
    assert e0.placement_error_m == 0.012 and e0.duration_s == 12.5
    assert resumed.entry(1).reason == "cube moved 2 cm, needed 5 cm"  # type: ignore[union-attr]
    assert resumed.entry(3).bag == "bags/episode_000003.aborted"  # type: ignore[union-attr]
    assert resumed.summary() == {"success": 1, "failure": 1, "aborted": 1}

    mark(resumed, 3, "success", bag=resumed.bag_path(3))  # absolute path is stored relative
    again = Session.open(path)
    assert again.entry(3).status == "success"  # type: ignore[union-attr]
    assert again.entry(3).bag == "bags/episode_000003"  # type: ignore[union-attr]
    assert list(again.entries) == [0, 1, 3]
    assert again.pending([4, 3, 2]) == [4, 2]  # caller's order kept


@pytest.mark.parametrize(
    ("field", "value"),
    [("backend", "sim"), ("executor", "cartesian"), ("kind", "evaluate"), ("experts", "other")],
)
def test_refuses_a_folder_holding_another_session(
    tmp_path: Path, experts: Path, field: str, value: str
) -> None:
    path = tmp_path / "run"
    s = make(path, experts)
    mark(s, 0, "success")
    other = tmp_path / value if field == "experts" else value
    with pytest.raises(SessionError) as err:
        make(path, experts, **{field: other})
    msg = str(err.value)
    assert "\n" not in msg and f"{path} holds another session: field {field} is " in msg
    assert Session.open(path).entry(0) is not None  # nothing finished lost


def test_refuses_non_session_folder_and_bad_kind(tmp_path: Path, experts: Path) -> None:
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("x")
    with pytest.raises(SessionError, match=r"busy: folder holds files but no session.json"):
        make(tmp_path / "busy", experts)
    (tmp_path / "empty").mkdir()
    make(tmp_path / "empty", experts)  # an empty folder is fine
    with pytest.raises(SessionError, match="session kind 'train'"):
        make(tmp_path / "x", experts, kind="train")


def test_open_errors_name_file_and_field(tmp_path: Path, experts: Path) -> None:
    with pytest.raises(SessionError, match=r"nowhere: session folder does not exist"):
        Session.open(tmp_path / "nowhere")
    path = tmp_path / "run"
    s = make(path, experts)
    mark(s, 0, "success")
    index = path / INDEX_NAME
    good = json.loads(index.read_text())

    def broken(mutate: object) -> str:
        doc = json.loads(json.dumps(good))
        mutate(doc)  # type: ignore[operator]
        index.write_text(json.dumps(doc))
        with pytest.raises(SessionError) as err:
            Session.open(path)
        return str(err.value)

    assert "field 'format' is 'x'" in broken(lambda d: d.update(format="x"))
    assert "episodes[0].status 'done': expected 'success', 'failure' or 'aborted'" in broken(
        lambda d: d["episodes"][0].update(status="done")
    )
    assert "episodes[0].task: missing" in broken(lambda d: d["episodes"][0].pop("task"))
    assert "episodes[0].duration_s 'long': expected a valid number" in broken(
        lambda d: d["episodes"][0].update(duration_s="long")
    )
    assert "episodes[0].episode_id True: " in broken(
        lambda d: d["episodes"][0].update(episode_id=True)
    )
    # every problem at once, in one line
    msg = broken(lambda d: (d.pop("backend"), d["episodes"][0].update(status="done", task=3)))
    assert "\n" not in msg and msg.startswith(f"{index}: 3 invalid fields: ")
    assert "backend: missing" in msg and "episodes[0].task 3: expected a valid string" in msg
    assert "appears twice" in broken(lambda d: d["episodes"].append(d["episodes"][0]))
    assert str(index) in broken(lambda d: d.pop("backend"))
    index.write_text('{"format": "s2r-session", ')
    with pytest.raises(SessionError, match=rf"{index}: not a readable JSON file"):
        Session.open(path)


def test_mark_validation(tmp_path: Path, experts: Path) -> None:
    s = make(tmp_path / "run", experts)
    with pytest.raises(SessionError, match="status 'ok'"):
        mark(s, 0, "ok")
    with pytest.raises(SessionError, match="duration_s nan: expected a finite number"):
        mark(s, 0, "success", duration_s=float("nan"))
    with pytest.raises(SessionError, match="outside the session folder"):
        mark(s, 0, "success", bag=tmp_path / "elsewhere")
    with pytest.raises(SessionError, match="calibration: not JSON serialisable"):
        mark(s, 0, "success", calibration={"x": object()})
    assert Session.open(s.path).entries == {}


def test_prepare_bag_moves_an_unindexed_bag_aside(tmp_path: Path, experts: Path) -> None:
    s = make(tmp_path / "run", experts)
    final = s.bag_path(2)
    final.mkdir(parents=True)
    (final / "metadata.yaml").write_text("x")  # crash between bag close and index write
    assert s.prepare_bag(2) == final and not final.exists()
    assert (final.parent / "episode_000002.aborted" / "metadata.yaml").exists()
    mark(s, 2, "success")
    with pytest.raises(SessionError, match="episode 2 is already success"):
        s.prepare_bag(2)


# -- atomic, Ctrl-C-safe index writes --------------------------------------------------------------


def test_failed_write_keeps_the_old_index(
    tmp_path: Path, experts: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = make(tmp_path / "run", experts)
    mark(s, 0, "success")
    before = s.index_path.read_bytes()

    def fail(src: object, dst: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", fail)
    with pytest.raises(SessionError, match="cannot write session index.*No space left"):
        mark(s, 1, "success")
    assert s.index_path.read_bytes() == before
    assert sorted(p.name for p in s.path.iterdir()) == ["bags", INDEX_NAME]  # no temp file


def test_ctrl_c_during_the_write_is_delivered_after_it(
    tmp_path: Path, experts: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    s = make(tmp_path / "run", experts)
    real_replace = os.replace

    def replace_with_sigint(src: str, dst: str) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C lands mid-write
        time.sleep(0.05)
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "replace", replace_with_sigint)
    with pytest.raises(KeyboardInterrupt):
        mark(s, 0, "aborted", reason="interrupted (Ctrl-C)")
    # the interrupt came after the complete write: the new entry is on disk
    assert Session.open(s.path).entry(0).status == "aborted"  # type: ignore[union-attr]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


SIGINT_SCRIPT = """
import sys
from s2r_cli.storage.session import EpisodeEntry, Session
s = Session.create(sys.argv[1], kind="replay", experts=None, backend="lab", executor="ik",
                   config={"pad": "x" * 20000})
print("ready", flush=True)
survive = int(sys.argv[2])  # interrupts caught like the replay loop does; the next one kills
i = 0
while True:
    try:
        while True:
            s.put(EpisodeEntry(episode_id=i % 500, status="success" if i % 3 else "aborted",
                               task="t" * 200, instruction="i" * 200, bag=s.bag_relpath(i % 500),
                               calibration={"k": list(range(50))}))
            i += 1
    except KeyboardInterrupt:
        if survive == 0:
            raise
        survive -= 1
        print("interrupted", flush=True)
"""


def test_sigint_to_a_writing_process_leaves_a_valid_index(tmp_path: Path) -> None:
    path = tmp_path / "run"
    n_caught = 40
    proc = subprocess.Popen(
        [sys.executable, "-c", SIGINT_SCRIPT, str(path), str(n_caught)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        for _ in range(n_caught):
            time.sleep(0.03)
            proc.send_signal(signal.SIGINT)
            assert proc.stdout.readline().strip() == "interrupted"
            # the writer goes on; a reader never sees a half-written index
            Session.open(path)
        time.sleep(0.03)
        proc.send_signal(signal.SIGINT)  # this one ends the process
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:  # a failed assertion above: do not leave the child running
            proc.kill()
            proc.wait()
    assert proc.returncode != 0 and "KeyboardInterrupt" in stderr
    s = Session.open(path)  # loads and validates
    assert len(s.entries) > 0
    assert sorted(p.name for p in path.iterdir()) == ["bags", INDEX_NAME]  # no temp file left


def test_put_records_a_complete_entry(tmp_path: Path, experts: Path) -> None:
    s = make(tmp_path / "run", experts)
    entry = EpisodeEntry(
        episode_id=4,
        task="push_left_red",
        instruction="push",
        bag=str(s.bag_path(4)),  # absolute: stored relative
        status="failure",
        reason="too\n short",
        duration_s=np.float64(3.0),  # type: ignore[arg-type]
        realtime={"sim_wall": np.float32(0.5)},
    )
    stored = s.put(entry)
    assert stored.bag == "bags/episode_000004" and stored.reason == "too short"
    again = Session.open(s.path).entry(4)
    assert again == stored and dict(again.realtime or {}) == {"sim_wall": 0.5}
    outside = EpisodeEntry(
        episode_id=5, task="t", instruction="i", bag=str(tmp_path / "x"), status="success"
    )
    with pytest.raises(SessionError, match="outside the session folder"):
        s.put(outside)
    assert list(Session.open(s.path).entries) == [4]
