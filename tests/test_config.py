"""Configuration: defaults are the paper's §5; bad values are rejected naming the field."""
import pytest
import yaml

from rvd.params.scenario import ConfigError, ScenarioConfig, load_scenario, unflatten


def test_defaults_are_the_paper_scenario():
    c = ScenarioConfig()
    assert c.spacecraft.mass_kg == 60.0 and c.estimate.mass_kg == 52.0
    assert c.controller.gain_diagonals()[1].tolist() == [1.25] * 3 + [5.0] * 3
    assert (c.network.nodes == 200 and c.network.gamma1_per_node()[99] == 0.01
            and c.network.gamma1_per_node()[100] == 0.1)
    assert c.timing.control_period_s == 0.1 and c.timing.plant_step_s == 0.01 and c.timing.duration_s == 200.0


def test_yaml_round_trip(tmp_path):
    c = ScenarioConfig().with_overrides(controller={"gains": "30", "variant": "nn"}, timing={"duration_s": 50.0})
    p = tmp_path / "s.yaml"
    p.write_text(c.to_yaml())
    assert load_scenario(p) == c
    assert ScenarioConfig.from_dict(unflatten(c.flat_parameters())) == c


def test_node_sections_override_the_wildcard(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"scenario": {"orbit": {"eccentricity": 0.1}}}},
                                 "plant_sim": {"ros__parameters": {"scenario.orbit.eccentricity": 0.2, "mode": "x"}}}))
    assert load_scenario(p).orbit.eccentricity == 0.2


@pytest.mark.parametrize("section,values,field", [
    ("spacecraft", {"mass_kg": -1.0}, "scenario.spacecraft.mass_kg"),
    ("spacecraft", {"inertia_kgm2": [1.0, -2.0, 3.0]}, "scenario.spacecraft.inertia_kgm2"),
    ("spacecraft", {"inertia_kgm2": [1.0, 2.0]}, "scenario.spacecraft.inertia_kgm2"),
    ("estimate", {"inertia_kgm2": [1, 2, 0, 0, 1, 0, 0, 0, 1]}, "scenario.estimate.inertia_kgm2"),
    ("controller", {"K1": [0.1, 0.1, 0.1, 5.0, 5.0, -5.0]}, "scenario.controller.K1"),
    ("controller", {"variant": "pid"}, "scenario.controller.variant"),
    ("controller", {"gains": "31"}, "scenario.controller.gains"),
    ("initial_state", {"r_m": [1.0, 2.0]}, "scenario.initial_state.r_m"),
    ("initial_state", {"r_m": [1.0, float("nan"), 2.0]}, "scenario.initial_state.r_m"),
    ("network", {"nodes": 7}, "scenario.network.gamma1"),
    ("network", {"spread_factor": "wide"}, "scenario.network.spread_factor"),
    ("network", {"nodez": 200}, "scenario.network.nodez"),
    ("timing", {"control_period_s": 0.015}, "scenario.timing.control_period_s"),
    ("switching", {"r_m": [15.0, 5.0]}, "scenario.switching.r_m"),
    ("orbit", {"eccentricity": 1.2}, "scenario.orbit.eccentricity"),
])
def test_invalid_values_name_the_field(section, values, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        load_scenario(None, **{section: values})


def test_unknown_section_is_rejected():
    with pytest.raises(ConfigError, match=r"scenario\.orbitt"):
        ScenarioConfig.from_dict({"orbitt": {}})


def test_malformed_yaml_is_rejected(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("/**: [unclosed")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(p)


def test_a_yaml_file_read_again_is_parsed_again_only_when_it_changed(tmp_path):
    """rvd.base.yamlio.load keeps the last files it parsed: the same bytes give the same data (a copy the
    caller may change), a rewritten file is read again, whatever its size."""
    import os

    from rvd.base import yamlio
    f = tmp_path / "a.yaml"
    f.write_text("a: {b: 1}\n")
    first = yamlio.load(f)
    first["a"]["b"] = 99                                  # the caller's copy
    assert yamlio.load(f) == {"a": {"b": 1}}
    f.write_text("a: {b: 2}\n")                           # the same size, another content, maybe the same mtime
    assert yamlio.load(f) == {"a": {"b": 2}}
    st = os.stat(f)
    f.write_text("a: {b: 3}\n")
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))      # even its time stamp put back: its bytes tell
    assert yamlio.load(f) == {"a": {"b": 3}}
    f.write_bytes(b"#" * (yamlio.MAX_BYTES + 1))
    with pytest.raises(yamlio.YamlError, match="too large"):
        yamlio.load(f)
    f.write_text("a: [")                                  # broken now: refused, not the cached value
    with pytest.raises(yamlio.YamlError):
        yamlio.load(f)
