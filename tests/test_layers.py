"""The layers' import direction: the pure layers import nothing above them.

Every import in a module is read from its source (top-level and inside functions,
where the lazy imports are), so a lazy import cannot hide a wrong direction."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "inspectfly_logs"
#: layer → the packages it must never import
FORBIDDEN = {
    "core": ("io", "viz", "report", "cli", "analysis", "replay", "sim", "batch", "pipeline"),
    "analysis": ("io", "viz", "report", "cli", "replay", "sim", "batch", "pipeline"),
    "config": ("io", "viz", "report", "cli", "analysis", "replay", "sim", "batch", "pipeline"),
}


def _imports(path: Path, module: str) -> set[str]:
    """The absolute names of the package's modules a file (module `module`) imports."""
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.add(target)
            out.update(f"{target}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
    return {name for name in out if name.startswith("inspectfly_logs")}


def test_core_takes_only_the_parameter_schema_from_config() -> None:
    """The controller needs its parameters' types, not the file that holds them."""
    wrong = [f"{path.name} imports {name}" for path in sorted((PACKAGE / "core").rglob("*.py"))
             for name in _imports(path, ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts))
             if name.startswith("inspectfly_logs.config") and not name.startswith("inspectfly_logs.config.params")]
    assert not wrong, "\n".join(wrong)


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_a_pure_layer_imports_nothing_above_it(layer: str) -> None:
    files = sorted((PACKAGE / layer).rglob("*.py"))
    assert files, f"no modules in {layer}/"
    wrong = []
    for path in files:
        for name in _imports(path, ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts)):
            parts = name.split(".")
            if len(parts) > 1 and parts[1] in FORBIDDEN[layer]:
                wrong.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not wrong, "\n".join(wrong)


#: The analysis' modules, each importing only those before it: the numerics under the
#: estimates (the pulse fit, then the velocity fit on its force) never reach up to them.
ANALYSIS_ORDER = ("segment", "imu", "uncertainty", "pulse_fit", "velocity_fit", "contact_metrics", "actuator",
                  "estimate", "classify", "analyze")


def test_the_analysis_modules_import_one_way() -> None:
    files = {path.stem: path for path in (PACKAGE / "analysis").glob("*.py") if path.stem != "__init__"}
    assert sorted(files) == sorted(ANALYSIS_ORDER), "a new analysis module: give it its place in ANALYSIS_ORDER"
    wrong = []
    for rank, name in enumerate(ANALYSIS_ORDER):
        for target in _imports(files[name], f"inspectfly_logs.analysis.{name}"):
            parts = target.split(".")
            if len(parts) > 2 and parts[1] == "analysis" and parts[2] in ANALYSIS_ORDER[rank:]:
                wrong.append(f"analysis/{name}.py imports {target}")
    assert not wrong, "\n".join(wrong)


def test_the_checker_sees_lazy_imports(tmp_path: Path) -> None:
    """A function-level import of a forbidden layer is found (the test can fail)."""
    probe = tmp_path / "probe.py"
    probe.write_text("def f():\n    from ..io import open_log\n    return open_log\n", encoding="utf-8")
    assert "inspectfly_logs.io.open_log" in _imports(probe, "inspectfly_logs.core.probe")


#: Where an unknown error may be caught whole: the boundaries that turn it into one
#: line (the CLI) or into one failed row (a batch's log, a lost Dask worker).
CATCH_ALL_BOUNDARIES = {"cli.py": 1, "batch/runner.py": 1, "batch/cluster.py": 1}


def _catch_alls(path: Path) -> int:
    """`except:`, `except Exception` and `except BaseException` handlers that do not re-raise."""
    count = 0
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ExceptHandler):
            names = [n.id for n in ast.walk(node.type) if isinstance(n, ast.Name)] if node.type else ["bare"]
            reraises = any(isinstance(n, ast.Raise) and n.exc is None for n in node.body)
            if any(name in ("bare", "Exception", "BaseException") for name in names) and not reraises:
                count += 1
    return count


def test_unknown_errors_are_caught_only_at_the_boundaries() -> None:
    found = {str(path.relative_to(PACKAGE)): n for path in sorted(PACKAGE.rglob("*.py")) if (n := _catch_alls(path))}
    assert found == CATCH_ALL_BOUNDARIES


def test_the_catch_all_checker_sees_one(tmp_path: Path) -> None:
    probe = tmp_path / "probe.py"
    probe.write_text("try:\n    pass\nexcept Exception:\n    pass\ntry:\n    pass\nexcept BaseException:\n    raise\n")
    assert _catch_alls(probe) == 1
