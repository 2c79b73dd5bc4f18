"""Configs: layering, overrides, located errors, component params validated by the component."""

from __future__ import annotations

import json

import pytest

from subta.config.loader import load_config, resolve_components
from subta.errors import UserError
from subta.plugins.manager import PluginManager


def test_default_config_resolves():
    rc = load_config(None)
    assert rc.config.task == "horse" and rc.config.robot.type == "pybullet"


def test_extends_and_set(tmp_path):
    (tmp_path / "base.yaml").write_text("task: arch\nseed: 3\ntracker: {type: groundtruth, pos_noise_m: 0.002}\n")
    (tmp_path / "top.yaml").write_text("extends: base.yaml\nseed: 4\ntracker: {latency_ticks: 2}\n")
    rc = load_config(tmp_path / "top.yaml", ["tracker.dropout=0.1", "mode=m2"])
    c = rc.config
    assert (c.task, c.seed, c.mode) == ("arch", 4, "m2")
    assert c.tracker.params() == {"pos_noise_m": 0.002, "latency_ticks": 2, "dropout": 0.1}


def test_unknown_key_located(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\nsede: 3\n")
    with pytest.raises(UserError) as exc:
        load_config(f)
    assert f"{f}:2: field 'sede': unknown field" in str(exc.value)


def test_wrong_type_from_parent_file_located_there(tmp_path):
    (tmp_path / "base.yaml").write_text("task: arch\nrate_hz: fast\n")
    (tmp_path / "top.yaml").write_text("extends: base.yaml\n")
    with pytest.raises(UserError) as exc:
        load_config(tmp_path / "top.yaml")
    assert "base.yaml:2: field 'rate_hz'" in str(exc.value)


def test_unknown_component_in_config(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\ntracker:\n  type: groundtruht\n")
    rc = load_config(f)
    with pytest.raises(UserError) as exc:
        resolve_components(rc, PluginManager())
    msg = str(exc.value)
    assert "unknown tracker 'groundtruht' (available: aruco, groundtruth, pointcloud)" in msg and f"{f}:3" in msg


def test_component_params_checked_by_its_model(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\ntracker:\n  type: groundtruth\n  pos_noise: 0.1\n")
    rc = load_config(f)
    with pytest.raises(UserError) as exc:
        resolve_components(rc, PluginManager())
    assert f"{f}:4: field 'tracker.pos_noise': unknown field" in str(exc.value)


def test_bad_set(cli):
    code, out, err = cli("config", "show", "--set", "seed")
    assert code == 2 and "--set expects path.to.key=value" in err


def test_config_show_and_schema(cli, tmp_path):
    code, out, err = cli("config", "show", "--set", "seed=7")
    assert code == 0 and "seed: 7" in out
    code, out, err = cli("config", "schema", "-o", str(tmp_path))
    assert code == 0
    schema = json.loads((tmp_path / "subta-config.schema.json").read_text())
    assert "task" in schema["properties"] and schema["properties"]["mode"]["enum"] == ["m1", "m2", "m3"]
    task_schema = json.loads((tmp_path / "subta-task.schema.json").read_text())
    assert "goals" in task_schema["required"]


def test_mode_decides_which_support_runs(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\nmode: m1\nbehaviors: {type: snap}\nplanner: {type: ged}\n")
    comps = resolve_components(load_config(f), PluginManager())
    assert "behaviors" not in comps and "planner" not in comps  # M1 is plain teleoperation
    f.write_text("task: arch\nmode: m2\nbehaviors: {type: snap}\nplanner: {type: ged}\n")
    comps = resolve_components(load_config(f), PluginManager())
    assert "behaviors" in comps and "planner" not in comps


def test_mode_without_its_components(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\nmode: m3\n")
    with pytest.raises(UserError) as exc:
        resolve_components(load_config(f), PluginManager())
    msg = str(exc.value)
    assert f"{f}:2: field 'intention': mode m3 needs an 'intention' component" in msg
    assert "mode m3 needs a 'planner' component" in msg


def test_set_type_replaces_the_component_section():
    rc = load_config(None, ["tracker.dropout=0.2", "tracker.type=frozen-example"], {"task": "arch"})
    # the old tracker's params (pos_noise_m, latency_ticks from m1.yaml) are gone; later --set values stay
    assert rc.config.tracker.type == "frozen-example" and rc.config.tracker.params() == {"dropout": 0.2}


def test_a_set_that_makes_a_section_without_a_type_is_named_with_a_hint(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("task: arch\nmode: m1\nseed: 0\n")
    with pytest.raises(UserError) as exc:
        load_config(f, ["behaviors.grasp_clear_fingers=true"])
    msg = str(exc.value)
    # the --set is to blame, not the file's first lines
    assert "--set behaviors.grasp_clear_fingers=true: field 'behaviors.type': required field is missing" in msg
    assert "--set behaviors.type=" in msg and "mode m1 does not run behaviors" in msg


def test_a_study_leaves_support_sets_out_of_modes_that_do_not_run_that_support(tmp_path, capsys):
    from subta.study import StudySpec, _resolve, _unused_sets, run_study

    sets = ("behaviors.grasp_clear_fingers=false", "planner.large_task_max_expansions=7", "robot.friction_anchor=false")
    assert _unused_sets(sets, "m1") == sets[:2]
    assert _unused_sets(sets, "m2") == sets[1:2]
    assert _unused_sets(sets, "m3") == ()
    out = tmp_path / "s"
    m1 = _resolve(None, sets, "arch", "m1", 0, out, ()).config
    assert m1.behaviors is None and m1.robot.params()["friction_anchor"] is False  # the robot's set still applies
    m2 = _resolve(None, sets, "arch", "m2", 0, out, ()).config
    assert m2.behaviors.params()["grasp_clear_fingers"] is False and m2.planner is None
    m3 = _resolve(None, sets, "arch", "m3", 0, out, ()).config
    assert m3.planner.params()["large_task_max_expansions"] == 7
    # the study says so once per mode, before any session runs (a bad task stops it right after)
    with pytest.raises(UserError):
        run_study(StudySpec(("no-such-task",), ("m1", "m2"), (0,), None, sets, out), progress=True)
    err = capsys.readouterr().err
    assert ("m1 runs without behaviors, planner: --set behaviors.grasp_clear_fingers=false "
            "--set planner.large_task_max_expansions=7 left out of its sessions") in err
    assert "m2 runs without planner: --set planner.large_task_max_expansions=7" in err
