"""The `inspectfly` command line. Known errors become one line and the contract's
exit code here, in one place; heavy packages are imported only inside commands."""

from __future__ import annotations

import contextlib
import functools
import inspect
import json
import os
import sys
from collections.abc import Callable, Iterator
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from .defaults import BOUNCE_GAP_S, TimeBase
from .options import AnalyzeOptions

app = typer.Typer(
    name="inspectfly",
    help="Analyse flight logs of aerial manipulators that touch surfaces.",
    add_completion=False,
    no_args_is_help=True,
    rich_markup_mode=None,
    pretty_exceptions_enable=False,
)

_DEBUG = {"on": False}


class TextOrJson(StrEnum):
    text = "text"
    json = "json"


class ReportFormat(StrEnum):
    text = "text"
    json = "json"
    markdown = "markdown"


class Mode(StrEnum):
    exploratory = "exploratory"
    contact = "contact"


def _echo_err(message: str) -> None:
    typer.echo(f"inspectfly: {message}", err=True)


@app.callback()
def _root(debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks of failures.")] = False) -> None:
    _DEBUG["on"] = debug


# -- shared options -------------------------------------------------------------
ForceOpt = Annotated[str | None, typer.Option("--force", help="Force signal (message path or column; '-' negates).")]
VelocityOpt = Annotated[str | None, typer.Option("--velocity", help="Normal velocity signal.")]
PositionOpt = Annotated[str | None, typer.Option("--position", help="Normal position signal.")]
StateOpt = Annotated[str | None, typer.Option("--state", help="Controller state signal.")]
CommandOpt = Annotated[str | None, typer.Option("--command", help="Controller force command signal.")]
PoseOpt = Annotated[str | None, typer.Option(
    "--pose", help="A PoseStamped or Odometry topic: the position and the orientation (which rotates a "
                   "world-frame velocity into the body frame).")]
ImuOpt = Annotated[str | None, typer.Option("--imu", help="An Imu's acceleration along the normal.")]
VehicleOpt = Annotated[Path | None, typer.Option("--vehicle", help="Vehicle file (TOML).")]
MassOpt = Annotated[float | None, typer.Option("--mass", help="Vehicle mass, kg (wins over the file).")]
ToolOpt = Annotated[float | None, typer.Option("--tool-stiffness", help="Tool spring K_u, N/m.")]
TimeOpt = Annotated[TimeBase, typer.Option(
    "--time", help="log (the default: the log's clock, samples at their header stamps where consistent), "
                   "receive (receive times as logged) or header (raw header stamps).")]
MaterialsOpt = Annotated[Path | None, typer.Option("--materials", help="Material library (TOML).")]
RerunOpt = Annotated[Path | None, typer.Option("--rerun", help="Write a Rerun recording of the flight (FILE.rrd).")]
BounceGapOpt = Annotated[float, typer.Option(
    "--bounce-gap", help="Pulses no more than this (s) apart, by their samples, form one impact.")]


def _check_output(log: Path, path: Path | None, option: str) -> None:
    """Never a write to an input: not the log itself, nor inside a bag directory."""
    from .errors import UsageError
    from .io.atomic import writes_into

    if path is not None and writes_into(path, log):
        raise UsageError(f"{option} {path} would write into the log {log}: choose another place")


def _check_rrd(path: Path | None, option: str) -> None:
    """Before the log is read: a recording is a .rrd file (never the log itself)."""
    from .viz import check_rrd_target

    if path is not None:
        check_rrd_target(path, option)


_SELECTORS = {"force": ForceOpt, "velocity": VelocityOpt, "position": PositionOpt, "state": StateOpt,
              "command": CommandOpt, "pose": PoseOpt, "imu": ImuOpt}


@contextlib.contextmanager
def stdout_for_the_output_only() -> Iterator[None]:
    """While it runs, what C libraries write to file descriptor 1 goes to stderr: stdout
    is the report's (LAPACK's argument checks print there, and one NaN made
    `--format json` output no JSON)."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no stdout to keep
        yield
        return
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def reads_log(*, analysis: bool = True, bounce_gap: bool = True, vehicle: Any = VehicleOpt,
              materials: Any = MaterialsOpt) -> Callable[[Callable[..., None]], Callable[..., None]]:
    """The options of every command that reads a log, declared once: the decorated command
    takes them as one `opts: AnalyzeOptions` (typer reads the options from the signature)."""
    shared: dict[str, tuple[Any, Any]] = {name: (opt, None) for name, opt in _SELECTORS.items()}
    shared["vehicle"] = (vehicle, None)
    if analysis:
        shared |= {"mass": (MassOpt, None), "tool_stiffness": (ToolOpt, None), "materials": (materials, None)}
    if bounce_gap:
        shared["bounce_gap"] = (BounceGapOpt, BOUNCE_GAP_S)
    shared["time"] = (TimeOpt, TimeBase.log)

    def decorate(command: Callable[..., None]) -> Callable[..., None]:
        own = [p for p in inspect.signature(command, eval_str=True).parameters.values() if p.name != "opts"]
        added = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, annotation=opt, default=default)
                 for name, (opt, default) in shared.items()]

        @functools.wraps(command)
        def run(**given: Any) -> None:
            values = {name: given.pop(name, default) for name, (_, default) in shared.items()}
            opts = AnalyzeOptions({name: values[name] for name in _SELECTORS}, values["vehicle"],
                                  values.get("mass"), values.get("tool_stiffness"), values.get("materials"),
                                  values.get("bounce_gap", BOUNCE_GAP_S), values["time"])
            command(**given, opts=opts)

        run.__signature__ = inspect.Signature(own + added)  # type: ignore[attr-defined]
        return run

    return decorate


# -- sim ------------------------------------------------------------------------
@app.command()
def sim(
    out: Annotated[Path, typer.Option(
        "--out", help="Output log: FILE.csv, FILE.mcap (ROS 2), FILE.bag (ROS 1), or DIR/ (a ROS 2 bag directory).")],
    storage: Annotated[str, typer.Option("--storage", help="A ROS 2 bag directory's storage: sqlite3 or mcap.")]
    = "sqlite3",
    scenario: Annotated[Path | None, typer.Option(
        "--scenario", help="Scenario TOML: the vehicle file's sections, [surface], [sensors], [disturbance], [flight].",
    )] = None,
    material: Annotated[str | None, typer.Option(help="Surface material from the library, or 'custom'.")] = None,
    surface_stiffness: Annotated[float | None, typer.Option(help="Surface stiffness K_e, N/m.")] = None,
    surface_cor: Annotated[float | None, typer.Option(help="Surface CoR e_s.")] = None,
    random_surface: Annotated[bool, typer.Option(
        "--random-surface", help="Draw K_e and e_s inside the material's ranges (seeded).")] = False,
    mode: Annotated[Mode | None, typer.Option(help="Controller mode.")] = None,
    approaches: Annotated[int | None, typer.Option(help="Approaches in the flight.")] = None,
    hits_per_approach: Annotated[int | None, typer.Option(help="Hits per approach.")] = None,
    mass: MassOpt = None,
    tool_stiffness: ToolOpt = None,
    actuator_lag: Annotated[float | None, typer.Option(help="Actuator lag, s.")] = None,
    approach_speed: Annotated[float | None, typer.Option(help="Approach velocity v_ref, m/s.")] = None,
    force_rate: Annotated[float | None, typer.Option(help="Force sensor rate, Hz.")] = None,
    force_noise: Annotated[float | None, typer.Option(help="Force noise sigma, N.")] = None,
    force_bias: Annotated[float | None, typer.Option(help="Force bias, N.")] = None,
    force_drift: Annotated[float | None, typer.Option(help="Force bias drift, N/s.")] = None,
    force_lowpass: Annotated[float | None, typer.Option(help="Force sensor low-pass cut-off, Hz (0: none).")] = None,
    reversed_force: Annotated[bool, typer.Option(
        "--reversed-force", help="Log the force with the opposite sign.")] = False,
    velocity_rate: Annotated[float | None, typer.Option(help="Velocity estimator rate, Hz.")] = None,
    velocity_noise: Annotated[float | None, typer.Option(help="Velocity noise sigma, m/s.")] = None,
    velocity_lag: Annotated[float | None, typer.Option(help="Velocity estimator lag, s.")] = None,
    position_rate: Annotated[float | None, typer.Option(help="Position rate, Hz.")] = None,
    position_noise: Annotated[float | None, typer.Option(help="Position noise sigma, m.")] = None,
    imu_rate: Annotated[float | None, typer.Option(help="IMU rate, Hz (0: no IMU logged).")] = None,
    disturbance: Annotated[float | None, typer.Option(help="Disturbance force sigma, N.")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed (same seed, same flight).")] = None,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="Override any key: section.key=value (repeatable).")] = None,
) -> None:
    """Simulate a flight exactly and write the log, its truth and its vehicle file."""
    from .sim import scenario_from_dict, simulate
    from .sim.output import write_simulation
    from .sim.scenario import load_scenario_file, scenario_data

    flags = dict(material=material, surface_stiffness=surface_stiffness, surface_cor=surface_cor,
                 random_surface=random_surface, mode=mode.value if mode else None, seed=seed, approaches=approaches,
                 hits_per_approach=hits_per_approach, approach_speed=approach_speed, mass=mass,
                 tool_stiffness=tool_stiffness, actuator_lag=actuator_lag, force_rate=force_rate,
                 force_noise=force_noise, force_bias=force_bias, force_drift=force_drift, force_lowpass=force_lowpass,
                 reversed_force=reversed_force, velocity_rate=velocity_rate, velocity_noise=velocity_noise,
                 velocity_lag=velocity_lag, position_rate=position_rate, position_noise=position_noise,
                 imu_rate=imu_rate, disturbance=disturbance)
    data = scenario_data(load_scenario_file(scenario) if scenario else {}, flags, set_ or [])
    result = simulate(scenario_from_dict(data))
    written = write_simulation(result, out, storage)
    truth = result.truth
    typer.echo(f"simulated {truth['duration_s']:.2f} s on {result.surface.material} "
               f"(K_e {result.surface.stiffness_n_per_m:.3g} N/m, e_s {result.surface.cor_surface:.3f}): "
               f"{len(truth['impacts'])} impacts, {len(truth['pulses'])} pulses, "
               f"{len(truth['contacts'])} contacts")
    for path in written:
        typer.echo(f"wrote {path}")


# -- info -----------------------------------------------------------------------
@app.command()
@reads_log(analysis=False, bounce_gap=False)
def info(
    log: Annotated[Path, typer.Argument(help="The log: .csv, .mcap, .bag, .db3 or a ROS 2 bag directory.")],
    format: Annotated[TextOrJson, typer.Option("--format", help="text or json.")] = TextOrJson.text,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Format, duration, signals with counts and rates, and which would be used."""
    from .report.info import describe, render_text

    summary = describe(log, opts.selectors, opts.vehicle_file, opts.time)
    if format is TextOrJson.json:
        typer.echo(json.dumps(summary, indent=2))
    else:
        typer.echo(render_text(summary))


# -- analyze ----------------------------------------------------------------------
@app.command()
@reads_log()
def analyze(
    log: Annotated[Path, typer.Argument(help="The log: .csv, .mcap, .bag, .db3 or a ROS 2 bag directory.")],
    format: Annotated[ReportFormat, typer.Option("--format", help="text, json or markdown.")] = ReportFormat.text,
    out: Annotated[Path | None, typer.Option(
        "--out", help="Write report.json, report.md, impacts.csv and figures/ here.")] = None,
    figures: Annotated[bool, typer.Option(
        "--figures/--no-figures", help="With --out: the PNG figures report.md shows.")] = True,
    rerun: RerunOpt = None,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Segment a flight, estimate CoR and stiffness per impact, classify the surface."""
    from .pipeline import analyze_log

    _check_rrd(rerun, "--rerun")
    _check_output(log, out, "--out")
    _check_output(log, rerun, "--rerun")
    with stdout_for_the_output_only():
        analysis, signals, vehicle_from = analyze_log(log, opts)
    # The report imports the analysis: only now, so that a damaged log is told at once.
    from .report.analysis import build_report, render_markdown, render_text, to_json, write_report_dir

    report = build_report(analysis, signals, vehicle_from)
    written: list[Path] = []
    if out is not None:
        figs = None
        if figures:
            from .viz.figures import write_figures

            figs = write_figures(analysis, report, out / "figures")
        written += write_report_dir(report, out, figs)
        if figs:
            written.append(out / "figures")
    if rerun is not None:
        from .viz.recording import write_recording

        written.append(write_recording(rerun, analysis, report))
    if format is ReportFormat.json:
        typer.echo(to_json(report), nl=False)
    elif format is ReportFormat.markdown:
        typer.echo(render_markdown(report), nl=False)
    else:
        typer.echo(render_text(report))
        if written:
            typer.echo("\nwrote " + ", ".join(str(p) for p in written))


# -- replay -----------------------------------------------------------------------
@app.command()
@reads_log(bounce_gap=False)
def replay(
    log: Annotated[Path, typer.Argument(help="The log: .csv, .mcap, .bag, .db3 or a ROS 2 bag directory.")],
    what_if: Annotated[bool, typer.Option("--what-if", help="Fly the flight again in the simulator.")] = False,
    set_: Annotated[list[str] | None, typer.Option(
        "--set", help="What-if override: section.key=value, e.g. controller.impact_gain=0.9, "
                      "surface.material=cardboard (repeatable).")] = None,
    format: Annotated[TextOrJson, typer.Option("--format", help="text or json.")] = TextOrJson.text,
    out: Annotated[Path | None, typer.Option("--out", help="Write replay.json and replay.csv here.")] = None,
    rerun: RerunOpt = None,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Replay the hybrid controller over the log; compare it with the logged one; what-if flights."""
    from .pipeline import analyze_log

    overrides: dict[str, dict[str, Any]] = {}
    if set_:
        from .sim.scenario import merge, parse_assignment  # the simulator's: scipy's imports

        for assignment in set_:
            overrides = merge(overrides, parse_assignment(assignment))
    if overrides and not what_if:
        raise typer.BadParameter("--set changes a what-if flight: add --what-if", param_hint="--set")
    _check_rrd(rerun, "--rerun")
    _check_output(log, out, "--out")
    _check_output(log, rerun, "--rerun")
    with stdout_for_the_output_only():  # the replay's and the what-if's numerics too
        analysis, _, vehicle_from = analyze_log(log, opts)
        # Imported only now, like analyze's report, so that a damaged log is told at once.
        from .replay.replay import replay as run_replay
        from .replay.replay import what_if as run_what_if

        rp = run_replay(analysis.flight, analysis.vehicle, analysis.segmentation.sign)
        wi = None
        if what_if:
            from .config.materials import load_library

            wi = run_what_if(analysis.flight, analysis, overrides, load_library(opts.materials))
    from .report.analysis import to_json
    from .report.replay import build_replay_report, render_replay_text, write_replay_dir

    report = build_replay_report(analysis, rp, wi.report if wi is not None else None, vehicle_from)
    if out is not None:
        write_replay_dir(report, analysis, rp, out)
    if rerun is not None:
        from .report.analysis import build_report
        from .viz.recording import write_recording

        write_recording(rerun, analysis, build_report(analysis, {}, vehicle_from), rp,
                        wi.simulated if wi is not None else None)
    if format is TextOrJson.json:
        typer.echo(to_json(report), nl=False)
    else:
        typer.echo(render_replay_text(report))


# -- view -------------------------------------------------------------------------
@app.command()
@reads_log()
def view(
    log: Annotated[Path, typer.Argument(help="The log: .csv, .mcap, .bag, .db3 or a ROS 2 bag directory.")],
    save: Annotated[Path | None, typer.Option(
        "--save", help="Write the recording to FILE.rrd instead of opening the viewer (headless).")] = None,
    with_replay: Annotated[bool, typer.Option(
        "--replay", help="Add the replayed controller's state and command.")] = False,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Open the segmented flight in the Rerun viewer, or save it (--save FILE.rrd)."""
    from .pipeline import analyze_log
    from .viz import check_display

    _check_rrd(save, "--save")
    _check_output(log, save, "--save")
    if save is None:
        check_display()
    analysis, signals, vehicle_from = analyze_log(log, opts)  # a damaged log told before rerun's import (1 s)
    from .report.analysis import build_report
    from .viz import recording

    report = build_report(analysis, signals, vehicle_from)
    rp = None
    if with_replay:
        from .replay.replay import replay as run_replay

        rp = run_replay(analysis.flight, analysis.vehicle, analysis.segmentation.sign)
    impacts = f"{len(analysis.impacts)} impact" + ("" if len(analysis.impacts) == 1 else "s")
    if save is not None:
        recording.write_recording(save, analysis, report, rp)
        typer.echo(f"wrote {save} ({impacts}); open it with: rerun {save}")
    else:
        recording.open_viewer(analysis, report, rp)
        typer.echo(f"sent {log} to the Rerun viewer ({impacts})")


# -- batch and calibrate ----------------------------------------------------------
PathsArg = Annotated[list[str], typer.Argument(
    help="Logs, directories (searched recursively for .mcap, .bag, .db3, .csv and ROS 2 bag directories) and globs.",
    show_default=False)]
JobsOpt = Annotated[int | None, typer.Option("--jobs", help="Logs analysed at once (default: one a core).")]
TimeoutOpt = Annotated[float | None, typer.Option("--timeout", help="Give up on a log after this many seconds.")]
BatchVehicleOpt = Annotated[Path | None, typer.Option(
    "--vehicle", help="Vehicle file for the logs without one of their own beside them.")]
LogOptionsOpt = Annotated[Path | None, typer.Option(
    "--log-options", help="CSV with a 'log' column and any of mass, tool_stiffness, vehicle, force, velocity, "
                          "position, pose, state, command, imu: per-log values that win over the flags.")]


def _checked_library(analyze: AnalyzeOptions) -> Any:
    """A batch's analysis options (every log's), checked once before any log is read, and its library."""
    from .config.materials import load_library
    from .options import check_options

    check_options(analyze)
    return load_library(analyze.materials)


def _batch_options(out: Path | None, jobs: int | None, timeout: float | None, log_options: Path | None,
                   analyze: Any, **rest: Any):
    import os

    from .batch.run import BatchOptions
    from .errors import UsageError

    if jobs is not None and jobs < 1:
        raise UsageError("--jobs must be at least 1")
    if timeout is not None and not timeout > 0:
        raise UsageError("--timeout must be positive")
    if out is not None and out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file: give a folder")
    return BatchOptions(analyze, out=out, jobs=jobs or os.cpu_count() or 1, timeout_s=timeout,
                        log_options=log_options, **rest)


@app.command()
@reads_log(vehicle=BatchVehicleOpt)
def batch(
    paths: PathsArg,
    out: Annotated[Path | None, typer.Option(
        "--out", help="A folder per log (report.json, report.md, impacts.csv), and summary.csv, summary.json, "
                      "summary.md, surfaces.png and, with labels, confusion.png.")] = None,
    format: Annotated[TextOrJson, typer.Option("--format", help="The summary on stdout: text or json.")]
    = TextOrJson.text,
    jobs: JobsOpt = None,
    timeout: TimeoutOpt = None,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Skip logs whose report in --out is newer than the log.")] = False,
    labels: Annotated[Path | None, typer.Option(
        "--labels", help="CSV with columns log,material: accuracy, confusion matrix, disagreements.")] = None,
    log_options: LogOptionsOpt = None,
    scheduler: Annotated[str | None, typer.Option(
        "--scheduler", help="Run on Dask: 'local' (a LocalCluster) or tcp://HOST:PORT (needs inspectfly[dask]).")]
    = None,
    rerun: Annotated[Path | None, typer.Option(
        "--rerun", help="One .rrd with a recording per flight and a summary recording.")] = None,
    figures: Annotated[bool, typer.Option("--figures/--no-figures", help="With --out: surfaces.png, confusion.png.")]
    = True,
    progress: Annotated[bool | None, typer.Option(
        "--progress/--no-progress", help="A progress bar on stderr (default: when stderr is a terminal).")] = None,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Analyse many logs in parallel: a report per log, one summary, a confusion matrix with labels."""
    from .batch.run import run_batch
    from .batch.summary import render, summary_json

    _check_rrd(rerun, "--rerun")
    library = _checked_library(opts)
    batch_opts = _batch_options(out, jobs, timeout, log_options, opts, resume=resume, labels=labels,
                                scheduler=scheduler, rerun=rerun, figures=figures,
                                progress=sys.stderr.isatty() if progress is None else progress)
    result = run_batch(paths, batch_opts, library)
    if format is TextOrJson.json:
        typer.echo(summary_json(result.summary), nl=False)
    else:
        typer.echo(render(result.summary), nl=False)
        if result.written:
            typer.echo("\nwrote " + ", ".join(str(p) for p in result.written))
    if result.interrupted:
        _echo_err("interrupted: the finished logs' reports and their summary are kept")
    raise typer.Exit(result.exit_code)


@app.command()
@reads_log(vehicle=BatchVehicleOpt, materials=Annotated[Path | None, typer.Option(
    "--materials", help="The library the flights are analysed with (the held-out flights are also "
                        "classified with it, for comparison).")])
def calibrate(
    paths: PathsArg,
    labels: Annotated[Path, typer.Option("--labels", help="CSV with columns log,material.")],
    out: Annotated[Path, typer.Option("--out", help="The material library to write (TOML, the --materials layout).")],
    test_fraction: Annotated[float, typer.Option(
        "--test-fraction", help="Hold out this share of each material's flights and classify them.")] = 0.0,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the held-out draw.")] = 0,
    reports: Annotated[Path | None, typer.Option(
        "--reports", help="Keep the flights' reports and the batch summary in this folder.")] = None,
    format: Annotated[TextOrJson, typer.Option("--format", help="text or json.")] = TextOrJson.text,
    jobs: JobsOpt = None,
    timeout: TimeoutOpt = None,
    log_options: LogOptionsOpt = None,
    *,
    opts: AnalyzeOptions,
) -> None:
    """Build a material library from labelled flights, and test it on held-out ones."""
    from .batch.calibrate import calibrate as make_library
    from .batch.calibrate import evaluation, library_toml, split
    from .batch.run import run_batch
    from .errors import UsageError
    from .io.atomic import atomic_write_text

    if not 0.0 <= test_fraction < 1.0:
        raise UsageError("--test-fraction takes a share from 0 up to (not including) 1")
    if out.suffix != ".toml" or out.is_dir():
        raise UsageError(f"--out takes a .toml file, not '{out}'")
    library = _checked_library(opts)
    batch_opts = _batch_options(reports, jobs, timeout, log_options, opts, labels=labels,
                                progress=sys.stderr.isatty())
    result = run_batch(paths, batch_opts, library)
    if result.interrupted:
        raise KeyboardInterrupt
    train, test = split(result.rows, test_fraction, seed)
    calibrated, notes = make_library(train, library)
    if not calibrated:
        raise UsageError("no labelled flight gave a surface estimate: nothing to calibrate "
                         f"({sum(r['status'] != 'ok' for r in result.rows)} of {len(result.rows)} logs failed)")
    n_train = sum(1 for r in train if r["label"] and r["status"] == "ok")
    header = [f"inspectfly calibrate: a material library from {n_train} labelled flights ({labels})",
              "Each region: the range of the flights' e_s and log K_e estimates, widened to the unbiased",
              "estimate of the box they were drawn from and never by less than their own 95% intervals.",
              "Review it, edit it, and pass it back with --materials.",
              "It holds for vehicles and tools like the flights' own (a CoR belongs to the vehicle and surface)."]
    atomic_write_text(out, library_toml(calibrated, header))
    new_library = {name: c.material for name, c in calibrated.items()}
    held_out = evaluation(test, {"calibrated": new_library, "analysis": library}) if test else None
    failed = [r for r in result.rows if r["status"] != "ok"]
    payload: dict[str, Any] = {"library": str(out), "flights": len(result.rows), "failed": len(failed),
                               "trained_on": n_train,
               "held_out": len([r for r in test if r["status"] == "ok"]),
               "materials": {n: {"surface_stiffness_n_per_m": list(c.material.stiffness_range),
                                 "cor_surface": list(c.material.cor_range), "flights": c.flights,
                                 "source": c.material.source} for n, c in calibrated.items()},
               "evaluation": held_out, "notes": notes + [f"{r['name']}: {r['reason']}" for r in failed]}
    if format is TextOrJson.json:
        typer.echo(json.dumps(payload, indent=2, ensure_ascii=False))
        return
    typer.echo(f"calibrated {len(calibrated)} materials from {n_train} flights ({len(failed)} failed): wrote {out}")
    typer.echo(f"{'material':<12} {'flights':>7}  {'K_e N/m':<22} {'e_s':<14}")
    for name, c in calibrated.items():
        k = f"{c.material.stiffness_range[0]:.3g} – {c.material.stiffness_range[1]:.3g}"
        e = f"{c.material.cor_range[0]:.3f} – {c.material.cor_range[1]:.3f}"
        typer.echo(f"{name:<12} {c.flights:>7}  {k:<22} {e:<14}")
    if held_out:
        for what, ev in held_out.items():
            cm = ev["confusion"]
            acc = "-" if cm["accuracy"] is None else f"{cm['accuracy']:.1%}"
            typer.echo(f"held out, {what} library: {acc} right ({cm['correct']} of {cm['logs']})")
    for note in payload["notes"]:
        typer.echo(f"  - {note}")


@app.command("materials")
def materials_cmd(
    materials: MaterialsOpt = None,
    format: Annotated[TextOrJson, typer.Option("--format", help="text or json.")] = TextOrJson.text,
) -> None:
    """List the material library (the default one, or yours)."""
    from .config.materials import load_library

    library = load_library(materials)
    if format is TextOrJson.json:
        typer.echo(json.dumps({n: {"surface_stiffness_n_per_m": list(m.stiffness_range),
                                   "cor_surface": list(m.cor_range), "source": m.source}
                               for n, m in library.items()}, indent=2))
        return
    typer.echo(f"{'material':<12} {'K_e N/m':<20} {'e_s':<12} source")
    for name, m in library.items():
        k = f"{m.stiffness_range[0]:.3g} – {m.stiffness_range[1]:.3g}"
        e = f"{m.cor_range[0]:.2f} – {m.cor_range[1]:.2f}"
        typer.echo(f"{name:<12} {k:<20} {e:<12} {m.source}")
    typer.echo("\n(e_s: the CoR of a free collision of a vehicle like the reference one, 2.5 kg with a 5e4 N/m "
               "tool spring; calibrate your own with --materials)")


def _is_cli_error(exc: BaseException) -> bool:
    """Typer's (and click's) own usage errors; typer vendors click in newer releases."""
    return hasattr(exc, "format_message") and isinstance(getattr(exc, "exit_code", None), int)


def main() -> None:
    """Entry point: run the app and turn every failure into one line and an exit code."""
    from .errors import InspectflyError
    from .parallel import single_threaded_blas

    single_threaded_blas()  # before numpy, which the CLI imports only in the command
    debug = "--debug" in sys.argv[1:]
    command = typer.main.get_command(app)
    try:
        code = command.main(args=sys.argv[1:], prog_name="inspectfly", standalone_mode=False)
    except typer.Exit as exc:
        code = exc.exit_code
    except typer.Abort:
        _echo_err("aborted")
        code = 130
    except InspectflyError as exc:
        if debug:
            raise
        _echo_err(str(exc).replace("\n", " "))
        code = exc.exit_code
    except KeyboardInterrupt:
        _echo_err("interrupted")
        code = 130
    except BrokenPipeError:
        code = 0
    except OSError as exc:  # an output that cannot be written: a usage error, said plainly
        if debug:
            raise
        where = f": {exc.filename}" if exc.filename else ""
        _echo_err(f"{exc.strerror or exc}{where}")
        code = 2
    except Exception as exc:  # noqa: BLE001 - the last line of defence against tracebacks
        ctx = getattr(exc, "ctx", None)
        if type(exc).__name__ == "NoArgsIsHelpError" and ctx is not None:
            typer.echo(ctx.get_help())
            code = 0
        elif _is_cli_error(exc):
            hint = f" (see 'inspectfly {ctx.info_name} --help')" if ctx is not None and ctx.parent else ""
            cli_error: Any = exc
            _echo_err(cli_error.format_message().replace("\n", " ") + hint)
            code = cli_error.exit_code
        elif debug:
            raise
        else:
            _echo_err(f"internal error: {type(exc).__name__}: {exc} (rerun with --debug for details)")
            code = 1
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
