"""`inspectfly analyze` and `materials` through the real entry point; the JSON report
validated key by key against the contract."""

from __future__ import annotations

import json

import pytest
from conftest import FIXTURES

REPORT_KEYS = {"schema_version", "source", "vehicle", "signals", "phases", "impacts", "surface", "contacts",
               "contact", "warnings"}
SOURCE_KEYS = {"path", "format", "start_time_ns", "duration_s"}
VEHICLE_KEYS = {"mass_kg", "tool_stiffness_n_per_m", "from"}
SIGNAL_KEYS = {"selector", "rate_hz", "reason"}
PHASE_KEYS = {"phase", "t_start", "t_end"}
IMPACT_KEYS = {"t_onset", "t_separation", "duration_s", "approach_velocity_mps", "rebound_velocity_mps", "cor",
               "cor_surface", "peak_force_n", "contact_stiffness_n_per_m", "surface_stiffness_n_per_m",
               "surface_stiffness_lower_n_per_m", "paper_energy_index_j", "bounces"}
SURFACE_KEYS = {"material", "confidence", "cor_surface", "surface_stiffness_n_per_m"}
CONTACT_KEYS = {"t_start", "t_end", "duration_s", "mean_force_n", "force_error_rms_n", "noise_floor_n",
                "time_to_steady_s", "losses_of_contact"}
NUMBER = (int, float)


def _json(cli, *args):
    result = cli("analyze", *args, "--format", "json")
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)  # stdout holds the JSON only


def _check_impact(imp, with_bounces=True):
    assert IMPACT_KEYS - ({"bounces"} if not with_bounces else set()) <= set(imp)
    for key in IMPACT_KEYS - {"bounces"}:
        assert imp[key] is None or isinstance(imp[key], NUMBER), key
        if imp[key] is None and key not in ("surface_stiffness_lower_n_per_m", "t_separation", "duration_s",
                                            "paper_energy_index_j"):
            assert imp.get(f"{key}_reason"), f"{key} is null without a reason"
    assert imp["approach_velocity_mps"] is None or imp["approach_velocity_mps"] > 0
    assert imp["rebound_velocity_mps"] is None or imp["rebound_velocity_mps"] < 0
    for key in ("cor", "cor_surface", "contact_stiffness_n_per_m"):
        if imp[key] is not None:
            lo, hi = imp[f"{key}_ci"]
            assert lo <= imp[key] <= hi
            assert imp[f"{key}_method"]
    if with_bounces:
        for b in imp["bounces"]:
            _check_impact(b, with_bounces=False)


def _check_report(rep):
    assert REPORT_KEYS <= set(rep)
    assert rep["schema_version"] == "1"
    assert SOURCE_KEYS <= set(rep["source"])
    assert rep["source"]["start_time_ns"] is None  # a CSV has relative times only
    assert VEHICLE_KEYS <= set(rep["vehicle"])
    assert {"force", "velocity"} <= set(rep["signals"])
    for sig in rep["signals"].values():
        assert SIGNAL_KEYS <= set(sig)
    assert rep["phases"] and all(PHASE_KEYS <= set(p) for p in rep["phases"])
    assert all(p["phase"] in {"free", "approach", "impact", "contact", "retreat"} for p in rep["phases"])
    starts = [p["t_start"] for p in rep["phases"]]
    assert starts == sorted(starts)
    for imp in rep["impacts"]:
        _check_impact(imp)
    assert SURFACE_KEYS <= set(rep["surface"])
    for c in rep["contacts"]:
        assert CONTACT_KEYS <= set(c)
    if rep["contacts"]:
        assert CONTACT_KEYS <= set(rep["contact"])
    else:
        assert rep["contact"] is None
    assert isinstance(rep["warnings"], list) and all(isinstance(w, str) for w in rep["warnings"])


def test_bouncing_fixture_report(cli):
    rep = _json(cli, str(FIXTURES / "wood_bounce.csv"))
    _check_report(rep)
    truth = json.loads((FIXTURES / "wood_bounce.truth.json").read_text())
    assert len(rep["impacts"]) == len(truth["impacts"])
    assert rep["impacts"][0]["cor"] == pytest.approx(truth["impacts"][0]["cor"], abs=0.02)
    assert rep["surface"]["material"] == "wood"
    assert rep["vehicle"]["from"].endswith("wood_bounce.vehicle.toml")
    assert rep["vehicle"]["mass_kg"] == 2.5


def test_contact_fixture_report(cli):
    rep = _json(cli, str(FIXTURES / "cardboard_contact.csv"))
    _check_report(rep)
    assert len(rep["contacts"]) == 1
    assert rep["contact"]["duration_s"] == pytest.approx(rep["contacts"][0]["duration_s"])
    held = [i for i in rep["impacts"] if i["cor"] is None]
    assert held and "stayed in contact" in held[0]["cor_reason"]
    assert rep["surface"]["material"] == "cardboard"


def test_text_markdown_and_out_dir(cli, tmp_path):
    out = tmp_path / "rep"
    text = cli("analyze", str(FIXTURES / "wood_multi.csv"), "--out", str(out))
    assert text.returncode == 0, text.stderr
    assert "impacts" in text.stdout and "surface  wood" in text.stdout
    assert sorted(p.name for p in out.iterdir()) == ["figures", "impacts.csv", "report.json", "report.md"]
    _check_report(json.loads((out / "report.json").read_text()))
    rows = (out / "impacts.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 4  # a header and one row per pulse
    md = cli("analyze", str(FIXTURES / "wood_multi.csv"), "--format", "markdown")
    assert md.stdout.startswith("# inspectfly report") and "| impact |" in md.stdout


def test_mass_from_flags_and_no_mass_exits_2(cli, tmp_path):
    log = tmp_path / "flight.csv"
    log.write_bytes((FIXTURES / "wood_bounce.csv").read_bytes())
    result = cli("analyze", str(log))
    assert result.returncode == 2 and "no vehicle mass" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    rep = _json(cli, str(log), "--mass", "2.5")
    assert rep["vehicle"]["from"] == "flags" and rep["impacts"]


def test_missing_force_exits_4_before_asking_for_mass(cli, tmp_path):
    log = tmp_path / "other.csv"
    log.write_text("time,a\n0,1\n0.1,2\n")
    result = cli("analyze", str(log))
    assert result.returncode == 4 and "no force signal" in result.stderr


def test_no_impact_exits_0_with_a_warning(cli, tmp_path):
    out = tmp_path / "far.csv"
    sim = cli("sim", "--out", str(out), "--set", "surface.distance_m=5", "--set", "flight.max_duration_s=3")
    assert sim.returncode == 0, sim.stderr
    rep = _json(cli, str(out))
    _check_report(rep)
    assert rep["impacts"] == [] and "no impact was found in the log" in rep["warnings"]


def test_user_materials_and_listing(cli, tmp_path):
    lib = tmp_path / "lib.toml"
    lib.write_text('[materials.plank]\nsurface_stiffness_n_per_m = [1e5, 1e8]\ncor_surface = [0.5, 0.9]\n')
    rep = _json(cli, str(FIXTURES / "wood_bounce.csv"), "--materials", str(lib))
    assert rep["surface"]["material"] == "plank"
    listing = cli("materials")
    assert listing.returncode == 0 and "cardboard" in listing.stdout
    assert "plank" in cli("materials", "--materials", str(lib)).stdout


def test_bad_option_values_exit_2(cli):
    result = cli("analyze", str(FIXTURES / "wood_bounce.csv"), "--bounce-gap", "-1")
    assert result.returncode == 2


def test_outputs_never_write_into_the_log(cli, tmp_path):
    import shutil

    bag = tmp_path / "bag"
    shutil.copytree(FIXTURES / "wood_bounce_ros2", bag)
    before = sorted(p.name for p in bag.iterdir())
    for args in (["analyze", str(bag), "--out", str(bag)], ["analyze", str(bag), "--out", str(bag / "rep")],
                 ["analyze", str(bag), "--rerun", str(bag / "x.rrd")], ["view", str(bag), "--save", str(bag / "v.rrd")],
                 ["replay", str(bag), "--out", str(bag)]):
        result = cli(*args, "--mass", "2.5")
        assert result.returncode == 2, (args, result.stderr)
        assert "into the log" in result.stderr
    assert sorted(p.name for p in bag.iterdir()) == before


@pytest.fixture(scope="module")
def reversed_flight(tmp_path_factory):
    """One bouncing flight whose sensor is mounted reversed, in every format we read."""
    from inspectfly_logs.sim import scenario_from_dict, simulate
    from inspectfly_logs.sim.output import write_simulation

    root = tmp_path_factory.mktemp("reversed")
    result = simulate(scenario_from_dict({"surface": {"material": "wood"}, "sensors": {"force_sign": -1.0},
                                          "flight": {"seed": 8}}))
    paths = {}
    for name, fmt in (("flight.csv", "force_n"), ("flight.mcap", "/ft_sensor/wrench.wrench.force.y"),
                      ("flight.bag", "/ft_sensor/wrench.wrench.force.y"),
                      ("flight_ros2", "/ft_sensor/wrench.wrench.force.y")):
        write_simulation(result, root / name)
        paths[name] = fmt
    return root, paths, result.truth


@pytest.mark.parametrize("name", ["flight.csv", "flight.mcap", "flight.bag", "flight_ros2"])
def test_a_negated_selector_is_negated_once(cli, reversed_flight, name):
    """`--force=-PATH` (the contract's own example) on a reversed sensor: the reader's
    negation makes compression positive, and nothing negates it again."""
    root, paths, truth = reversed_flight
    given = _json(cli, str(root / name), f"--force=-{paths[name]}")
    assert given["force"]["sign"] == 1.0
    assert given["signals"]["force"]["selector"] == f"-{paths[name]}"
    assert len(given["impacts"]) == len(truth["impacts"]) == 1
    assert given["impacts"][0]["t_onset"] == pytest.approx(truth["impacts"][0]["t_onset"], abs=0.005)
    auto = _json(cli, str(root / name))  # auto-detection reverses the sign itself
    assert auto["force"]["sign"] == -1.0
    assert given["impacts"][0]["cor"] == pytest.approx(auto["impacts"][0]["cor"], abs=1e-6)
    assert given["surface"]["material"] == auto["surface"]["material"] == "wood"
