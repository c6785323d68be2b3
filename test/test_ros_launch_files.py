"""Launch files, read with ast (no launch package here): they name executables this package
installs (setup.py's entry points) and parameter files that exist."""

import ast
from pathlib import Path
from types import SimpleNamespace

import pytest

from support.launch_file import robot_launch
from support.paths import ROOT

LAUNCH_FILES = sorted((ROOT / "launch").glob("*.launch.py"))


def _entry_points() -> set[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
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


def test_robot_launch_gives_every_node_the_drivers_topics_and_frames():
    """ros2aria publishes odom in robot_ns + "/odom" -> robot_ns + "/base_link" (with a
    leading slash, which the frame checks ignore): the nodes that read odometry or the
    reference are set to those frames, their topics remapped onto the driver's."""
    launch = robot_launch(robot_ns="r2", record="true")
    assert launch.node("ros2aria")["namespace"] == "r2"
    ctrl, ref, rec = (launch.node(n) for n in ("controller", "reference", "recorder"))
    print({n["name"]: (n["remappings"], {k: v for k, v in n["parameters"].items()
                                          if "frame" in k}) for n in (ctrl, ref, rec)})
    assert ctrl["parameters"]["frame_id"] == ref["parameters"]["frame_id"] == "r2/odom"
    assert ctrl["parameters"]["base_frame_id"] == "r2/base_link"
    assert ctrl["remappings"] == rec["remappings"] == {"odom": "/r2/odom",
                                                         "cmd_vel": "/r2/cmd_vel"}
    assert ref["remappings"] == {"odom": "/r2/odom"}


def test_robot_launch_passes_the_driver_only_parameters_it_declares():
    """ros2aria declares use_sonar, num_of_sonars and use_safety_system, nothing else (a
    port parameter would be ignored); with its safety system on it zeroes every command."""
    params = robot_launch().node("ros2aria")["parameters"]
    assert set(params) <= {"use_sonar", "num_of_sonars", "use_safety_system"}
    assert params["use_safety_system"] is False


@pytest.mark.parametrize("port", ["/dev/ttyUSB0", "/dev/ttyS1"])
def test_robot_launch_refuses_a_port_the_driver_would_not_open(port):
    check = robot_launch().function("refuse_other_port")
    with pytest.raises(RuntimeError) as err:
        check(SimpleNamespace(launch_configurations={"port": port}))
    print(err.value)
    assert str(err.value).startswith(f"port:={port}: ros2aria always opens /dev/ttyS0")
    assert "\n" not in str(err.value)


def test_robot_launch_accepts_the_drivers_own_port():
    launch = robot_launch()
    assert launch.arguments["port"] == "/dev/ttyS0"
    assert launch.function("refuse_other_port")(
        SimpleNamespace(launch_configurations=dict(launch.arguments))) == []


def test_setup_installs_the_launch_and_config_files():
    text = (ROOT / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in text and 'glob("config/*.yaml")' in text
