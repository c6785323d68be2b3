"""Parameter tables and their validation, without a node (dwmr_stsmc.ros.params)."""

import dataclasses

import pytest
import yaml
from rcl_interfaces.msg import ParameterDescriptor

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES, PowerbotParams
from dwmr_stsmc.ros.nodes.follow_logic import FOLLOW_PARAMETERS
from dwmr_stsmc.ros.param_files import (
    load_params_file,
    params_file_sections,
    params_files,
    section_applies,
    unknown_parameters,
    unmatched_params_file,
)
from dwmr_stsmc.ros.params import (
    CONTROLLER_NODE_PARAMETERS,
    RECORDER_NODE_PARAMETERS,
    REFERENCE_NODE_PARAMETERS,
    SIMULATOR_NODE_PARAMETERS,
    controller_config,
    descriptor,
    simulator_tables,
)
from support.paths import ROOT


@pytest.mark.parametrize("name", sorted(PARAMETERS))
def test_every_controller_gain_gets_a_described_ranged_descriptor(name):
    spec = PARAMETERS[name]
    desc = descriptor(name, spec)
    assert isinstance(desc, ParameterDescriptor) and desc.description == spec.description
    if spec.choices:
        assert all(c in desc.additional_constraints for c in spec.choices)
    elif not isinstance(spec.default, bool):
        (rng,) = desc.floating_point_range
        assert (rng.from_value, rng.to_value) == (spec.low, spec.high)


def test_controller_defaults_are_the_cores():
    cfg = controller_config({})
    assert cfg.gain_dict == {name: spec.default for name, spec in PARAMETERS.items()}


@pytest.mark.parametrize("changes, reason", [
    ({"k1": -1.0}, "k1"),
    ({"k3": 0.0}, "k3"),
    ({"a_v": 0.0}, "a_v"),
    ({"k2": 0.0}, "k2 must be non-zero"),
    ({"period": 0.0}, "period"),
    ({"odom_timeout": -0.1}, "odom_timeout"),
    ({"controller": "pid"}, "controller must be one of"),
    ({"feedforward": "yes"}, "feedforward"),
    ({"use_stamped": 1}, "use_stamped must be true or false"),
    ({"nonsense": 1.0}, "unknown parameter"),
], ids=["k1<0", "k3=0", "a_v=0", "k2=0", "period=0", "timeout<0", "kind", "choice", "bool",
        "unknown"])
def test_bad_values_are_refused_with_the_reason(changes, reason):
    with pytest.raises(ConfigError, match=reason):
        controller_config({}).with_values(changes)


@pytest.mark.parametrize("direction, k2, ok", [(1, 5.0, True), (1, -5.0, False),
                                               (-1, -5.0, True), (-1, 5.0, False)],
                         ids=["fwd+", "fwd-", "back-", "back+"])
def test_k2_sign_must_match_the_direction_without_the_sign_rule(direction, k2, ok):
    base = controller_config({"k2_sign_rule": False})
    if ok:
        assert base.with_values({"k2": k2}, direction=direction).gain_dict["k2"] == k2
    else:
        with pytest.raises(ConfigError, match="wrong sign"):
            base.with_values({"k2": k2}, direction=direction)


def test_k2_sign_is_free_with_the_sign_rule():
    assert controller_config({}).with_values({"k2": -5.0}, direction=1).gain_dict["k2"] == -5.0


def test_simulator_physical_defaults_come_from_the_core():
    physical, _ = simulator_tables("nominal")
    assert {k: p.default for k, p in physical.items()} == dataclasses.asdict(PowerbotParams())


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_simulator_uncertainty_defaults_are_the_profiles(profile):
    _, uncertain = simulator_tables(profile)
    assert {k: p.default for k, p in uncertain.items()} == dataclasses.asdict(PROFILES[profile])


@pytest.mark.parametrize("node, table", [
    ("controller", {**CONTROLLER_NODE_PARAMETERS, **PARAMETERS}),
    ("simulator", {**SIMULATOR_NODE_PARAMETERS, **simulator_tables("nominal")[0],
                   **simulator_tables("nominal")[1]}),
    ("reference", {**REFERENCE_NODE_PARAMETERS, **FOLLOW_PARAMETERS}),
    ("recorder", RECORDER_NODE_PARAMETERS),
], ids=["controller", "simulator", "reference", "recorder"])
def test_config_files_name_declared_parameters_of_the_right_type(node, table):
    values = yaml.safe_load((ROOT / "config" / f"{node}.yaml").read_text())[node]["ros__parameters"]
    values.pop("use_sim_time", None)
    unknown = set(values) - set(table)
    assert not unknown, f"config/{node}.yaml names undeclared parameters {unknown}"
    for name, value in values.items():
        default = table[name].default
        assert type(value) is (list if isinstance(default, tuple) else type(default)), (name, value)


@pytest.mark.parametrize("name", sorted(RECORDER_NODE_PARAMETERS))
def test_every_recorder_parameter_is_described_with_its_range_or_choices(name):
    spec = RECORDER_NODE_PARAMETERS[name]
    desc = descriptor(name, spec)
    assert desc.description == spec.description and len(spec.description) > 20
    if spec.choices:
        assert desc.additional_constraints == "one of: " + ", ".join(spec.choices)
    elif isinstance(spec.default, bool) or isinstance(spec.default, (str, tuple)):
        assert not desc.floating_point_range and not desc.integer_range
    elif isinstance(spec.default, int):
        assert desc.integer_range[0].from_value == spec.low
    else:
        assert desc.floating_point_range[0].to_value == spec.high


# --- parameters and params files that do not apply to a node ---------------------------

@pytest.mark.parametrize("given, message", [
    ("odom_timout", "unknown parameter 'odom_timout' (did you mean 'odom_timeout'?)"),
    ("k_1", "unknown parameter 'k_1' (did you mean 'k1'?)"),
    ("zzz", "unknown parameter 'zzz'"),
], ids=["odom_timout", "k_1", "no-close-name"])
def test_unknown_parameter_names_its_closest_declared_one(given, message):
    declared = [*CONTROLLER_NODE_PARAMETERS, *PARAMETERS, "use_sim_time"]
    assert unknown_parameters([given, "k1", "use_sim_time"], declared) == [message]


@pytest.mark.parametrize("argv, files", [
    (["node", "--ros-args", "--params-file", "a.yaml", "-p", "x:=1", "--params-file", "b.yaml"],
     ["a.yaml", "b.yaml"]),
    (["node", "--params-file", "not-ros.yaml", "--ros-args", "-r", "__node:=x"], []),
    (["node", "--ros-args", "--params-file", "a.yaml", "--", "--params-file", "app.yaml"],
     ["a.yaml"]),
], ids=["two", "outside-ros-args", "after-double-dash"])
def test_params_files_are_those_of_the_ros_arguments(argv, files):
    assert params_files(argv) == files


# What rcl applies, checked with rclpy (Node "controller", namespace "" or "/ns"):
RCL_MATCHES = [("controller", "/controller", True), ("/controller", "/controller", True),
               ("/**", "/controller", True), ("/*", "/controller", True),
               ("/**/controller", "/controller", True), ("*", "/controller", True),
               ("**", "/controller", True), ("/ns/controller", "/controller", False),
               ("controler", "/controller", False), ("controller", "/ns/controller", False),
               ("/**", "/ns/controller", True), ("/*", "/ns/controller", False),
               ("ns/controller", "/ns/controller", True), ("/ns/*", "/ns/controller", True),
               ("/*/controller", "/ns/controller", True), ("/ns/**", "/ns/controller", True)]


@pytest.mark.parametrize("section, fqn, applies", RCL_MATCHES,
                         ids=[f"{s}@{f}" for s, f, _ in RCL_MATCHES])
def test_sections_apply_to_a_node_as_rcl_applies_them(section, fqn, applies):
    assert section_applies(section, fqn) is applies


def test_nested_namespace_sections_are_joined():
    doc = {"/robot": {"controller": {"ros__parameters": {"k1": 1.0}}},
           "simulator": {"ros__parameters": {}}}
    assert params_file_sections(doc) == ["/robot/controller", "simulator"]


@pytest.mark.parametrize("doc, message", [
    ({"controler": {"ros__parameters": {"k1": 2.0}}},
     "params file f.yaml has no section for /controller (its sections: controler -- "
     "'controler' misspelt?)"),
    ({"simulator": {"ros__parameters": {}}, "controller": {"ros__parameters": {}}}, None),
    ({"simulator": {"ros__parameters": {}}},
     "params file f.yaml has no section for /controller (its sections: simulator)"),
    ({"/**": {"ros__parameters": {"use_sim_time": True}}}, None),
    (None, "params file f.yaml has no node section with ros__parameters: nothing in it "
           "applies to /controller"),
], ids=["misspelt", "launch-wide", "other-node-only", "wildcard", "empty"])
def test_a_params_file_without_a_section_for_the_node_is_reported(doc, message):
    assert unmatched_params_file("f.yaml", doc, "/controller") == message


@pytest.mark.parametrize("content, fragment", [
    (None, "no such file"),
    ("controller:\n  ros__parameters:\n    k1: [1\n", "invalid YAML at line 4, column 1"),
    ("a: b: c\n", "invalid YAML at line 1, column 5"),
], ids=["missing", "unclosed-list", "bad-mapping"])
def test_a_params_file_that_is_not_yaml_is_one_line(tmp_path, content, fragment):
    path = tmp_path / "p.yaml"
    if content is not None:
        path.write_text(content)
    with pytest.raises(ConfigError, match=fragment) as err:
        load_params_file(str(path))
    assert "\n" not in str(err.value) and str(err.value).startswith(f"params file {path}: ")


def test_controller_config_file_is_a_valid_configuration():
    values = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())
    values = values["controller"]["ros__parameters"]
    values.pop("use_sim_time")
    assert controller_config(values).gain_dict == controller_config({}).gain_dict
