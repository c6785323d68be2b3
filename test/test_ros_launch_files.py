"""Launch files, read with ast (no launch package here): they name executables this package
installs (setup.py's entry points) and parameter files that exist."""

import ast
from pathlib import Path

import pytest

from support.paths import ROOT

LAUNCH_FILES = sorted((ROOT / "launch").glob("*.launch.py"))


def _entry_points() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return {ast.literal_eval(e).split("=")[0].strip() for e in value.elts}
    raise AssertionError("no console_scripts in setup.py")


def _node_calls(path: Path) -> list[dict]:
    calls = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "Node":
            kw = {k.arg: k.value for k in node.keywords}
            calls.append({k: v.value for k, v in kw.items() if isinstance(v, ast.Constant)}
                         | {"_remappings": kw.get("remappings")})
    return calls


def _strings(path: Path) -> set[str]:
    return {n.value for n in ast.walk(ast.parse(path.read_text()))
            if isinstance(n, ast.Constant) and isinstance(n.value, str)}


def test_both_launch_files_exist():
    assert [p.name for p in LAUNCH_FILES] == ["robot.launch.py", "sim.launch.py"]


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_defines_generate_launch_description(path):
    tree = ast.parse(path.read_text())
    assert "generate_launch_description" in {n.name for n in tree.body
                                              if isinstance(n, ast.FunctionDef)}


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_own_nodes_are_installed_executables(path):
    ours = [c for c in _node_calls(path) if c.get("package") == "dwmr_stsmc"]
    assert ours
    for call in ours:
        assert call["executable"] in _entry_points(), call


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_parameter_files_exist(path):
    names = {s for s in _strings(path) if s.endswith(".yaml")}
    assert names
    for name in names:
        assert (ROOT / "config" / name).is_file(), name


def test_sim_launch_runs_the_simulator_controller_and_reference():
    executables = {c["executable"] for c in _node_calls(ROOT / "launch" / "sim.launch.py")}
    assert {"simulator", "controller", "reference"} <= executables


def test_robot_launch_remaps_the_controller_onto_the_ros2aria_driver():
    calls = _node_calls(ROOT / "launch" / "robot.launch.py")
    driver = [c for c in calls if c.get("package") == "ros2aria"]
    assert driver and driver[0]["executable"] == "ros2aria"
    (ctrl,) = [c for c in calls if c.get("executable") == "controller"]
    remapped = {ast.literal_eval(t.elts[0]) for t in ctrl["_remappings"].elts}
    assert remapped == {"odom", "cmd_vel"}
    assert "simulator" not in {c.get("executable") for c in calls}


def test_setup_installs_the_launch_and_config_files():
    text = (ROOT / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in text and 'glob("config/*.yaml")' in text
