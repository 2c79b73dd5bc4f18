"""`subta study` tables: precision over correct blocks, re-summarising an earlier study."""

from __future__ import annotations

import json
import math

import pytest

from subta.errors import UserError
from subta.study import load_results, precision_rows


def _row(task, mode, blocks, success=True):
    return {"task": task, "mode": mode, "success": success, "progress": 1.0, "per_block": blocks}


def test_precision_counts_only_correct_non_anchor_blocks():
    blocks = [{"anchor": True, "correct": True, "pos_err_m": 0.0, "ori_err_deg": 0.0},
              {"anchor": False, "correct": True, "pos_err_m": 0.004, "ori_err_deg": 1.0},
              {"anchor": False, "correct": True, "pos_err_m": 0.006, "ori_err_deg": 3.0},
              {"anchor": False, "correct": False, "pos_err_m": 0.2, "ori_err_deg": 90.0}]
    rows = precision_rows([_row("arch", "m3", blocks)])
    overall = [r for r in rows if r["task"] == "Overall"][0]
    assert overall["n_blocks"] == 2
    assert overall["pos_err_m"][0] == pytest.approx(0.005)
    assert overall["ori_err_deg"][0] == pytest.approx(2.0)


def test_load_results_reads_per_block_back_and_names_a_corrupt_line(tmp_path):
    sess = tmp_path / "arch-m1-seed0"
    sess.mkdir()
    (sess / "metrics.json").write_text(json.dumps({"per_block": [{"anchor": True}]}))
    good = {"task": "arch", "mode": "m1", "success": False, "progress": 0.5, "output": str(sess)}
    (tmp_path / "results.jsonl").write_text(json.dumps(good) + "\n")
    [r] = load_results(tmp_path)
    assert r["per_block"] == [{"anchor": True}]
    (tmp_path / "results.jsonl").write_text(json.dumps(good) + "\n{not json\n")
    with pytest.raises(UserError) as e:
        load_results(tmp_path)
    assert "results.jsonl:2" in str(e.value)


def test_plot_summary_writes_a_png(tmp_path):
    pytest.importorskip("matplotlib")
    from subta.study import plot_summary

    blocks = [{"anchor": True, "correct": True, "pos_err_m": 0.0, "ori_err_deg": 0.0},
              {"anchor": False, "correct": True, "pos_err_m": 0.01, "ori_err_deg": 2.0}]
    results = [_row("arch", "m1", blocks), _row("arch", "m3", blocks, success=False), _row("snake", "m1", [])]
    for r in results:
        r.update(time_s=30.0, pos_err_m=0.01, ori_err_deg=2.0)
    out = tmp_path / "study.png"
    plot_summary(results, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_overall_over_the_papers_four_tasks_beside_the_overall_over_all():
    from subta.study import PAPER_OVERALL, summarise

    def res(task, pos):
        return {"task": task, "mode": "m1", "success": True, "progress": 1.0, "time_s": 10.0,
                "pos_err_m": pos, "ori_err_deg": 1.0}

    rows = summarise([res("arch", 0.01), res("snake", 0.03), res("horse", 0.5)])
    by = {r["task"]: r for r in rows}
    assert by["Overall"]["n"] == 3
    assert by[PAPER_OVERALL]["n"] == 2
    assert by[PAPER_OVERALL]["pos_err_m"][0] == pytest.approx(0.02)
    # With only the paper's tasks (or none of them) there is no second overall row.
    assert PAPER_OVERALL not in {r["task"] for r in summarise([res("arch", 0.01)])}
    assert PAPER_OVERALL not in {r["task"] for r in summarise([res("horse", 0.01)])}


def test_study_tables_include_the_successful_sessions_only():
    from subta.study import study_markdown

    def res(task, ok, ori):
        return {"task": task, "mode": "m1", "success": ok, "progress": 1.0 if ok else 0.5, "time_s": 10.0,
                "pos_err_m": 0.01, "ori_err_deg": ori, "per_block": []}

    md = study_markdown([res("arch", True, 2.0), res("arch", False, 90.0), res("arch", True, 4.0)])
    head, ok_part = md.split("Successful sessions only:")
    assert "| arch | M1 | 3 |" in head and "32.000" in head  # all sessions: (2 + 90 + 4) / 3
    assert "| arch | M1 | 2 |" in ok_part and "| 3.000 ± " in ok_part  # the successful two: (2 + 4) / 2
    assert "(none)" in study_markdown([res("arch", False, 90.0)])


def test_paper_comparison_over_all_and_over_successful_sessions():
    """The paper's figures beside the study's, over the paper's four tasks only: errors over
    all sessions and over the successful ones, each checked against the 30 % band."""
    from subta.study import PAPER_TABLE3_OVERALL, paper_markdown, paper_rows

    def res(task, ok, ori, pos):
        return {"task": task, "mode": "m1", "success": ok, "progress": 1.0 if ok else 0.5, "time_s": 80.0,
                "pos_err_m": pos, "ori_err_deg": ori, "per_block": []}

    results = [res("arch", True, 5.0, 0.030), res("snake", True, 5.0, 0.036), res("frame", False, 89.0, 0.3),
               res("horse", True, 50.0, 0.5)]  # horse is not one of the paper's tasks
    rows = {r["measure"]: r for r in paper_rows(results)}
    assert rows["ori_err_deg"]["n"] == 3 and rows["ori_err_deg"]["n_ok"] == 2
    assert rows["ori_err_deg"]["paper"] == PAPER_TABLE3_OVERALL["m1"]["ori_err_deg"]
    assert rows["ori_err_deg"]["all"] == pytest.approx(33.0) and rows["ori_err_deg"]["all_within"] is False
    assert rows["ori_err_deg"]["ok"] == pytest.approx(5.0) and rows["ori_err_deg"]["ok_within"] is True
    assert rows["pos_err_m"]["ok"] == pytest.approx(0.033) and rows["pos_err_m"]["ok_within"] is True
    assert rows["success_rate"]["all"] == pytest.approx(2 / 3) and rows["success_rate"]["all_within"] is True
    assert rows["time_s"]["all"] is None and rows["time_s"]["ok"] == pytest.approx(80.0)
    md = paper_markdown(paper_rows(results))
    assert "| M1 | orientation error (deg) | 4.95 | 33.00 (SE 28.00) (outside 30 %) | 5.00 (SE 0.00) (within 30 %) |" in md
    # the standard error of each mean, sd / sqrt(n): ori over all 5, 5, 89 (sd 48.5, n 3); success 1, 1, 0
    assert rows["ori_err_deg"]["all_se"] == pytest.approx(28.0)
    assert rows["success_rate"]["all_se"] == pytest.approx(math.sqrt(1 / 3) / math.sqrt(3))
    assert rows["pos_err_m"]["ok_se"] == pytest.approx(0.003)  # 0.030 and 0.036
    # a mode the paper has no figures for, or a study without the paper's tasks, gives no rows
    assert paper_rows([{**res("arch", True, 1.0, 0.01), "mode": "m9"}]) == []
    assert paper_rows([res("horse", True, 1.0, 0.01)]) == []


def test_summarise_only_seeds_filters_the_sessions(tmp_path, capsys):
    """``subta study --summarise DIR --only-seeds A-B`` tabulates only those seeds' sessions; a bad
    range, a range that matches nothing, or the option without --summarise is exit code 2."""
    from subta.cli.main import main

    lines = [{"task": "arch", "mode": "m1", "seed": s, "success": s < 2, "progress": 1.0 if s < 2 else 0.5,
              "time_s": 10.0, "pos_err_m": 0.01, "ori_err_deg": 1.0, "per_block": []} for s in range(4)]
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines))
    assert main(["study", "--summarise", str(tmp_path), "--only-seeds", "0-1"]) == 0
    out = capsys.readouterr().out
    assert "| arch | M1 | 2 |" in out and "100.0%" in out
    assert main(["study", "--summarise", str(tmp_path), "--only-seeds", "1,3"]) == 0
    out = capsys.readouterr().out
    assert "| arch | M1 | 2 |" in out and "50.0%" in out
    for bad in ("0-x", "5-2", "9"):
        assert main(["study", "--summarise", str(tmp_path), "--only-seeds", bad]) == 2
        assert "--only-seeds" in capsys.readouterr().err
    assert main(["study", "--only-seeds", "0-1", "--output", str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()
