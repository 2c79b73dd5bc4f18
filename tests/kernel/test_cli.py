from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_tasks_list(cli):
    code, out, _ = cli("tasks", "list")
    assert code == 0
    assert "horse" in out and "arch" in out.split("horse")[1].splitlines()[0]


def test_tasks_show(cli):
    code, out, _ = cli("tasks", "show", "horse")
    assert code == 0
    # The edge from a leg to the body it carries, with its Table I attributes spelled out.
    row = next(line for line in out.splitlines() if line.split()[:2] == ["leg_front", "body"])
    assert row.split()[2:] == ["parent", "[2,", "1,", "3,", "0]", "lie", "parallel", "right", "-"]


def test_tasks_show_unknown(cli):
    code, _, err = cli("tasks", "show", "hrose")
    assert code == 2 and "unknown task 'hrose' (available:" in err


def test_tasks_validate_all(cli):
    files = sorted(str(p) for p in (ROOT / "tasks").glob("*.yaml"))
    code, out, _ = cli("tasks", "validate", *files)
    assert code == 0 and out.count("ok ") == len(files)


def test_tasks_render(cli, tmp_path):
    out_png = tmp_path / "horse.png"
    code, _, _ = cli("tasks", "render", "horse", "-o", str(out_png))
    assert code == 0 and out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_user_tasks_dir(cli, tmp_path):
    (tmp_path / "mine.yaml").write_text((ROOT / "tasks" / "arch.yaml").read_text().replace("name: arch", "name: mine"))
    code, out, _ = cli("--tasks-dir", str(tmp_path), "tasks", "list")
    assert code == 0 and "mine" in out


def test_missing_tasks_dir(cli, tmp_path):
    code, _, err = cli("--tasks-dir", str(tmp_path / "nope"), "tasks", "list")
    assert code == 2 and "tasks folder not found" in err


def test_plugins_list(cli):
    code, out, _ = cli("plugins", "list", "-v")
    assert code == 0 and "tracker:groundtruth" in out and "operator:replay" in out


def test_bad_argument_exit_code(cli):
    import pytest

    with pytest.raises(SystemExit) as exc:
        cli("run", "--mode", "m9")
    assert exc.value.code == 2


def test_config_reference_is_up_to_date(cli):
    """docs/configs.md is generated from the models; regenerate it when a key changes."""
    code, out, _ = cli("config", "reference")
    assert code == 0
    assert out == (ROOT / "docs" / "configs.md").read_text(), \
        "docs/configs.md is stale: run `subta config reference -o docs/configs.md`"


def test_the_run_summary_breaks_a_session_down_by_block_and_names_what_went_wrong():
    from subta.cli.main import session_breakdown

    m = {"n_goal": 3, "n_correct": 1, "goal": "main",
         "per_block": [{"block": "b1", "goal_node": "leg", "pos_err_m": 0.0, "ori_err_deg": 0.0, "anchor": True,
                        "correct": True},
                       {"block": "b0", "goal_node": "top", "pos_err_m": 0.0512, "ori_err_deg": 20.04, "anchor": False,
                        "correct": False}],
         "knocked": [{"block": "b1", "t_s": 3.0}, {"block": "b0", "t_s": 4.0}, {"block": "b1", "t_s": 5.0}],
         "lost_blocks": []}
    events = [{"type": "operator", "event": "repair"}, {"type": "operator", "event": "repair"},
              {"type": "operator", "event": "placement_failed"}, {"type": "operator", "event": "grasp"},
              {"type": "behavior", "event": "repair"}]
    lines = session_breakdown(m, events)
    assert lines[0] == "blocks: 1 of 3 correctly placed (goal variant main)"
    assert "b1 -> leg" in lines[1] and "anchor" in lines[1]
    assert "b0 -> top" in lines[2] and "0.051 m" in lines[2] and "20.0 deg" in lines[2] and "not correct" in lines[2]
    assert lines[3] == "  1 goal block not placed"
    assert lines[4] == "knocked 3 times (b1 2, b0 1); lost off the table: 0"
    assert lines[5] == "operator: 2 repairs, 1 failed placement"  # only the operator's own events count
    # a clean session: the blocks, nothing else
    clean = session_breakdown({"n_goal": 1, "n_correct": 1, "per_block": [m["per_block"][0]]}, [])
    assert clean == ["blocks: 1 of 1 correctly placed", "      b1 -> leg          anchor (defines the frame)"]
