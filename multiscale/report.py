"""Tables, heatmaps and the bins CSV of one run (paper Tables 1/2 and Figs. 6/7)."""
from __future__ import annotations

import io

import matplotlib.pyplot as plt
import numpy as np

from .atomic import save_figure, write_text
from .binning import COMPONENTS, BinGrid

PAPER = {
    # The paper's Tables 1/2 and its radii (MPa, mm): what our runs are compared against.
    "fixed": {"circumferential": (0.0229, 0.0203, 12.80), "radial": (-0.0049, 0.0006, 116.10),
              "axial": (0.0069, 0.0065, 23.00)},
    "free": {"circumferential": (0.0225, 0.0206, 25.40), "radial": (-0.0049, -0.0043, 100.30),
             "axial": (0.0001, 0.0044, 6764.60)},
    "radii": {"fe_inner": 1.47, "fe_outer": 2.43, "ab_inner": 1.47, "ab_outer": 2.45},
}


#: kPa per mmHg
KPA_PER_MMHG = 0.133322


def table_markdown(stress: dict, radii: dict, ends: str, pressure_kpa: float | None = None,
                   warnings=()) -> str:
    """The comparison table of one BC case, with the paper's figures beside ours; its title
    names the lumen pressure (kPa), and `warnings` (a result kept with
    --allow-unconverged) come first."""
    label = "ends constrained to the cross-sectional plane" if ends == "fixed" else "unconstrained ends"
    pressure = "" if pressure_kpa is None else \
        f"{pressure_kpa:g} kPa ({pressure_kpa / KPA_PER_MMHG:.0f} mmHg), "
    lines = [f"**Warning: {'; '.join(warnings)}**", ""] if warnings else []
    lines += [f"### Intramural stress, FE vs AB, {pressure}media, {label}", "",
             "| component | mean FE (MPa) | mean AB (MPa) | average inaccuracy | robust inaccuracy "
             "| paper FE | paper AB | paper inaccuracy |",
             "|---|---|---|---|---|---|---|---|"]
    for name in COMPONENTS:
        s = stress[name]
        p = PAPER[ends][name]
        lines.append(f"| {name} | {s['fe_mean_mpa']:.4f} | {s['ab_mean_mpa']:.4f} | "
                     f"{s['average_inaccuracy_pct']:.1f} % | {s['robust_inaccuracy_pct']:.1f} % | "
                     f"{p[0]:.4f} | {p[1]:.4f} | {p[2]:.1f} % |")
    pr = PAPER["radii"]
    lines += ["", "| radius | FE (mm) | AB (mm) | paper FE | paper AB |", "|---|---|---|---|---|",
              f"| inner | {radii['fe_inner']:.4f} | {radii['ab_inner']:.4f} | {pr['fe_inner']} | "
              f"{pr['ab_inner']} |",
              f"| outer | {radii['fe_outer']:.4f} | {radii['ab_outer']:.4f} | {pr['fe_outer']} | "
              f"{pr['ab_outer']} |", ""]
    return "\n".join(lines)


def write_bins_csv(path, grid: BinGrid, fe_mean, fe_count, ab_mean, ab_count) -> None:
    """One row per bin: centre (x, r) mm, counts, FE and AB means of each component (MPa)."""
    buf = io.StringIO()
    header = ["x_mm", "r_mm", "fe_count", "ab_count"]
    header += [f"fe_{c}_mpa" for c in COMPONENTS] + [f"ab_{c}_mpa" for c in COMPONENTS]
    buf.write(",".join(header) + "\n")
    xc = grid.x0 + grid.size * (np.arange(grid.nx) + 0.5)
    rc = grid.r0 + grid.size * (np.arange(grid.nr) + 0.5)
    for i in range(grid.nx):
        for j in range(grid.nr):
            row = [f"{xc[i]:.4f}", f"{rc[j]:.4f}", str(int(fe_count[i, j])), str(int(ab_count[i, j]))]
            row += [f"{v:.6e}" for v in fe_mean[i, j]] + [f"{v:.6e}" for v in ab_mean[i, j]]
            buf.write(",".join(row) + "\n")
    write_text(path, buf.getvalue())


def write_heatmaps(path, grid: BinGrid, fe_mean, ab_mean, title: str) -> None:
    """Paper Fig. 6/7: per component (rows) FE and AB (columns), each with its colour bar.

    FE and AB of one component share a colour scale so that the two can be compared by eye.
    """
    fig, axes = plt.subplots(3, 2, figsize=(10, 9), constrained_layout=True)
    extent = [grid.x_edges[0], grid.x_edges[-1], grid.r_edges[0], grid.r_edges[-1]]  # nominal edges
    for c, name in enumerate(COMPONENTS):
        both = np.concatenate([fe_mean[..., c].ravel(), ab_mean[..., c].ravel()])
        both = both[np.isfinite(both)]
        vmin, vmax = (float(both.min()), float(both.max())) if both.size else (0.0, 1.0)
        for k, (label, data) in enumerate((("FE", fe_mean), ("AB", ab_mean))):
            ax = axes[c, k]
            im = ax.imshow(data[..., c].T, origin="lower", extent=extent, aspect="auto",
                           vmin=vmin, vmax=vmax, cmap="viridis")
            ax.set_title(f"{label}: {name} stress")
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("r (mm)")
            fig.colorbar(im, ax=ax, label="MPa")
    fig.suptitle(title)
    save_figure(fig, path)
