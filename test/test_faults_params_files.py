"""Parameter files and parameters a hostile user gives the four nodes at start-up.

Each node runs as a real process (``python -m dwmr_stsmc.ros.<node>_node --ros-args
--params-file ...``) in a domain of the test's own; figures are read from its log, its exit
code and, for the values it took, from its parameter services (``GetParameters`` from the
probe). A misspelt parameter or node name must be warned about, once per name, with the
close match (and refused with ``strict_parameters``); a params file that is missing or not
YAML must be one line and exit 2, not a traceback; an integer for a double is that double,
a bool for a double stays refused in one line.
"""

import re
import time

import pytest
import yaml

from dwmr_stsmc.ros.process.runtime import EXIT_CONFIG

NODES = ["controller", "simulator", "reference", "recorder"]
READY = {"controller": r"\]: ready\b", "simulator": r"\]: ready\b",
         "reference": r"\]: ready\b", "recorder": r"\]: recording to "}
# Parameters each node needs besides the defaults (short reference, a bag in tmp_path).
BASE = {"controller": {}, "simulator": {}, "reference": {"horizon": 5.0},
        "recorder": {"topics": ["odom"]}}
# Misspelt names, and the declared name each is a misspelling of.
MISSPELT = {"controller": {"odom_timout": ("odom_timeout", 0.3), "k_1": ("k1", 2.0)},
            "simulator": {"wheel_radus": ("wheel_radius", 0.2)},
            "reference": {"trajectroy": ("trajectory", "C2")},
            "recorder": {"flush_periode": ("flush_period", 0.2)}}
MISSPELT_NODE = {"controller": "controler", "simulator": "simulater", "reference": "referense",
                 "recorder": "recoder"}
# An integer where the node declares a double, and the double it must read back.
INTEGER_FOR_DOUBLE = {"controller": ("k1", 2), "simulator": ("mass", 100),
                      "reference": ("size", 3), "recorder": ("flush_period", 1)}


def _params(node: str, tmp_path, extra: dict | None = None) -> dict:
    params = dict(BASE[node])
    if node == "recorder":
        params["output"] = str(tmp_path / f"bag_{time.monotonic_ns()}")
    params.update(extra or {})
    return params


def _write(tmp_path, name: str, doc) -> str:
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc, sort_keys=False))
    return str(path)


def _start(ros_run, node: str, params_file: str, *, wait: bool = True):
    """The node with ``params_file`` as its only parameters; waited for if ``wait``."""
    proc = ros_run.nodes.start(node, ros_args=["--params-file", params_file])
    if wait:
        proc.wait_for_log(READY[node], 60.0)
    return proc


def _warnings(text: str) -> list[str]:
    return [ln.split("]: ", 1)[1] for ln in text.splitlines() if ln.startswith("[WARN]")
            and ("unknown parameter" in ln or "params file" in ln)]


def _refusal(proc, timeout: float = 60.0) -> tuple[int, list[str], str]:
    """Exit code, the node's error lines (anything but INFO), the whole log."""
    code = proc.wait(timeout)
    text = proc.log_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("[INFO]")]
    return code, lines, text


@pytest.mark.parametrize("node", NODES, ids=NODES)
def test_every_misspelt_parameter_is_warned_once_with_its_close_match(ros_run, tmp_path, node):
    given = {bad: value for bad, (_, value) in MISSPELT[node].items()}
    path = _write(tmp_path, "p.yaml", {node: {"ros__parameters": _params(node, tmp_path, given)}})
    proc = _start(ros_run, node, path)
    ros_run.probe.spin_for(0.3)
    warned = _warnings(proc.log_text())
    print(f"{node}: {warned}")
    expected = [f"unknown parameter '{bad}' (did you mean '{good}'?): ignored"
                for bad, (good, _) in sorted(MISSPELT[node].items())]
    assert warned == expected
    assert proc.running
    # The misspelt value was not taken: the declared parameter keeps its default.
    goods = [good for good, _ in MISSPELT[node].values()]
    values = ros_run.probe.get_parameters(node, goods)
    assert all(values[g] != v for g, v in MISSPELT[node].values()), values


@pytest.mark.parametrize("node", NODES, ids=NODES)
def test_a_misspelt_node_name_in_the_params_file_is_warned(ros_run, tmp_path, node):
    wrong = MISSPELT_NODE[node]
    path = _write(tmp_path, "p.yaml", {wrong: {"ros__parameters": _params(node, tmp_path)}})
    if node == "recorder":   # it needs its output: given on the command line
        proc = ros_run.nodes.start(node, params=_params(node, tmp_path),
                                   ros_args=["--params-file", path])
        proc.wait_for_log(READY[node], 60.0)
    else:
        proc = _start(ros_run, node, path)
    warned = _warnings(proc.log_text())
    print(f"{node}: {warned}")
    assert warned == [f"params file {path} has no section for /{node} (its sections: {wrong} "
                      f"-- '{wrong}' misspelt?): ignored"]
    assert proc.running


def test_a_launch_wide_params_file_with_a_section_for_the_node_is_not_warned(ros_run, tmp_path):
    doc = {n: {"ros__parameters": _params(n, tmp_path)} for n in NODES}
    doc["/**"] = {"ros__parameters": {"use_sim_time": False}}
    path = _write(tmp_path, "launch.yaml", doc)
    proc = _start(ros_run, "controller", path)
    ros_run.probe.spin_for(0.3)
    assert _warnings(proc.log_text()) == [] and proc.running


STRICT_CASES = {f"{n}-unknown-parameter": (n, "parameter") for n in NODES}
STRICT_CASES.update({f"{n}-misspelt-node": (n, "node") for n in ("controller", "reference")})


@pytest.mark.parametrize("case", list(STRICT_CASES), ids=list(STRICT_CASES))
def test_strict_parameters_refuses_to_start_in_one_line(ros_run, tmp_path, case):
    node, kind = STRICT_CASES[case]
    params = _params(node, tmp_path, {"strict_parameters": True})
    if kind == "parameter":
        params.update({bad: value for bad, (_, value) in MISSPELT[node].items()})
        doc = {node: {"ros__parameters": params}}
    else:
        doc = {MISSPELT_NODE[node]: {"ros__parameters": params}}
    path = _write(tmp_path, "p.yaml", doc)
    # The misspelt section holds strict_parameters too: -p gives it to the node itself.
    proc = ros_run.nodes.start(node, ros_args=["--params-file", path, "-p",
                                               "strict_parameters:=true"])
    t0 = time.monotonic()
    code, lines, text = _refusal(proc)
    print(f"{case}: exit {code} after {time.monotonic() - t0:.2f} s: {lines}")
    assert code == EXIT_CONFIG and len(lines) == 1 and "Traceback" not in text
    assert re.search(rf"\[FATAL\] \[[\d.]+\] \[{node}\]: cannot start: strict_parameters: ",
                     lines[0])
    fragment = ("unknown parameter '" if kind == "parameter"
                else f"has no section for /{node} (its sections: {MISSPELT_NODE[node]}")
    assert fragment in lines[0]
    if node == "recorder":
        assert not any(tmp_path.glob("bag_*")), "a refused recorder created its bag"


BROKEN = {
    "missing": (None, "params file {path}: no such file"),
    "directory": ("<dir>", "params file {path}: is a directory"),
    "unclosed-list": ("{node}:\n  ros__parameters:\n    period: [1\n",
                      "params file {path}: invalid YAML at line 4, column 1: "),
    "tab-indent": ("{node}:\n\tros__parameters: {{}}\n", "params file {path}: invalid YAML at "
                                                        "line 2, column 1: "),
    "rcl-refuses": ("{node}:\n  period: 2.0\n",
                    "params file {path}: Cannot have a value before ros__parameters at line 2"),
}
BROKEN_CASES = [(n, c) for n in NODES for c in BROKEN]


@pytest.mark.parametrize("node, case", BROKEN_CASES, ids=[f"{n}-{c}" for n, c in BROKEN_CASES])
def test_a_broken_or_missing_params_file_is_one_line_and_exit_2(ros_run, tmp_path, node, case):
    content, message = BROKEN[case]
    path = tmp_path / "p.yaml"
    if content == "<dir>":
        path.mkdir()
    elif content is not None:
        path.write_text(content.format(node=node))
    proc = _start(ros_run, node, str(path), wait=False)
    code, lines, text = _refusal(proc)
    print(f"{node} {case}: exit {code}: {lines}")
    assert code == EXIT_CONFIG and len(lines) == 1 and "Traceback" not in text
    assert f"[{node}]: cannot start: {message.format(path=path)}" in lines[0]


@pytest.mark.parametrize("node", NODES, ids=NODES)
def test_an_integer_for_a_double_is_taken_as_that_double(ros_run, tmp_path, node):
    name, value = INTEGER_FOR_DOUBLE[node]
    path = _write(tmp_path, "p.yaml", {node: {"ros__parameters": _params(node, tmp_path,
                                                                          {name: value})}})
    proc = _start(ros_run, node, path)
    got = ros_run.probe.get_parameters(node, [name])[name]
    print(f"{node}: {name}: {value} -> {got!r}")
    assert type(got) is float and got == float(value)
    assert proc.running and _warnings(proc.log_text()) == []


@pytest.mark.parametrize("node", NODES, ids=NODES)
def test_a_bool_for_a_double_is_refused_in_one_line(ros_run, tmp_path, node):
    name, _ = INTEGER_FOR_DOUBLE[node]
    path = _write(tmp_path, "p.yaml", {node: {"ros__parameters": _params(node, tmp_path,
                                                                          {name: True})}})
    proc = _start(ros_run, node, path, wait=False)
    code, lines, text = _refusal(proc)
    print(f"{node}: exit {code}: {lines}")
    assert code == EXIT_CONFIG and len(lines) == 1 and "Traceback" not in text
    assert f"[{node}]: cannot start: parameter {name} must be a double, got true (a bool)" \
        in lines[0]
