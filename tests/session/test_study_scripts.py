"""The study scripts in benchmarks/ refuse bad input with a message and exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args],
                          capture_output=True, text=True, timeout=120)


def test_scan_troubles_names_a_missing_study_and_a_bad_record(tmp_path):
    r = _run("scan_troubles.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere/results.jsonl: no such file" in r.stderr
    (tmp_path / "results.jsonl").write_text('{"task": "arch", "mode": "m1", "seed": 0}\nnot json\n')
    r = _run("scan_troubles.py", str(tmp_path))
    assert r.returncode == 2 and "results.jsonl:2: not a session record" in r.stderr


def test_rescore_study_refuses_to_overwrite_the_study_and_names_a_bad_record(tmp_path):
    (tmp_path / "results.jsonl").write_text('{"task": "no-such-task", "mode": "m1", "seed": 0}\n')
    r = _run("rescore_study.py", str(tmp_path), "--output", str(tmp_path))
    assert r.returncode == 2 and "must not be the study folder" in r.stderr
    r = _run("rescore_study.py", str(tmp_path), "--output", str(tmp_path / "out"))
    assert r.returncode == 2 and "results.jsonl:1: not a session record" in r.stderr


def test_scan_targets_names_a_missing_study_folder(tmp_path):
    r = _run("scan_targets.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such folder" in r.stderr
