"""The study scripts in benchmarks/ refuse bad input with a message and exit code 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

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


def test_scan_withdrawals_measures_a_hand_made_release_and_names_bad_input(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_withdrawals.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = tmp_path / "study" / "arch-m2-seed0"
    (sess / "log").mkdir(parents=True)
    (sess / "config.json").write_text(json.dumps({"mode": "m2", "task": "arch"}))
    release = {"tick": 2, "t_s": 0.1, "type": "behavior", "hand": "right", "from": "release_object",
               "to": "free", "cause": "block released", "block": "b0"}
    (sess / "events.jsonl").write_text(json.dumps(release) + "\n")
    # The hand stays put; the command jumps 2 cm sideways on the release tick and the EE follows
    # it 1.5 cm, still low; the block is dragged 1.2 cm.
    n = 40
    cols = {"tick": list(range(n)), "t_s": [0.05 * i for i in range(n)]}
    for k, v in (("x", 0.0), ("y", 0.5), ("z", 0.1)):
        cols[f"right.hand.{k}"] = [v] * n
        cols[f"right.ee_cmd.{k}"] = [v + (0.02 if k == "x" and i >= 2 else 0.0) for i in range(n)]
        cols[f"right.ee.{k}"] = [v + (0.015 if k == "x" and i >= 3 else 0.0) for i in range(n)]
        cols[f"block.b0.{k}"] = [v - 0.05 + (0.012 if k == "x" and i >= 4 else 0.0) for i in range(n)]
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_withdrawals.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    row = [line.split() for line in r.stdout.splitlines() if line.startswith("m2")][0]
    # mode task releases | EE side med / p90 >1cm | cmd jump med / p90 >1cm | block moved
    assert row[2] == "1"
    assert abs(float(row[3]) - 15.0) < 0.05 and row[6] == "1"
    assert abs(float(row[7]) - 20.0) < 0.05 and row[10] == "1"
    assert row[11] == "1"
    (sess / "events.jsonl").write_text(json.dumps(release) + "\n{broken\n")
    r = _run("scan_withdrawals.py", str(tmp_path / "study"))
    assert r.returncode == 2 and "events.jsonl:2: not an event" in r.stderr


def test_trace_block_contacts_refuses_a_window_that_ends_before_it_starts():
    r = _run("trace_block_contacts.py", "--task", "horse", "--block", "b3", "--from", "5", "--to", "2")
    assert r.returncode == 2 and "--to must not be before --from" in r.stderr


def test_scan_grasps_sorts_hand_made_failed_grasps_and_snaps_and_names_bad_input(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_grasps.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = tmp_path / "study" / "pyramid-m2-seed0"
    (sess / "log").mkdir(parents=True)
    (sess / "config.json").write_text(json.dumps({"mode": "m2", "task": "pyramid"}))

    def snap(tick, hand):
        return {"tick": tick, "t_s": tick / 20, "type": "behavior", "hand": hand, "from": "approach_object",
                "to": "snap_to_object", "cause": "hand 3.0 cm from block < delta1"}

    def end(tick, hand, to, cause):
        return {"tick": tick, "t_s": tick / 20, "type": "behavior", "hand": hand, "from": "snap_to_object",
                "to": to, "cause": cause}

    def failed(tick, hand, block):
        return {"tick": tick, "t_s": tick / 20, "type": "operator", "event": "grasp_failed", "hand": hand,
                "block": block, "goal": "g", "retries": 1}

    events = [snap(1, "right"), end(3, "right", "align_with_object", "EE at grasp pose"),
              snap(4, "left"), end(9, "left", "free", "block moved since the snap engaged"),
              snap(10, "right"), end(20, "right", "free", "grasp pose not reached in time"),
              failed(12, "right", "b0"),  # nothing held, the EE 1 cm over b0: a miss at the block
              failed(15, "left", "b1"),  # nothing held, b1 knocked 20 cm away
              failed(18, "right", "b0")]  # the fingers hold b1
    (sess / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    n = 25
    cols = {"tick": list(range(n)), "t_s": [0.05 * i for i in range(n)],
            "left.grasped": [""] * n, "right.grasped": ["b1" if i >= 16 else "" for i in range(n)]}
    for k, v in (("x", 0.0), ("y", 0.5), ("z", 0.03)):
        cols[f"right.ee.{k}"] = [v + (0.01 if k == "z" else 0.0)] * n
        cols[f"left.ee.{k}"] = [v] * n
        cols[f"block.b0.{k}"] = [v] * n
        cols[f"block.b1.{k}"] = [v + (0.2 if k == "x" and i >= 13 else 0.0) for i in range(n)]
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_grasps.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    rows = [[c.strip() for c in line.split("|")[1:-1]] for line in r.stdout.splitlines() if line.startswith("| M2")]
    # mode task sessions failed | held another | empty at | empty away
    assert rows[0] == ["M2", "all", "1", "3", "1", "1", "1"]
    # mode task snaps | reached timed-out block-moved overridden
    assert rows[1] == ["M2", "all", "3", "1", "1", "1", "0"]
    (sess / "events.jsonl").write_text(json.dumps(events[0]) + "\n{broken\n")
    r = _run("scan_grasps.py", str(tmp_path / "study"))
    assert r.returncode == 2 and "events.jsonl:2: not an event" in r.stderr


def test_compare_sessions_pairs_a_pilot_with_its_study_and_names_bad_input(tmp_path):
    import json

    r = _run("compare_sessions.py", "--pilot", str(tmp_path / "nowhere"), "--study", str(tmp_path))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr

    def session(root, seed, success, knocked, events):
        sess = root / f"snake-m2-seed{seed}"
        sess.mkdir(parents=True)
        (sess / "config.json").write_text(json.dumps({"mode": "m2", "task": "snake"}))
        (sess / "metrics.json").write_text(json.dumps({"success": success, "progress": 1.0 if success else 0.5,
                                                       "knocked": [{"block": "b0"}] * knocked}))
        (sess / "events.jsonl").write_text("".join(json.dumps({"event": e}) + "\n" for e in events))
        return sess

    pilot, study = tmp_path / "pilot", tmp_path / "study"
    session(pilot, 0, True, 1, ["snap_rejected", "snap_rejected"])
    session(study, 0, False, 3, ["grasp_failed"])
    session(pilot, 1, True, 0, [])  # no pair in the study: left out
    r = _run("compare_sessions.py", "--pilot", str(pilot), "--study", str(study))
    assert r.returncode == 0, r.stderr
    row = [[c.strip() for c in line.split("|")[1:-1]] for line in r.stdout.splitlines()
           if line.startswith("| snake")][0]
    assert row == ["snake", "M2", "1", "1 / 0", "1 / 0", "100 / 50 %", "1 / 3", "0 / 1", "2 / 0"]
    (study / "snake-m2-seed0" / "events.jsonl").write_text('{"event": "grasp_failed"}\n{broken\n')
    r = _run("compare_sessions.py", "--pilot", str(pilot), "--study", str(study))
    assert r.returncode == 2 and "events.jsonl:2: not an event" in r.stderr


def test_scan_anchor_sums_a_hand_made_anchors_turns_by_what_the_hands_did(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_anchor.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = _session_folder(tmp_path, "arch", "m3")
    (sess / "metrics.json").write_text(json.dumps({"success": True, "per_block": [
        {"block": "b0", "anchor": True}, {"block": "b1", "anchor": False}]}))
    (sess / "events.jsonl").write_text(json.dumps({"tick": 0, "t_s": 0.0, "type": "release", "hand": "right",
                                                   "block": "b0"}) + "\n")
    yaw = {12: 1, 13: 2, 14: 3, 20: 5, 21: 7, 25: 12, 27: 22}  # deg, held from then on
    n, cols = 30, _tick_columns(30)
    deg = 0.0
    for i in range(n):
        deg = yaw.get(i, deg)
        _put_yawed_block(cols, "b0", 0.015, deg)
        cols["right.behavior"].append("snap_to_surface" if 12 <= i <= 14 else "free")
        cols["left.behavior"].append("approach_surface" if 24 <= i <= 26 else "free")
        cols["left.grasped"].append("b1" if 24 <= i <= 26 else "")
        cols["right.grasped"].append("b0" if i >= 27 else "")
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_anchor.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    row = _table_row(r.stdout, "M3")
    # sessions | all / small | setting | carrying | going for | free | net
    assert row[2:] == ["1", "12 / 7", "3 / 3", "5 / 0", "0 / 0", "4 / 4", "22.00"]
    (sess / "events.jsonl").write_text("{broken\n")
    r = _run("scan_anchor.py", str(tmp_path / "study"))
    assert r.returncode == 2 and "events.jsonl:1: not an event" in r.stderr


def _tick_columns(n):
    """Columns of a hand-made tick log: tick and time filled in, the rest appended per tick."""
    from collections import defaultdict

    cols = defaultdict(list)
    cols["tick"] = list(range(n))
    cols["t_s"] = [0.05 * i for i in range(n)]
    return cols


def _put_yawed_block(cols, block, z, yaw_deg):
    """Append one tick of ``block`` at (0, 0.5, z), turned ``yaw_deg`` about z."""
    import math

    half = math.radians(yaw_deg) / 2
    for k, v in zip(("x", "y", "z", "qx", "qy", "qz", "qw"), (0.0, 0.5, z, 0.0, 0.0, math.sin(half), math.cos(half)),
                    strict=True):
        cols[f"block.{block}.{k}"].append(v)


def _table_row(stdout, mode):
    """The cells of a scan's only table row for ``mode`` (e.g. "M3")."""
    [row] = [[c.strip() for c in line.split("|")[1:-1]] for line in stdout.splitlines() if line.startswith(f"| {mode}")]
    return row


def _session_folder(tmp_path, task, mode):
    """An empty session folder of a study in ``tmp_path / "study"``, with its config.json."""
    import json

    sess = tmp_path / "study" / f"{task}-{mode}-seed0"
    (sess / "log").mkdir(parents=True)
    (sess / "config.json").write_text(json.dumps({"mode": mode, "task": task}))
    return sess


def test_scan_snap_holds_counts_a_hand_made_held_block_turning_in_its_snap(tmp_path):

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_snap_holds.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = _session_folder(tmp_path, "horse", "m3")
    (sess / "events.jsonl").write_text("")
    n = 20
    yaw = {8: 1.0, 9: 6.0, 10: 6.5, 15: 30.0}  # deg; 8-12 held in a snap, 15 after the snap
    cols = _tick_columns(n)
    deg = 0.0
    for i in range(n):
        deg = yaw.get(i, deg)
        _put_yawed_block(cols, "b3", 0.1, deg)
        in_snap = 6 <= i <= 12
        cols["right.behavior"].append("snap_to_surface" if in_snap else "approach_surface")
        cols["right.grasped"].append("b3" if i <= 16 else "")
        cols["left.behavior"].append("free")
        cols["left.grasped"].append("")
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_snap_holds.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    row = _table_row(r.stdout, "M3")
    # sessions | hold ticks (7-12) | turned > 3 deg (tick 9 only) | sessions with any | largest
    assert row[2:] == ["1", "6", "1", "1", "5.0"]


def test_scan_unwinds_counts_a_hand_made_turn_round_with_a_block_in_hand(tmp_path):
    import math

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_unwinds.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = _session_folder(tmp_path, "horse", "m1")
    (sess / "events.jsonl").write_text("")
    n = 80
    cols = _tick_columns(n)
    yaw = 0.0
    for i in range(n):
        # Ticks 5-29: 25 ticks turning 6 deg each with a block held (a turn-round); 40-49: 10
        # ticks turning with it held (too short); 60-79: turning without a block.
        if 5 <= i <= 29 or 40 <= i <= 49 or i >= 60:
            yaw += 6.0
        half = math.radians(yaw) / 2
        for h in ("left", "right"):
            for k, v in zip(("qx", "qy", "qz", "qw"), (0.0, 0.0, math.sin(half), math.cos(half)), strict=True):
                cols[f"{h}.ee.{k}"].append(v if h == "right" else (1.0 if k == "qw" else 0.0))
            cols[f"{h}.grasped"].append("b1" if h == "right" and i < 55 else "")
            cols[f"{h}.behavior"].append(None)
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_unwinds.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    row = _table_row(r.stdout, "M1")
    # sessions | turn-rounds | sessions with any | summed turn (the 25 ticks: 150 deg) | began in
    assert row[2:] == ["1", "1", "1", "150", "none 1"], row
    r = _run("scan_unwinds.py", str(tmp_path / "study"), "--ticks", "10")
    row = _table_row(r.stdout, "M1")
    assert row[3] == "2" and row[5] == "210", row


def test_scan_settling_splits_a_hand_made_error_into_the_blocks_and_the_anchors_share(tmp_path):
    """An arch whose anchor leg turns 2 deg about the vertical after the other leg was let go on
    its spot: settled and block-only errors are zero, the final error is all the anchor's turn,
    and neither block is tilted.
    A recorded error the scan cannot reproduce, and a missing folder, exit with code 2."""
    import json
    import math

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from subta.geometry import Pose, quat_from_rpy, quat_multiply
    from subta.tasks.library import TaskLibrary

    r = _run("scan_settling.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    goal = next(g for g in TaskLibrary().get("arch").goals if g.name == "default").poses
    left, right = goal["leg_left"], goal["leg_right"]
    turned = Pose(left.p, quat_multiply(quat_from_rpy(0.0, 0.0, math.radians(2.0)), left.q))
    rel = right.p - left.p
    c, s = math.cos(math.radians(2.0)), math.sin(math.radians(2.0))
    want_mm = 1000 * float(np.linalg.norm(np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1], rel[2]]) - rel))
    sess = _session_folder(tmp_path, "arch", "m3")
    metrics = {"task": "arch", "goal": "default", "success": False, "per_block": [
        {"block": "b0", "goal_node": "leg_left", "anchor": True, "correct": True, "pos_err_m": 0.0, "ori_err_deg": 0.0},
        {"block": "b1", "goal_node": "leg_right", "anchor": False, "correct": True, "pos_err_m": want_mm / 1000,
         "ori_err_deg": 2.0}]}
    (sess / "metrics.json").write_text(json.dumps(metrics))
    (sess / "events.jsonl").write_text(json.dumps({"tick": 0, "t_s": 0.0, "type": "release", "hand": "left",
                                                   "block": "b1"}) + "\n")
    n = 40
    cols = _tick_columns(n)
    for i in range(n):
        for name, pose in (("b0", turned if i >= 20 else left), ("b1", right)):
            for k, v in zip(("x", "y", "z", "qx", "qy", "qz", "qw"), (*pose.p, *pose.q), strict=True):
                cols[f"block.{name}.{k}"].append(float(v))
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_settling.py", str(tmp_path / "study"))
    assert r.returncode == 0, r.stderr
    [row] = [[c.strip() for c in line.split("|")[1:-1]] for line in r.stdout.splitlines() if line.startswith("| arch")]
    # blocks | settled mm, deg | block only mm, deg | final mm, deg | anchor moved mm, turned deg |
    # block tilt, anchor tilt (a turn about the vertical tilts neither)
    assert row[1:] == ["1", "0.0", "0.00", "0.0", "0.00", f"{want_mm:.1f}", "2.00", "0.0", "2.00", "0.00", "0.00"]
    metrics["per_block"][1]["ori_err_deg"] = 1.0
    (sess / "metrics.json").write_text(json.dumps(metrics))
    r = _run("scan_settling.py", str(tmp_path / "study"))
    assert r.returncode == 2 and "recomputed error" in r.stderr and "metrics.json" in r.stderr


def _task_row(stdout: str, task: str) -> list[str]:
    """The cells of ``task``'s row in bench_session.py's side-by-side table."""
    row = next(line for line in stdout.splitlines() if line.startswith(f"| {task} |"))
    return [c.strip() for c in row.strip("|").split("|")]


def test_bench_session_runs_a_reference_commit_beside_this_checkout_and_names_a_bad_one(tmp_path):
    import json

    r = _run("bench_session.py", "--seeds", "1", "--against", "no-such-commit")
    assert r.returncode == 2 and "--against no-such-commit: not a commit" in r.stderr
    out = tmp_path / "rtf.json"
    r = _run("bench_session.py", "--tasks", "snake", "--seeds", "1", "--set", "timeout_s=0.5",
             "--against", "HEAD", "--json", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    cells = _task_row(r.stdout, "snake")
    assert len(cells) == 4 and cells[3] == "0.5 / 0.5"  # both codes ran the same 0.5 s session
    got = json.loads(out.read_text())
    # two passes (cores swapped, or this-ref-ref-this on one core): every session twice per code
    assert len(got["this"]["snake"]) == 2 and len(got["against"]["snake"]) == 2
    assert all(rtf > 0 and sim == 0.5 for rtf, sim in got["this"]["snake"] + got["against"]["snake"])


def test_bench_session_runs_a_setting_beside_the_default_and_names_a_bad_one(tmp_path):
    """``--against-set KEY=VALUE``: this checkout on both sides, the reference side with the override
    (here a shorter timeout, so the two sides' simulated lengths differ as the override says)."""
    import json

    r = _run("bench_session.py", "--seeds", "1", "--against-set", "no-equals-sign")
    assert r.returncode == 2 and "--against-set: expected KEY=VALUE" in r.stderr
    r = _run("bench_session.py", "--seeds", "1", "--against", "HEAD", "--against-set", "timeout_s=1")
    assert r.returncode == 2 and "not both" in r.stderr
    out = tmp_path / "rtf.json"
    r = _run("bench_session.py", "--tasks", "snake", "--seeds", "1", "--set", "timeout_s=0.5",
             "--against-set", "timeout_s=0.25", "--json", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    cells = _task_row(r.stdout, "snake")
    assert cells[3] == "0.5 / 0.2" or cells[3] == "0.5 / 0.3"  # the override took the reference side only
    got = json.loads(out.read_text())
    assert len(got["this"]["snake"]) == 2 and len(got["against"]["snake"]) == 2
    assert all(sim == 0.5 for _r, sim in got["this"]["snake"])
    assert all(sim == 0.25 for _r, sim in got["against"]["snake"])


def test_scan_grasp_offsets_scores_the_grasp_reading_and_the_carry_mean_and_names_bad_input(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_grasp_offsets.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such folder" in r.stderr
    sess = tmp_path / "horse-m3-seed0"
    (sess / "log").mkdir(parents=True)
    (sess / "config.json").write_text(json.dumps({"mode": "m3", "task": "horse", "tracker": {"latency_ticks": 1}}))
    events = [{"tick": 5, "t_s": 0.25, "type": "behavior", "hand": "right", "from": "grasp_object",
               "to": "align_with_surface", "cause": "block grasped on its plane", "block": "b0"},
              {"tick": 40, "t_s": 2.0, "type": "behavior", "hand": "right", "from": "approach_surface",
               "to": "snap_to_surface", "cause": "held block near the table", "block": "b0"}]
    (sess / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    # the hand is still until tick 8, then moves 1 cm a tick; the block hangs 2 cm under it; the
    # tracker reports the block of two rows back (a row logs the robot after its tick), and on the
    # grasp's row it is 3 mm off
    def ee_x(k):
        return 0.01 * max(0, k - 8)
    rows = []
    for k in range(50):
        row = {"tick": k, "right.grasped": "b0" if k >= 5 else ""}
        for pre, z in (("right.ee", 0.2), ("block.b0", 0.18)):
            row.update({f"{pre}.x": ee_x(k), f"{pre}.y": 0.5, f"{pre}.z": z, f"{pre}.qx": 0.0, f"{pre}.qy": 0.0,
                        f"{pre}.qz": 0.0, f"{pre}.qw": 1.0})
        row.update({f"tracked.b0.{a}": row[f"block.b0.{a}"] for a in ("y", "z", "qx", "qy", "qz", "qw")})
        row["tracked.b0.x"] = ee_x(k - 2) + (0.003 if k == 5 else 0.0)
        rows.append(row)
    pq.write_table(pa.Table.from_pylist(rows), sess / "log" / "part-00000.parquet")
    r = _run("scan_grasp_offsets.py", str(sess))
    assert r.returncode == 0, r.stderr
    lines = {ln.split("|")[1].strip(): ln.split("|")[2:] for ln in r.stdout.splitlines() if ln.startswith("| ")}
    assert float(lines["one reading at the grasp"][0]) == 3.0
    assert float(lines["mean over the carry (<= 40)"][0]) == 0.0


def test_bench_scene_graph_compares_with_a_reference_commit_and_names_a_bad_one():
    r = _run("bench_scene_graph.py", "--reps", "1", "--against", "HEAD")
    assert r.returncode == 0, r.stderr
    assert "graphs equal to HEAD's on" in r.stdout and "wall-12" in r.stdout
    n = int(r.stdout.split(" states")[0])
    assert f"equal to HEAD's on {n}" in r.stdout  # every state
    r = _run("bench_scene_graph.py", "--reps", "1", "--against", "no-such-ref")
    assert r.returncode == 2 and "--against no-such-ref" in r.stderr


def test_bench_planner_session_times_the_planning_calls_of_a_short_session_and_names_bad_input():
    r = _run("bench_planner_session.py", "--tasks", "arch", "--seeds", "1", "--timeout", "2")
    assert r.returncode == 0, r.stderr
    row = [ln for ln in r.stdout.splitlines() if ln.startswith("arch ")][-1].split()
    assert row[1] == "0" and row[2] == "40"  # 2 s at 20 Hz: one planning call a tick
    r = _run("bench_planner_session.py", "--ab-budget", "50")
    assert r.returncode == 2 and "--ab-budget: expected EXPANSIONS:VISITS" in r.stderr
    r = _run("bench_ged.py", "--enum-visits", "-1")
    assert r.returncode == 2 and "--enum-visits must be at least 0" in r.stderr
    r = _run("bench_planner_session.py", "--tasks", "no-such-task")
    assert r.returncode == 2 and "unknown task 'no-such-task'" in r.stderr


@pytest.mark.parametrize("order", ["interleaved", "blocked"])
def test_bench_session_alone_times_every_session_and_the_host_probe(tmp_path, order):
    """Alone (no reference), in either order: every task and seed once, each task's row with its
    median probe, and the probe's summary; ``--no-probe`` leaves the probe out."""
    import json

    out = tmp_path / "rtf.json"
    r = _run("bench_session.py", "--tasks", "snake,arch", "--seeds", "2", "--set", "timeout_s=0.5",
             "--order", order, "--json", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(out.read_text())
    assert sorted(got) == ["arch", "snake"]
    assert all(len(rows) == 2 and all(rtf > 0 and sim == 0.5 for rtf, sim in rows) for rows in got.values())
    rows = {line.split()[0]: line.split() for line in r.stdout.splitlines() if line.startswith(("snake ", "arch "))}
    assert float(rows["snake"][-1]) > 0 and float(rows["arch"][-1]) > 0  # the median probe, ms
    assert "host probe:" in r.stdout and "sessions under 10x after a probe at normal speed" in r.stdout
    r = _run("bench_session.py", "--tasks", "snake", "--seeds", "1", "--set", "timeout_s=0.5", "--no-probe")
    assert r.returncode == 0 and "host probe:" not in r.stdout
    r = _run("bench_session.py", "--order", "sideways")
    assert r.returncode == 2 and "--order" in r.stderr


def test_scan_first_knocks_finds_a_hand_made_knock_and_what_the_nearest_hand_did(tmp_path):
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    r = _run("scan_first_knocks.py", str(tmp_path / "nowhere"))
    assert r.returncode == 2 and "nowhere: no such study folder" in r.stderr
    sess = _session_folder(tmp_path, "horse", "m3")
    (sess / "metrics.json").write_text(json.dumps({"success": False, "per_block": [
        {"block": "b0", "goal_node": "body"}]}))
    events = [{"tick": 0, "t_s": 0.0, "type": "operator", "event": "grasp", "hand": "right", "block": "b0",
               "goal": "leg_front"},
              {"tick": 2, "t_s": 0.1, "type": "release", "hand": "right", "block": "b0"}]
    (sess / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    # b0 turns 5 deg on tick 8 (too soon after its release: not counted), then 4 deg on tick 20
    # and 10 deg on tick 25. On tick 20 the left hand, carrying b1, is 10 cm from it; the right,
    # empty, 40 cm.
    yaw = {8: 5, 20: 9, 25: 19}
    n, cols = 30, _tick_columns(30)
    deg = 0.0
    for i in range(n):
        deg = yaw.get(i, deg)
        _put_yawed_block(cols, "b0", 0.075, deg)
        for h, x, beh, held in (("left", 0.1, "approach_surface", "b1"), ("right", -0.4, "free", "")):
            cols[f"{h}.behavior"].append(beh)
            cols[f"{h}.grasped"].append(held)
            for k, v in zip(("ee.x", "ee.y", "ee.z"), (x, 0.5, 0.075), strict=True):
                cols[f"{h}.{k}"].append(v)
    pq.write_table(pa.table(cols), sess / "log" / "part-00000.parquet")
    r = _run("scan_first_knocks.py", str(tmp_path / "study"), "--failed")
    assert r.returncode == 0, r.stderr
    assert "tick 20 (1.00 s), b0 (leg_front) turned 4.0 deg: carrying a block" in r.stdout
    row = _table_row(r.stdout, "M3")  # sessions | snap | carrying | going | let go | free | none
    assert row[1:] == ["1", "0", "1", "0", "0", "0", "0"]
    r = _run("scan_first_knocks.py", str(tmp_path / "study"), "--min-deg", "5")
    assert "tick 25 (1.25 s)" in r.stdout and "turned 10.0 deg" in r.stdout
    (sess / "events.jsonl").write_text("{broken\n")
    r = _run("scan_first_knocks.py", str(tmp_path / "study"))
    assert r.returncode == 2 and "events.jsonl:1: not an event" in r.stderr


def test_scan_creep_shows_the_resting_horse_creep_without_the_anchor_and_names_bad_input():
    pytest.importorskip("pybullet")
    r = _run("scan_creep.py", "--tasks", "horse", "--seconds", "3")
    assert r.returncode == 0, r.stderr
    rows = [line.split("|") for line in r.stdout.splitlines() if line.startswith("| horse |")]
    assert [row[2].strip() for row in rows] == ["default", "tail-side-lie"]
    for row in rows:
        off_turn_max = float(row[4].split("/")[0])
        on_turn_max, on_move_max = float(row[6].split("/")[0]), float(row[7].split("/")[0])
        assert off_turn_max > 0.2 and on_turn_max < 0.01 and on_move_max < 0.01
    r = _run("scan_creep.py", "--tasks", "no-such-task")
    assert r.returncode == 2 and "unknown task 'no-such-task'" in r.stderr
    r = _run("scan_creep.py", "--tasks", "horse", "--set", "behaviors.delta1_m=0.1")
    assert r.returncode == 2 and "only robot.KEY=VALUE" in r.stderr
    r = _run("scan_creep.py", "--tasks", "horse", "--set", "robot.no_such_key=1")
    assert r.returncode == 2 and "no_such_key" in r.stderr


def test_trace_block_contacts_names_a_bad_config_override():
    pytest.importorskip("pybullet")
    r = _run("trace_block_contacts.py", "--task", "arch", "--block", "b0", "--from", "0", "--to", "0",
             "--set", "no_such_key=1")
    assert r.returncode == 2 and "no_such_key" in r.stderr and "unknown field" in r.stderr


def test_probe_ged_layer_dp_bound_holds_on_small_graphs_and_names_bad_input():
    """The probe's programme is a bound: for any prices >= 0 its distance is at most brute force's."""
    import random

    import numpy as np

    sys.path.insert(0, str(ROOT / "benchmarks"))
    sys.path.insert(0, str(ROOT / "tests" / "kernel"))
    from probe_ged_layer_dp import LayerProgramme
    from test_ged import COSTS, _random_graph, brute_force

    below = 0
    for seed in range(40):
        rng = random.Random(seed)
        g1 = _random_graph(rng, rng.randint(1, 4), 0.5, "c")
        g2 = _random_graph(rng, rng.randint(1, 4), 0.4, "g")
        costs = COSTS[seed % len(COSTS)]
        exact = brute_force(g1, g2, costs)
        prog = LayerProgramme(g1, g2, costs)
        for mu in (np.zeros(prog.n), np.array([rng.uniform(0, 3) for _ in range(prog.n)])):
            value, picks = prog.run(mu)
            assert prog.const - value <= exact + 1e-9, (seed, mu)
            assert len(picks) == prog.m and all(0 <= p <= prog.n for p in picks)
        below += prog.const - prog.lagrange(30, prog.const - exact) < exact - 1e-9
    assert below < 40  # the steps reach the answer on some of these small graphs
    r = _run("probe_ged_layer_dp.py", "--states", "25")
    assert r.returncode == 2 and "--states must be between 0 and 19" in r.stderr
    r = _run("probe_ged_layer_dp.py", "--tasks", "no-such-task")
    assert r.returncode == 2 and "unknown task 'no-such-task'" in r.stderr
