"""Parameter tables and their validation, without a node (dwmr_stsmc.ros.params)."""

import dataclasses

import pytest
import yaml
from rcl_interfaces.msg import ParameterDescriptor

from dwmr_stsmc.core.controllers import PARAMETERS
from dwmr_stsmc.core.errors import ConfigError
from dwmr_stsmc.core.plant import PROFILES, PowerbotParams
from dwmr_stsmc.ros.params import (CONTROLLER_NODE_PARAMETERS, REFERENCE_NODE_PARAMETERS,
                                   SIMULATOR_NODE_PARAMETERS, controller_config, descriptor,
                                   simulator_tables)

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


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
    ("reference", REFERENCE_NODE_PARAMETERS),
], ids=["controller", "simulator", "reference"])
def test_config_files_name_declared_parameters_of_the_right_type(node, table):
    values = yaml.safe_load((ROOT / "config" / f"{node}.yaml").read_text())[node]["ros__parameters"]
    values.pop("use_sim_time", None)
    unknown = set(values) - set(table)
    assert not unknown, f"config/{node}.yaml names undeclared parameters {unknown}"
    for name, value in values.items():
        assert type(value) is type(table[name].default), (name, value)


def test_controller_config_file_is_a_valid_configuration():
    values = yaml.safe_load((ROOT / "config" / "controller.yaml").read_text())
    values = values["controller"]["ros__parameters"]
    values.pop("use_sim_time")
    assert controller_config(values).gain_dict == controller_config({}).gain_dict
