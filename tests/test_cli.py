"""The CLI through its real entry point: sim, info, and each error exit code."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import FIXTURES


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    from conftest import run_cli

    out = tmp_path_factory.mktemp("sim") / "flight.csv"
    result = run_cli("sim", "--out", str(out), "--material", "cardboard", "--seed", "4",
                     "--force-rate", "500", "--set", "disturbance.sigma_n=0.0")
    assert result.returncode == 0, result.stderr
    return out, result


def test_sim_writes_log_truth_and_vehicle(simulated):
    out, result = simulated
    assert "wrote" in result.stdout
    truth = json.loads(out.with_name("flight.truth.json").read_text())
    assert truth["surface"]["material"] == "cardboard"
    assert truth["scenario"]["sensors"]["force_rate_hz"] == 500
    assert truth["scenario"]["disturbance"]["sigma_n"] == 0.0
    assert "mass_kg = 2.5" in out.with_name("flight.vehicle.toml").read_text()
    assert out.read_text().startswith("t,force_n,velocity_mps,position_m,x_m,z_m,state,force_cmd_n\n")


def test_info_reports_signals_and_vehicle(cli, simulated):
    out, _ = simulated
    result = cli("info", str(out))
    assert result.returncode == 0, result.stderr
    assert "csv (inspectfly sim)" in result.stdout
    assert "force_n" in result.stdout and "500.0 Hz" in result.stdout
    assert "found beside the log" in result.stdout
    data = json.loads(cli("info", str(out), "--format", "json").stdout)
    assert data["signals"]["force"]["selector"] == "force_n"
    assert data["signals"]["velocity"]["selector"] == "velocity_mps"


def test_info_on_fixture(cli):
    result = cli("info", str(FIXTURES / "wood_bounce.csv"))
    assert result.returncode == 0, result.stderr


def test_info_without_force_signal_exits_0_and_says_so(cli, tmp_path):
    path = tmp_path / "other.csv"
    path.write_text("time,a,b\n0,1,2\n0.1,1,2\n")
    result = cli("info", str(path))
    assert result.returncode == 0
    assert "no force signal" in result.stdout


@pytest.mark.parametrize("content", [b"", b"\x93\x00\xffrandom" * 40, b"just some text\n"])
def test_not_a_log_exits_3_with_one_line(cli, tmp_path, content):
    path = tmp_path / "broken.csv"
    path.write_bytes(content)
    result = cli("info", str(path))
    assert result.returncode == 3
    assert len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.stderr


def test_missing_path_exits_2(cli, tmp_path):
    result = cli("info", str(tmp_path / "nope.mcap"))
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"inspectfly: no such file or directory: {tmp_path / 'nope.mcap'}"]


def test_bad_vehicle_file_exits_2(cli, simulated, tmp_path):
    out, _ = simulated
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle]\nmass_kg = 2.5\nwingspan = 3\n")
    result = cli("info", str(out), "--vehicle", str(bad))
    assert result.returncode == 2
    assert "vehicle.wingspan" in result.stderr and len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("args", [
    ["sim", "--out", "x.csv", "--set", "surface.colour=red"],
    ["sim", "--out", "x.csv", "--mode", "sideways"],
    ["sim", "--out", "x.csv", "--material", "granite"],
    ["sim", "--out", "x.txt"],
    ["info"],
])
def test_usage_errors_exit_2(cli, tmp_path, args):
    result = cli(*args, cwd=tmp_path)
    assert result.returncode == 2, result.stdout + result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir()), "nothing half-written"


def test_help_is_light():
    code = ("import sys; sys.argv=['inspectfly','--help']\n"
            "from inspectfly_logs import cli\n"
            "try:\n    cli.main()\nexcept SystemExit:\n    pass\n"
            "heavy = {'pandas','scipy','mcap','rosbags','rerun','matplotlib'}\n"
            "heavy &= {m.split('.')[0] for m in sys.modules}\n"
            "print('HEAVY', sorted(heavy))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "HEAVY []" in result.stdout, result.stdout + result.stderr


def test_info_and_a_bad_log_do_not_wait_for_the_analysis_to_import(tmp_path):
    # scipy.optimize and the fits cost 0.5–0.7 s of imports, rerun 1 s: `info` needs
    # none, and `analyze`, `replay` and `view` tell a damaged log before they need them
    # (all four imported them first).
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    for argv in (["info", str(FIXTURES / "wood_bounce.mcap")], ["replay", str(empty), "--mass", "2"],
                 ["view", str(empty), "--mass", "2", "--save", str(tmp_path / "out.rrd")],
                 ["analyze", str(empty), "--mass", "2"]):
        code = (f"import sys; sys.argv=['inspectfly', *{argv!r}]\n"
                "from inspectfly_logs import cli\n"
                "try:\n    cli.main()\nexcept SystemExit as e:\n    print('EXIT', e.code)\n"
                "print('LOADED', sorted(m for m in ('scipy.optimize', 'inspectfly_logs.analysis.estimate', 'rerun') "
                "if m in sys.modules))")
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert "LOADED []" in result.stdout, argv[0] + ": " + result.stdout + result.stderr
    assert "EXIT 3" in result.stdout


def test_analyze_and_replay_import_no_scipy(tmp_path):
    # Importing scipy.optimize cost 0.6 s of CPU a run, more than a median validation
    # log's analysis: the fits use `core.solvers` (scipy's algorithms on numpy).
    for argv in (["analyze", str(FIXTURES / "wood_bounce.mcap"), "--format", "json"],
                 ["replay", str(FIXTURES / "wood_bounce.mcap"), "--out", str(tmp_path / "replay")]):
        code = (f"import sys; sys.argv=['inspectfly', *{argv!r}]\n"
                "from inspectfly_logs import cli\n"
                "try:\n    cli.main()\nexcept SystemExit as e:\n    print('EXIT', e.code)\n"
                "print('SCIPY', sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))")
        result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert "SCIPY []" in result.stdout, argv[0] + ": " + result.stdout[-500:] + result.stderr[-2000:]
        assert "EXIT" not in result.stdout or "EXIT 0" in result.stdout, result.stdout[-500:] + result.stderr[-2000:]


@pytest.mark.parametrize("log", ["wood_bounce.mcap", "wood_bounce.bag", "wood_bounce_ros2"])
def test_analyzing_a_log_imports_neither_other_formats_decoders_nor_pydantic(log):
    # Each a fixed cost of every run, measured: mcap_ros1's decoders 60 ms (a ROS 2 log
    # needs only mcap_ros2's, and these not even those: the fast paths decode their
    # topics and read the velocity's frame off a payload), rosbags 0.1–0.2 s (a bag the
    # fast paths read whole needs none of it), typer 0.29's pydantic coercion of the
    # options 0.2 s (pyproject holds typer below it).
    argv = ["analyze", str(FIXTURES / log), "--format", "json"]
    code = (f"import sys; sys.argv=['inspectfly', *{argv!r}]\n"
            "from inspectfly_logs import cli\n"
            "try:\n    cli.main()\nexcept SystemExit as e:\n    print('EXIT', e.code)\n"
            "print('LOADED', sorted({m.split('.')[0] for m in sys.modules}\n"
            "                       & {'mcap_ros1', 'mcap_ros2', 'rosbags', 'pydantic'}))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "LOADED []" in result.stdout, result.stdout[-500:] + result.stderr[-2000:]
    assert "EXIT" not in result.stdout or "EXIT 0" in result.stdout, result.stdout[-500:] + result.stderr[-2000:]


def test_the_command_runs_one_blas_thread_unless_told_otherwise():
    # numpy's and scipy's thread pools cost a short log a sixth of its CPU (cli._single_threaded_blas).
    code = ("import os, sys; sys.argv=['inspectfly','--help']\n"
            "from inspectfly_logs import cli\n"
            "try:\n    cli.main()\nexcept SystemExit:\n    pass\n"
            "print('BLAS', os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])")
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert "BLAS 1 1" in result.stdout, result.stdout + result.stderr
    told = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=dict(env, OPENBLAS_NUM_THREADS="2"))
    assert "BLAS 2 1" in told.stdout, told.stdout + told.stderr


def test_the_package_runs_as_a_module_like_the_command(tmp_path):
    # `python -m inspectfly_logs` (as ../shared/validation's README runs it): the same app and exit codes.
    run = [sys.executable, "-m", "inspectfly_logs"]
    ok = subprocess.run([*run, "info", str(FIXTURES / "wood_bounce.mcap")], capture_output=True, text=True)
    assert ok.returncode == 0 and "wood_bounce.mcap" in ok.stdout
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    bad = subprocess.run([*run, "analyze", str(empty), "--mass", "2"], capture_output=True, text=True)
    assert bad.returncode == 3 and len(bad.stderr.strip().splitlines()) == 1


def test_time_takes_log_or_header_only(cli):
    bad = cli("info", str(FIXTURES / "wood_bounce.mcap"), "--time", "bogus")
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "'log', 'header'" in bad.stderr
    good = cli("info", str(FIXTURES / "wood_bounce.mcap"), "--time", "header")
    assert good.returncode == 0


def test_commands_that_read_a_log_share_one_set_of_options():
    import typer

    from inspectfly_logs.cli import app

    commands = typer.main.get_command(app).commands  # type: ignore[attr-defined]
    selectors = {"--force", "--velocity", "--position", "--state", "--command", "--pose", "--imu", "--vehicle",
                 "--time"}
    analysis = selectors | {"--mass", "--tool-stiffness", "--materials"}
    expected = {"info": selectors, "analyze": analysis | {"--bounce-gap"}, "replay": analysis,
                "view": analysis | {"--bounce-gap"}, "batch": analysis | {"--bounce-gap"},
                "calibrate": analysis | {"--bounce-gap"}}
    for name, options in expected.items():
        given = {opt for p in commands[name].params for opt in p.opts}
        assert options <= given, (name, options - given)
        assert "--opts" not in given
    helps = {name: {p.opts[0]: p.help for p in commands[name].params} for name in expected}
    assert len({helps[name]["--force"] for name in expected}) == 1
    assert helps["batch"]["--vehicle"] != helps["analyze"]["--vehicle"]  # a batch's own wording


def test_what_c_libraries_print_while_analysing_goes_to_stderr(capfd):
    """LAPACK's argument checks write to file descriptor 1: on a damaged CSV (velocity
    cells of 1e300) "On entry to DLASCL parameter number 4 had an illegal value" landed
    in the `--format json` report. While the analysis runs, fd 1 is stderr's."""
    import os

    from inspectfly_logs.cli import stdout_for_the_output_only

    with stdout_for_the_output_only():
        os.write(1, b"a C library's complaint\n")
    os.write(1, b"the report\n")
    out, err = capfd.readouterr()
    assert out == "the report\n" and err == "a C library's complaint\n"


def test_the_replays_numerics_print_nothing_into_its_json(capfd, monkeypatch):
    """The replay's own controller run and the what-if's flight ran outside that guard:
    what a C library wrote there would have landed in `replay --format json`."""

    from inspectfly_logs.cli import app
    from inspectfly_logs.replay import replay as replay_module

    real = replay_module.replay

    def noisy(*args, **kwargs):
        os.write(1, b"a C library's complaint\n")
        return real(*args, **kwargs)

    monkeypatch.setattr(replay_module, "replay", noisy)
    app(["replay", str(FIXTURES / "wood_bounce.csv"), "--format", "json"], standalone_mode=False)
    out, err = capfd.readouterr()
    assert json.loads(out)["agreement"] is not None and "a C library's complaint" in err
