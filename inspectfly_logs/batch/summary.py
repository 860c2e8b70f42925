"""A batch's table: a row per log from its report, the spread per material, and with
labels the accuracy, the confusion matrix and the disagreements. Values in, text out."""

from __future__ import annotations

import csv
import io
import json
import math
import statistics
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

SCHEMA_VERSION = "1"
NO_ESTIMATE = "(none)"  # the verdict of a log whose surface could not be estimated

# The surface estimates a row carries: (the key in the report's `surface` and the row, the tables' name)
ESTIMATES = (
    ("cor_surface", "e_s"),
    ("contact_stiffness_n_per_m", "K_t"),
    ("surface_stiffness_n_per_m", "K_e"),
    ("cor", "CoR"),
)
CONTACT_KEYS = ("mean_force_n", "force_error_rms_n", "time_to_steady_s", "losses_of_contact")

ROW_FIELDS = (
    ["log", "name", "status", "reason", "exit_code", "format", "duration_s", "impacts", "material", "confidence"]
    + [f"{key}{part}" for key, _ in ESTIMATES for part in ("", "_ci_low", "_ci_high")]
    + ["surface_stiffness_lower_n_per_m", "pulses_used", "tool_stiffness_n_per_m", "contacts"]
    + [f"contact_{k}" for k in CONTACT_KEYS]
    + ["warnings", "time_s", "resumed", "label", "agrees"]
)


def row_from(name: str, log: str, status: str, reason: str | None, exit_code: int, time_s: float | None,
             report: Mapping[str, Any] | None, resumed: bool = False) -> dict[str, Any]:
    """The summary's row of one log: its identity and status, and what its report says."""
    row: dict[str, Any] = dict.fromkeys(ROW_FIELDS)
    row.update(log=log, name=name, status=status, reason=reason, exit_code=exit_code,
               time_s=None if time_s is None else round(time_s, 3), resumed=resumed)
    if report is None:
        return row
    surface = report["surface"]
    row.update(format=report["source"]["format"], duration_s=report["source"]["duration_s"],
               impacts=len(report["impacts"]), material=surface["material"], confidence=surface["confidence"],
               surface_stiffness_lower_n_per_m=surface.get("surface_stiffness_lower_n_per_m"),
               pulses_used=surface.get("pulses_used"), contacts=len(report["contacts"]),
               tool_stiffness_n_per_m=report["vehicle"]["tool_stiffness_n_per_m"],
               warnings=len(report["warnings"]))
    for key, _ in ESTIMATES:
        row[key] = surface.get(key)
        ci = surface.get(f"{key}_ci") or [None, None]
        row[f"{key}_ci_low"], row[f"{key}_ci_high"] = ci
    contact = report.get("contact") or {}
    for k in CONTACT_KEYS:
        row[f"contact_{k}"] = contact.get(k)
    return row


def verdict(row: dict[str, Any]) -> str:
    return row["material"] or NO_ESTIMATE


def _spread(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "median": None, "min": None, "max": None, "std": None}
    return {"n": len(values), "median": statistics.median(values), "min": min(values), "max": max(values),
            "std": statistics.stdev(values) if len(values) > 1 else None}


def per_material(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """By verdict: how many logs, and the spread of their surface estimates."""
    out: dict[str, dict[str, Any]] = {}
    for row in rows:
        if row["status"] != "ok":
            continue
        entry = out.setdefault(verdict(row), {"logs": 0, "rows": []})
        entry["logs"] += 1
        entry["rows"].append(row)
    for entry in out.values():
        group = entry.pop("rows")
        for key, _ in ESTIMATES:
            entry[key] = _spread([r[key] for r in group if r[key] is not None])
    return dict(sorted(out.items()))


@dataclass
class Confusion:
    """Rows: the labels; columns: the verdicts. Failed logs are counted apart."""

    labels: list[str]
    verdicts: list[str]
    counts: dict[tuple[str, str], int] = field(default_factory=dict)
    failed: int = 0
    unlabelled: int = 0

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    @property
    def correct(self) -> int:
        return sum(n for (label, v), n in self.counts.items() if label == v)

    @property
    def accuracy(self) -> float | None:
        return self.correct / self.total if self.total else None

    def matrix(self) -> list[list[int]]:
        return [[self.counts.get((a, b), 0) for b in self.verdicts] for a in self.labels]

    def to_dict(self) -> dict[str, Any]:
        return {"labels": self.labels, "verdicts": self.verdicts, "matrix": self.matrix(),
                "logs": self.total, "correct": self.correct, "accuracy": self.accuracy,
                "failed": self.failed, "unlabelled": self.unlabelled}


def confusion(rows: list[dict[str, Any]], materials: list[str]) -> Confusion:
    """The labelled rows against their verdicts, in the library's order of materials."""
    labelled = [r for r in rows if r["label"]]
    ok = [r for r in labelled if r["status"] == "ok"]
    names = list(materials)
    names += sorted({r["label"] for r in labelled} - set(names))
    verdicts = names + [v for v in ("unknown", NO_ESTIMATE) if any(verdict(r) == v for r in ok)]
    verdicts += sorted({verdict(r) for r in ok} - set(verdicts))
    labels = [n for n in names if any(r["label"] == n for r in labelled)]
    c = Confusion(labels, verdicts, failed=len(labelled) - len(ok), unlabelled=len(rows) - len(labelled))
    for r in ok:
        key = (r["label"], verdict(r))
        c.counts[key] = c.counts.get(key, 0) + 1
    return c


def disagreements(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{"log": r["log"], "label": r["label"], "material": verdict(r), "confidence": r["confidence"]}
            for r in rows if r["label"] and r["status"] == "ok" and verdict(r) != r["label"]]


def summary_dict(rows: list[dict[str, Any]], materials: list[str], labelled: bool, wall_s: float,
                 interrupted: bool, warnings: list[str], planned: int | None = None) -> dict[str, Any]:
    """`rows`: the finished logs; `planned`: how many the batch had (more, when interrupted)."""
    failed = sum(r["status"] != "ok" for r in rows)
    planned = len(rows) if planned is None else planned
    out: dict[str, Any] = {
        "schema_version": SCHEMA_VERSION,
        "totals": {"logs": len(rows), "ok": len(rows) - failed, "failed": failed, "not_run": planned - len(rows),
                   "interrupted": interrupted, "wall_time_s": round(wall_s, 3)},
        "logs": rows,
        "materials": per_material(rows),
        "warnings": warnings,
    }
    if labelled:
        out["labels"] = {"confusion": confusion(rows, materials).to_dict(), "disagreements": disagreements(rows)}
    return out


# -- text --------------------------------------------------------------------------
def _fmt(x: Any, spec: str = ".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return format(x, spec) if math.isfinite(x) else "-"
    return str(x)


def _interval(row: dict[str, Any], key: str, spec: str) -> str:
    v = row[key]
    if v is None:
        if key == "surface_stiffness_n_per_m" and row["surface_stiffness_lower_n_per_m"]:
            return f"≥ {row['surface_stiffness_lower_n_per_m']:.3g}"
        return "-"
    lo, hi = row[f"{key}_ci_low"], row[f"{key}_ci_high"]
    return f"{v:{spec}}" + (f" [{lo:{spec}}, {hi:{spec}}]" if lo is not None and hi is not None else "")


LOG_HEAD = ["log", "status", "s", "impacts", "material", "conf.", "e_s [95%]", "K_t N/m [95%]", "K_e N/m [95%]",
            "CoR [95%]", "contact N (RMS)", "warn."]


def _log_cells(row: dict[str, Any]) -> list[str]:
    status = row["status"] + (" (resumed)" if row["resumed"] else "")
    if row["status"] != "ok":
        status = f"failed: {row['reason']}"
        return [row["name"], status] + ["-"] * (len(LOG_HEAD) - 2)
    contact = "-"
    if row["contact_mean_force_n"] is not None:
        contact = f"{row['contact_mean_force_n']:.3g} ({_fmt(row['contact_force_error_rms_n'])})"
    return [row["name"], status, _fmt(row["duration_s"], ".1f"), _fmt(row["impacts"]), verdict(row),
            _fmt(row["confidence"], ".2f"), _interval(row, "cor_surface", ".3f"),
            _interval(row, "contact_stiffness_n_per_m", ".3g"), _interval(row, "surface_stiffness_n_per_m", ".3g"),
            _interval(row, "cor", ".3f"), contact, _fmt(row["warnings"])]


def _table(head: list[str], rows: list[list[str]], markdown: bool) -> list[str]:
    if markdown:
        esc = [[c.replace("|", "\\|") for c in r] for r in rows]
        return ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)] + ["| " + " | ".join(r) + " |" for r in esc]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    return ["  ".join(h.ljust(w) for h, w in zip(head, widths)).rstrip()] + [
        "  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]


def _material_rows(summary: dict[str, Any]) -> list[list[str]]:
    out = []
    for name, entry in summary["materials"].items():
        cells = [name, str(entry["logs"])]
        for key, _ in ESTIMATES:
            s = entry[key]
            spec = ".3f" if key.startswith("cor") else ".3g"
            cells.append("-" if not s["n"] else f"{s['median']:{spec}} ({s['min']:{spec}} – {s['max']:{spec}})")
        out.append(cells)
    return out


MATERIAL_HEAD = ["verdict", "logs"] + [f"{short} median (min – max)" for _, short in ESTIMATES]


def render(summary: dict[str, Any], markdown: bool = False, figures: dict[str, str] | None = None) -> str:
    """The summary as a terminal table or as `summary.md`."""
    figures = figures or {}
    t = summary["totals"]
    stopped = f", interrupted with {t['not_run']} not run" if t["interrupted"] else ""
    head = f"{t['logs']} logs: {t['ok']} ok, {t['failed']} failed{stopped} ({t['wall_time_s']:.1f} s)"
    out = ["# inspectfly batch", "", head, ""] if markdown else [head, ""]
    out += (["## Logs", ""] if markdown else []) + _table(LOG_HEAD, [_log_cells(r) for r in summary["logs"]], markdown)
    out += [""] + (["## Materials", ""] if markdown else ["by verdict"])
    out += _table(MATERIAL_HEAD, _material_rows(summary), markdown)
    if figures.get("surfaces"):
        out += ["", f"![every log's surface in the e_s–K_t plane, over the library's materials]({figures['surfaces']})"]
    labels = summary.get("labels")
    if labels:
        c = labels["confusion"]
        acc = "-" if c["accuracy"] is None else f"{c['accuracy']:.1%}"
        out += ["", "## Labels" if markdown else "labels",
                *([""] if markdown else []),
                f"accuracy {acc} ({c['correct']} of {c['logs']} labelled logs analysed; {c['failed']} labelled "
                f"logs failed, {c['unlabelled']} logs without a label)", ""]
        out += _table(["label \\ verdict", *c["verdicts"]],
                      [[label, *map(str, counts)] for label, counts in zip(c["labels"], c["matrix"])], markdown)
        if figures.get("confusion"):
            out += ["", f"![confusion matrix]({figures['confusion']})"]
        if labels["disagreements"]:
            out += ["", "### Disagreements" if markdown else "disagreements", *([""] if markdown else [])]
            out += _table(["log", "label", "verdict", "confidence"],
                          [[d["log"], d["label"], d["material"], _fmt(d["confidence"], ".2f")]
                           for d in labels["disagreements"]], markdown)
    if summary["warnings"]:
        out += ["", "## Warnings" if markdown else "warnings", *([""] if markdown else [])]
        out += [f"- {w}" for w in summary["warnings"]]
    return "\n".join(out) + "\n"


def summary_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, ROW_FIELDS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if v is None else v) for k, v in row.items()})
    return buf.getvalue()


def summary_json(summary: dict[str, Any]) -> str:
    return json.dumps(summary, indent=2, ensure_ascii=False) + "\n"
