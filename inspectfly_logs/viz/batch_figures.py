"""A batch's figures: every surface in the `e_s`–`K_t` plane over the library's
material regions (`surfaces.png`), and the confusion matrix (`confusion.png`).

The library's regions are in `e_s` and `K_e`; a flight measures `K_t`, the tool spring
`K_u` and the surface in series, so a region is drawn at `K_t = K_u·K_e/(K_u + K_e)`
for the batch's median `K_u` (the title says which).
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from ..config.materials import Material
from .figures import DPI, _save

MATERIAL_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                   "#bcbd22", "#17becf"]
OTHER_COLOR = "#444444"


def _series(k_tool: float, k_surface: float) -> float:
    return k_tool * k_surface / (k_tool + k_surface)


def surfaces_figure(rows: list[dict[str, Any]], library: dict[str, Material], path: Path) -> Path:
    ok = [r for r in rows if r["status"] == "ok" and r["cor_surface"] is not None
          and r["contact_stiffness_n_per_m"] is not None]
    tools = [r["tool_stiffness_n_per_m"] for r in rows if r["status"] == "ok" and r["tool_stiffness_n_per_m"]]
    fig = Figure(figsize=(8.5, 6.0), dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    colors = {name: MATERIAL_COLORS[k % len(MATERIAL_COLORS)] for k, name in enumerate(library)}
    k_tool = statistics.median(tools) if tools else None
    if k_tool:
        for name, m in library.items():
            lo, hi = (_series(k_tool, k) for k in m.stiffness_range)
            ax.fill_between(m.cor_range, lo, hi, color=colors[name], alpha=0.15, lw=0)
            ax.text(m.cor_range[0], hi, f" {name}", color=colors[name], fontsize=8, va="top")
    for name in sorted({r["material"] or "(none)" for r in ok}):
        group = [r for r in ok if (r["material"] or "(none)") == name]
        x = np.array([r["cor_surface"] for r in group])
        y = np.array([r["contact_stiffness_n_per_m"] for r in group])
        xerr = np.array([[r["cor_surface"] - (r["cor_surface_ci_low"] or r["cor_surface"]) for r in group],
                         [(r["cor_surface_ci_high"] or r["cor_surface"]) - r["cor_surface"] for r in group]])
        yerr = np.array([[r["contact_stiffness_n_per_m"] - (r["contact_stiffness_n_per_m_ci_low"]
                                                             or r["contact_stiffness_n_per_m"]) for r in group],
                         [(r["contact_stiffness_n_per_m_ci_high"] or r["contact_stiffness_n_per_m"])
                          - r["contact_stiffness_n_per_m"] for r in group]])
        ax.errorbar(x, y, xerr=np.clip(xerr, 0, None), yerr=np.clip(yerr, 0, None), fmt="o", ms=4, capsize=2,
                    lw=0.8, color=colors.get(name, OTHER_COLOR), label=f"{name} ({len(group)})")
    ax.set_yscale("log")
    ax.set_xlabel("surface CoR e_s")
    ax.set_ylabel("contact stiffness K_t (N/m)")
    spread = ""
    if tools and max(tools) > 1.01 * min(tools):
        spread = f" (the logs' K_u range {min(tools):.3g}–{max(tools):.3g})"
    where = f"regions drawn for K_u = {k_tool:.3g} N/m, the batch's median{spread}" if k_tool else "no K_u"
    ax.set_title(f"{len(ok)} surfaces, by verdict, with their 95% intervals\n{where}", fontsize=9)
    if ok:
        ax.legend(fontsize=8, loc="best", title="verdict", title_fontsize=8)
    ax.grid(True, which="both", alpha=0.25)
    return _save(fig, path)


def confusion_figure(confusion: dict[str, Any], path: Path) -> Path:
    matrix = np.array(confusion["matrix"], dtype=float).reshape(len(confusion["labels"]), len(confusion["verdicts"]))
    fig = Figure(figsize=(1.2 + 0.8 * max(len(confusion["verdicts"]), 2), 1.2 + 0.7 * max(len(confusion["labels"]), 2)),
                 dpi=DPI, layout="constrained")
    ax = fig.add_subplot()
    totals = matrix.sum(axis=1, keepdims=True)
    share = np.divide(matrix, totals, out=np.zeros_like(matrix), where=totals > 0)
    ax.imshow(share, cmap="Blues", vmin=0.0, vmax=1.0, aspect="auto")
    for i in range(matrix.shape[0]):
        for j in range(matrix.shape[1]):
            if matrix[i, j]:
                ax.text(j, i, f"{int(matrix[i, j])}", ha="center", va="center", fontsize=9,
                        color="white" if share[i, j] > 0.6 else "black")
    ax.set_xticks(range(len(confusion["verdicts"])), confusion["verdicts"], rotation=30, ha="right", fontsize=8)
    ax.set_yticks(range(len(confusion["labels"])), confusion["labels"], fontsize=8)
    ax.set_xlabel("verdict")
    ax.set_ylabel("label")
    acc = confusion["accuracy"]
    ax.set_title(f"accuracy {acc:.1%} over {confusion['logs']} labelled logs" if acc is not None else "no labelled log",
                 fontsize=9)
    return _save(fig, path)
