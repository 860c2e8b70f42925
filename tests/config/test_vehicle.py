import pytest

from inspectfly_logs.config.params import Vehicle, vehicle_from_dict
from inspectfly_logs.config.vehicle import find_vehicle_file, load_vehicle, resolve_vehicle, vehicle_to_toml
from inspectfly_logs.errors import UsageError


def test_defaults_are_the_contract_and_mass_has_none():
    v = Vehicle()
    assert v.vehicle.mass_kg is None
    assert v.vehicle.tool_stiffness_n_per_m == 5e4
    assert v.controller.rate_hz == 500 and v.controller.impact_gain == 0.2
    assert v.allocation.cant_angle_deg == 25.0


def test_round_trip_through_toml(tmp_path):
    v = vehicle_from_dict({"vehicle": {"mass_kg": 3.1}, "controller": {"kp_force": 0.3}}, "x")
    path = tmp_path / "v.toml"
    path.write_text(vehicle_to_toml(v))
    back = load_vehicle(path)
    assert back.vehicle == v.vehicle and back.controller == v.controller and back.allocation == v.allocation


@pytest.mark.parametrize("data,match", [
    ({"vehicle": {"mass_kg": 2.5, "colour": "red"}}, "vehicle.colour"),
    ({"wings": {}}, r"\[wings\]"),
    ({"vehicle": {"mass_kg": -1.0}}, "mass_kg"),
    ({"vehicle": {"mass_kg": "heavy"}}, "mass_kg"),
    ({"vehicle": {"inertia_kg_m2": [1, 2]}}, "inertia"),
    ({"controller": {"hits_per_approach": 1.5}}, "whole number"),
    ({"controller": {"force_on_n": 0.3, "force_off_n": 0.4}}, "force_off_n"),
])
def test_bad_files_name_the_key(data, match):
    with pytest.raises(UsageError, match=match):
        vehicle_from_dict(data, "test")


def test_broken_toml_is_a_usage_error(tmp_path):
    path = tmp_path / "v.toml"
    path.write_text("[vehicle\nmass_kg = ")
    with pytest.raises(UsageError, match="bad vehicle file"):
        load_vehicle(path)


def test_discovery_order_and_flags_win(tmp_path):
    log = tmp_path / "flight.csv"
    log.write_text("t,force_n\n0,0\n")
    assert find_vehicle_file(log) is None
    (tmp_path / "vehicle.toml").write_text("[vehicle]\nmass_kg = 2.0\n")
    assert find_vehicle_file(log) == tmp_path / "vehicle.toml"
    (tmp_path / "flight.vehicle.toml").write_text("[vehicle]\nmass_kg = 3.0\n")
    assert find_vehicle_file(log) == tmp_path / "flight.vehicle.toml"
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "vehicle.toml").write_text("[vehicle]\nmass_kg = 4.0\n")
    assert find_vehicle_file(bag) == bag / "vehicle.toml"
    v = resolve_vehicle(log, None, mass_kg=2.7)
    assert v.vehicle.mass_kg == 2.7 and "flags" in v.source
