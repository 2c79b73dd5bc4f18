"""The plugin system: discovery, registry, failure reports, unknown components."""

from __future__ import annotations

import os
import subprocess
import sys
import types
from pathlib import Path

import pytest

from subta.errors import UserError
from subta.plugins import hookimpl
from subta.plugins.manager import PluginManager

ROOT = Path(__file__).resolve().parents[2]


def _plugin(**hooks):
    mod = types.ModuleType("inline_plugin")
    for name, fn in hooks.items():
        setattr(mod, name, hookimpl(fn))
    return mod


def test_builtins_discovered_by_entry_point():
    pm = PluginManager()
    names = {p.name for p in pm.plugins}
    assert {"trackers", "operators"} <= names
    assert "groundtruth" in pm.components["tracker"]
    assert "replay" in pm.components["operator"]


def test_autoload_off(monkeypatch):
    monkeypatch.setenv("SUBTA_DISABLE_PLUGIN_AUTOLOAD", "1")
    pm = PluginManager()
    assert pm.plugins == [] and pm.components["tracker"] == {}


def test_misspelled_hook_fails_loudly_and_others_keep_working():
    good = _plugin(subta_register_components=lambda register: register("planner", "greedy", object))
    bad = _plugin(subta_regster_components=lambda register: None)
    pm = PluginManager(autoload=False)
    pm.add(bad, name="bad", distribution="bad-dist 1.0")
    pm.add(good, name="good", distribution="good-dist 1.0")
    assert [f.name for f in pm.failures] == ["bad"]
    assert "subta_regster_components" in pm.failures[0].reason
    assert pm.failures[0].distribution == "bad-dist 1.0"
    assert "greedy" in pm.components["planner"]


def test_registration_error_is_reported():
    def boom(register):
        raise RuntimeError("no license file")

    pm = PluginManager(autoload=False)
    pm.add(_plugin(subta_register_components=boom), name="boom", distribution="x 0")
    assert "no license file" in pm.failures[0].reason


def test_unknown_component_message():
    pm = PluginManager(autoload=False)
    pm.add(_plugin(subta_register_components=lambda register: [register("planner", n, object) for n in ("ged", "greedy")]),
           name="p", distribution="p 0")
    with pytest.raises(UserError) as exc:
        pm.component("planner", "gedd")
    assert "unknown planner 'gedd' (available: ged, greedy)" in str(exc.value)


def test_example_third_party_plugin_installs_and_is_discovered(tmp_path):
    """The docs' example plugin, pip-installed as a user would, is found by its entry point."""
    site = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                        "--target", str(site), str(ROOT / "examples" / "subta-example-plugin")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-m", "subta.cli.main", "plugins", "list"], capture_output=True, text=True,
                       env=env)
    assert r.returncode == 0, r.stderr
    assert "example" in r.stdout and "subta-example-plugin 0.1.0" in r.stdout and "tracker:frozen" in r.stdout
    r = subprocess.run([sys.executable, "-m", "subta.cli.main", "tasks", "show", "gate"], capture_output=True,
                       text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert "post_a" in r.stdout


def test_import_subta_is_light():
    code = ("import sys, subta, subta.plugins.manager, subta.tasks.library, subta.config.loader, "
            "subta.session.runner, subta.cli.main\n"
            "heavy = [m for m in ('torch', 'pybullet', 'open3d', 'cv2', 'rerun') if m in sys.modules]\n"
            "print(heavy)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_listing_plugins_stays_light():
    code = ("import sys\nfrom subta.plugins.manager import PluginManager\nPluginManager()\n"
            "print([m for m in ('torch', 'pybullet', 'open3d', 'cv2', 'rerun') if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert r.stdout.strip() == "[]"


def test_every_hook_is_documented():
    from subta.plugins import hookspecs

    names = [n for n in dir(hookspecs) if n.startswith("subta_")]
    assert names, "no hooks found"
    doc = (ROOT / "docs" / "plugins.md").read_text()
    for n in names:
        assert f"`{n}(" in doc, f"hook {n} is not documented in docs/plugins.md"
