"""Probe config: the shipped TOML, round trips, overrides and the refusals before anything moves."""
import dataclasses

import pytest

from probe.config import ProbeConfig, Target, default_config_path, load_config


def test_shipped_defaults_equal_the_dataclass_defaults_and_the_issue():
    cfg = load_config()
    assert cfg == ProbeConfig()
    # the defaults issue 5 lists
    assert cfg.approach.standoff_mm == 30.0
    assert cfg.contact.search_speed_mm_s == 5.0 and cfg.contact.threshold_n == 2.0
    assert cfg.load.target_force_n == 10.0
    assert cfg.drag.length_mm == 30.0 and cfg.drag.speed_mm_s == 10.0
    assert cfg.filter.order == 4 and cfg.filter.cutoff_hz == 10.0
    assert cfg.extraction.measurement == "static"
    assert cfg.safety.max_normal_force_n == 40.0 and cfg.safety.ft_stale_s == 0.020
    assert cfg.target.normal == (0.0, 0.0, 1.0)


def test_every_value_has_a_unit_or_is_dimensionless_by_name():
    units = ("_mm", "_mm_s", "_mm_s2", "_n", "_s", "_hz", "_m", "_kg", "_deg", "_rad")
    dimensionless = {"normal", "direction", "order", "measurement", "settle_tolerance", "post_tare", "max_fn_cv",
                     "min_stick_samples", "min_kinetic_samples", "sensor_frame", "pause_gc", "mock_cell", "controller_guard", "rt_priority"}
    for sec in dataclasses.fields(ProbeConfig):
        for f in dataclasses.fields(sec.type if isinstance(sec.type, type) else type(getattr(ProbeConfig(), sec.name))):
            assert f.name in dimensionless or f.name.endswith(units), f"{sec.name}.{f.name} has no unit in its name"


def test_json_round_trip_is_exact_and_overrides_parse_toml_values():
    cfg = ProbeConfig().with_overrides({"filter.cutoff_hz": "7.5", "extraction.measurement": "kinetic",
                                        "drag.direction": "[0.0, 1.0, 0.0]"})
    assert cfg.filter.cutoff_hz == 7.5 and cfg.extraction.measurement == "kinetic"
    assert cfg.drag.direction == (0.0, 1.0, 0.0)
    assert ProbeConfig.from_json(cfg.to_json()) == cfg


@pytest.mark.parametrize("overrides, reason", [
    ({"drag.speed_mm_s": -10.0}, "drag.speed_mm_s must be a positive number"),
    ({"load.target_force_n": 50.0}, "above safety.max_normal_force_n"),
    ({"contact.threshold_n": 12.0}, "contact.threshold_n 12.0 N must be below"),
    ({"extraction.measurement": "peak"}, "'static' or 'kinetic'"),
    ({"filter.order": 0}, "filter.order"),
    ({"safety.control_period_s": 0.05}, "at most half"),
    ({"safety.max_duration_s": 2.0}, "shorter than a nominal probe"),
    ({"drag.direction": [0.0, 0.0, 1.0]}, "parallel to the surface normal"),
])
def test_insane_configs_are_refused_with_the_reason(overrides, reason):
    with pytest.raises(ValueError, match=reason):
        ProbeConfig().with_overrides(overrides).validate()


def test_targets_outside_the_workspace_are_refused():
    cfg = ProbeConfig()
    with pytest.raises(ValueError, match="target .* outside the workspace"):
        cfg.validate(Target((1.5, 0.0, 0.0)))
    with pytest.raises(ValueError, match="end of the drag"):
        cfg.validate(Target((0.89, 0.0, 0.0)))  # 30 mm drag along +x leaves the box
    with pytest.raises(ValueError, match="deepest contact search point"):
        cfg.validate(Target((0.4, 0.0, -0.095)))
    assert cfg.validate(Target((0.4, 0.1, 0.0))).point_m == (0.4, 0.1, 0.0)


@pytest.mark.parametrize("text, match", [
    ("[load]\ntarget_force = 10\n", "unknown key 'target_force' in \\[load\\]"),
    ("[loud]\n", "unknown section \\[loud\\]"),
    ("[load\n", "not valid TOML"),
    ('[load]\ntarget_force_n = "ten"\n', "must be a number"),
])
def test_bad_config_files(tmp_path, text, match):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_config(p)


def test_the_default_config_file():
    assert default_config_path().name == "probe_default.toml"


def test_target_normal_is_normalised_and_zero_refused():
    assert Target((0, 0, 0), (0, 0, 2)).normal == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="zero vector"):
        Target((0, 0, 0), (0, 0, 0))
