"""Scenarios are data: built-ins load from files, users' files are validated key by key."""

from __future__ import annotations

import pytest

from sim.config import ConfigError, WorldConfig
from sim.scenario import ScenarioError, apply_overrides, builtin_scenarios, get_scenario


def test_builtins():
    assert builtin_scenarios() == ["default", "groups", "groups-loose", "rushing", "sf", "static"]
    assert get_scenario("default").config == WorldConfig()
    assert get_scenario("rushing").config.humans.rushing_fraction == 0.2
    assert get_scenario("sf").config.humans.policy == "social_force"
    assert get_scenario("groups").config.humans.groups.size_range == (3, 5)
    assert get_scenario("groups-loose").config.humans.groups.size_range == (2, 5)
    for name in builtin_scenarios():
        assert get_scenario(name).description


def test_visible_flag_on_any_scenario():
    s = get_scenario("groups+visible")
    assert s.name == "groups+visible" and s.config.robot.visible
    assert get_scenario("sf", visible=True).config.robot.visible
    assert get_scenario("visible").config == get_scenario("default+visible").config
    assert not get_scenario("default").config.robot.visible


def _written(path, text: str):
    path.write_text(text)
    return path


def test_user_yaml_and_toml(tmp_path):
    yaml_file = tmp_path / "dense.yaml"
    yaml_file.write_text(
        "name: dense\ndescription: many people\nbase: rushing\nhumans:\n  num: 30\nrobot: {visible: true}\n"
    )
    s = get_scenario(str(yaml_file))
    assert s.name == "dense" and s.config.humans.num == 30 and s.config.robot.visible
    assert s.config.humans.rushing_fraction == 0.2  # from the base
    assert get_scenario(str(_written(tmp_path / "fine.yaml", "dt: 1e-1\n"))).config.dt == 0.1
    toml_file = tmp_path / "slow.toml"
    toml_file.write_text('name = "slow"\ndt = 0.1\n[humans]\nv_pref_range = [0.2, 0.4]\n')
    t = get_scenario(str(toml_file))
    assert t.config.dt == 0.1 and t.config.humans.v_pref_range == (0.2, 0.4)


@pytest.mark.parametrize(
    "text, message",
    [
        ("humans: {nmu: 3}", "unknown key 'humans.nmu'"),
        ("colour: red", "unknown key 'colour'"),
        ("humans: {num: 2.5}", "humans.num must be an integer"),
        ("humans: {num: 0}", "humans.num must be an integer >= 1"),
        ("dt: -1", "dt must be a finite number > 0"),
        ("humans: {radius_range: [0.3]}", "humans.radius_range must be a list of 2 numbers"),
        ("robot: {visible: 3}", "robot.visible must be true or false"),
        ("humans: {policy: teleport}", "humans.policy must be one of"),
        ("base: nowhere", "unknown base scenario 'nowhere'"),
        ("- just\n- a list", "must hold a mapping"),
        ("humans: [1, 2", "is not valid YAML"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, text, message):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ScenarioError, match=message.replace("[", r"\[").replace("(", r"\(")) as err:
        get_scenario(str(path))
    assert str(path) in str(err.value)


def test_unknown_scenario_and_missing_file():
    with pytest.raises(ScenarioError, match="unknown scenario 'crowdy'"):
        get_scenario("crowdy")
    with pytest.raises(ScenarioError, match="does not exist"):
        get_scenario("missing.yaml")


def test_apply_overrides_from_python():
    cfg = apply_overrides(WorldConfig(), {"humans": {"num": 5, "groups": {"size_range": [2, 2]}}, "time_limit": 20})
    assert cfg.humans.num == 5 and cfg.humans.groups.size_range == (2, 2) and cfg.max_steps == 80
    with pytest.raises(ConfigError, match="orca.safety_space"):
        apply_overrides(WorldConfig(), {"orca": {"safety_space": -0.1}})
