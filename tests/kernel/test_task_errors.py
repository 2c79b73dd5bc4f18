"""Bad task files get a message with file:line, field and a hint, and exit code 2."""

from __future__ import annotations

import textwrap

import pytest

from subta.errors import UserError
from subta.tasks.library import load_task

GOOD_HEAD = """\
schema_version: 1
name: t
goals:
  - blocks:
"""


def _load(tmp_path, text):
    f = tmp_path / "t.yaml"
    f.write_text(textwrap.dedent(text))
    with pytest.raises(UserError) as exc:
        load_task(f)
    return str(exc.value), f


def test_yaml_syntax_error(tmp_path):
    msg, f = _load(tmp_path, "schema_version: 1\nname: [t\ngoals: []\n")
    assert f"{f}:3" in msg and "YAML syntax error" in msg


def test_unknown_field(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: lie, colour: red}\n")
    assert f"{f}:5" in msg
    assert "field 'goals.0.blocks.0.colour': unknown field" in msg
    assert "hint:" in msg


def test_wrong_type(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: lie}\n"
                   "      - {id: b, orientation: lie, beside: a, side: right, gap_m: wide}\n")
    assert f"{f}:6" in msg and "field 'goals.0.blocks.1.gap_m'" in msg and "'wide'" in msg


def test_bad_literal(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: upright}\n")
    assert "goals.0.blocks.0.orientation" in msg and "'stand', 'lie' or 'side-lie'" in msg


def test_block_on_missing_block(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: lie}\n"
                   "      - {id: b, orientation: lie, rests_on: ghost}\n")
    assert f"{f}:6" in msg
    assert "refers to 'ghost', which is not defined before it" in msg
    assert "goals.0.blocks.1.rests_on" in msg


def test_two_blocks_in_one_place(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: lie}\n"
                   "      - {id: b, orientation: lie, beside: a, side: right, offset_m: 0.0}\n")
    assert "would occupy the same space" in msg and f"{f}:6" in msg


def test_contradictory_relation(tmp_path):
    # 'left' of a parent that is shorter than the child along its axis, pushed past it: h disagrees.
    msg, f = _load(tmp_path, GOOD_HEAD + "      - {id: a, orientation: lie}\n"
                   "      - {id: b, orientation: lie, rests_on: a, at: left, offset_m: 0.2}\n")
    assert "does not rest on 'a'" in msg


def test_empty_goal(tmp_path):
    msg, f = _load(tmp_path, GOOD_HEAD.replace("  - blocks:\n", "  - blocks: []\n"))
    assert "the goal has no blocks" in msg and "goals.0.blocks" in msg and f"{f}:4" in msg


def test_no_goals(tmp_path):
    msg, f = _load(tmp_path, "schema_version: 1\nname: t\ngoals: []\n")
    assert "the task has no goals" in msg and f"{f}:3" in msg


def test_block_dimensions_must_be_distinct(tmp_path):
    msg, _ = _load(tmp_path, "schema_version: 1\nname: t\nblock: {size_m: [0.1, 0.1, 0.03]}\n"
                   "goals:\n  - blocks:\n      - {id: a, orientation: lie}\n")
    assert "block.size_m" in msg and "distinct" in msg


def test_cli_validate_exit_code(tmp_path, cli):
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD_HEAD + "      - {id: a, orientation: lie, colour: red}\n")
    code, out, err = cli("tasks", "validate", str(bad))
    assert code == 2
    assert "unknown field" in err and "Traceback" not in err
