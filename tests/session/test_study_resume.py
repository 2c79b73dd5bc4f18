"""`subta study` never overwrites an earlier study, and `--resume` finishes one."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import subta.study as study
from subta.errors import UserError
from subta.study import StudySpec, run_study


class FakeSessions:
    """Stands in for the session runner: writes what a finished session leaves behind (its
    resolved config and metrics) and counts which sessions ran."""

    def __init__(self):
        self.ran: list[str] = []

    def __call__(self, args: tuple) -> dict:
        rc = study._resolve(*args)
        out = Path(args[5])
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(rc.config.model_dump(mode="json")))
        _task, mode, seed = args[2], args[3], args[4]
        m = {"task": args[2], "mode": mode, "seed": seed, "end_reason": "operator_done", "time_s": 10.0 + seed,
             "success": seed % 2 == 0, "progress": 1.0 if seed % 2 == 0 else 0.5, "pos_err_m": 0.01,
             "ori_err_deg": 1.0, "per_block": [{"anchor": True, "correct": True, "pos_err_m": 0.0,
                                                "ori_err_deg": 0.0}]}
        (out / "metrics.json").write_text(json.dumps(m))
        self.ran.append(out.name)
        return {**m, "wall_s": 1.0, "output": str(out)}


def _spec(tmp_path, seeds=(0, 1, 2), sets=()):
    return StudySpec(("arch",), ("m1",), tuple(seeds), None, tuple(sets), tmp_path / "study")


@pytest.fixture
def fake(monkeypatch):
    f = FakeSessions()
    monkeypatch.setattr(study, "_one", f)
    return f


def test_a_second_run_into_the_same_folder_stops_and_keeps_the_first_results(tmp_path, fake):
    run_study(_spec(tmp_path), progress=False)
    path = tmp_path / "study" / "results.jsonl"
    before = path.read_bytes()
    assert len(before.splitlines()) == 3
    with pytest.raises(UserError) as e:
        run_study(_spec(tmp_path), progress=False)
    assert "already holds a study" in str(e.value) and "--resume" in str(e.value)
    assert path.read_bytes() == before
    assert fake.ran == ["arch-m1-seed0", "arch-m1-seed1", "arch-m1-seed2"]


def test_resume_runs_only_the_unfinished_sessions_and_drops_a_cut_off_line(tmp_path, fake):
    run_study(_spec(tmp_path), progress=False)
    out = tmp_path / "study"
    (out / "arch-m1-seed1" / "metrics.json").unlink()  # killed while seed 1 ran
    interrupted = json.loads((out / "arch-m1-seed2" / "metrics.json").read_text())
    interrupted["end_reason"] = "interrupted"  # Ctrl-C during seed 2
    (out / "arch-m1-seed2" / "metrics.json").write_text(json.dumps(interrupted))
    lines = (out / "results.jsonl").read_text().splitlines()
    (out / "results.jsonl").write_text(lines[0] + "\n" + lines[1][:20])  # cut off mid-line
    fake.ran.clear()
    results = run_study(_spec(tmp_path, seeds=(0, 1, 2, 3)), progress=False, resume=True)
    assert fake.ran == ["arch-m1-seed1", "arch-m1-seed2", "arch-m1-seed3"]
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(r["seed"] for r in rows) == [0, 1, 2, 3]
    assert sorted(r["seed"] for r in results) == [0, 1, 2, 3]
    assert all(r["per_block"] for r in results)  # read back from each session's metrics.json
    assert (out / "results.jsonl.bak").read_text().startswith(lines[0])


def test_resume_keeps_result_lines_of_sessions_outside_the_study(tmp_path, fake):
    run_study(_spec(tmp_path, seeds=(0, 1, 2)), progress=False)
    fake.ran.clear()
    results = run_study(_spec(tmp_path, seeds=(0,)), progress=False, resume=True)
    assert fake.ran == []
    assert sorted(r["seed"] for r in results) == [0, 1, 2]


def test_resume_with_another_config_names_the_session_and_the_field(tmp_path, fake):
    run_study(_spec(tmp_path), progress=False)
    fake.ran.clear()
    with pytest.raises(UserError) as e:
        run_study(_spec(tmp_path, sets=("timeout_s=99",)), progress=False, resume=True)
    msg = str(e.value)
    assert "arch-m1-seed0" in msg and "config.json" in msg and "timeout_s" in msg
    assert fake.ran == []


def test_the_cli_exits_2_on_a_second_run_into_a_study_folder(tmp_path, fake, cli):
    out = str(tmp_path / "study")
    code, _out, _err = cli("study", "--tasks", "arch", "--seeds", "1", "--output", out)
    assert code == 0
    code, _out, err = cli("study", "--tasks", "arch", "--seeds", "1", "--output", out)
    assert code == 2 and "already holds a study" in err
    code, stdout, _err = cli("study", "--tasks", "arch", "--seeds", "2", "--output", out, "--resume")
    assert code == 0 and "2 sessions" in stdout
    assert fake.ran == ["arch-m1-seed0", "arch-m1-seed1"]
