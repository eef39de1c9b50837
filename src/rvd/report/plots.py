"""The paper's figures from one or more runs (Figs. 2-4 and 7-10), as PNG files.

File names: ``fig2_translation``, ``fig3_rotation``, ``fig4_approximation_error`` per run, with a
suffix ``_<i>`` (the i-th run or bag, from 0, in the order given) when there are several;
``fig7_compare_r`` ... ``fig10_compare_omega`` overlay all runs and are drawn only for two or
more. :func:`caption` says what a file shows.
"""
from __future__ import annotations

import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rvd.sim.series import RunSeries  # noqa: E402

AXES = ("x", "y", "z")
GROUPS = {  # name: (state slice or None for the wrench, label, unit)
    "r": (slice(0, 3), "r", "m"),
    "sigma": (slice(3, 6), r"$\sigma$", "-"),
    "v": (slice(6, 9), "v", "m/s"),
    "omega": (slice(9, 12), r"$\omega$", "rad/s"),
}


def _components(ax, t, y, label, unit, prefix=""):
    for i in range(3):
        ax.plot(t, y[:, i], lw=1.0, label=f"{prefix}{label}$_{AXES[i]}$")
    ax.set_ylabel(f"{label} [{unit}]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=3)


def figure_states(run: RunSeries, which: str, path: Path) -> Path:
    """Fig. 2 (which='translation': r, v, f) or Fig. 3 (which='rotation': sigma, omega, tau)."""
    a, b, uname, ulab, us = (("r", "v", "N", "f", slice(0, 3)) if which == "translation"
                             else ("sigma", "omega", "N m", r"$\tau$", slice(3, 6)))
    fig, axs = plt.subplots(3, 1, figsize=(7, 7.5), sharex=True)
    for ax, g in zip(axs[:2], (a, b)):
        sl, lab, unit = GROUPS[g]
        _components(ax, run.t, run.x[:, sl], lab, unit)
    axs[2].step(run.t[:-1], run.u[:, us], where="post", lw=0.8)
    axs[2].set_ylabel(f"{ulab} [{uname}]")
    axs[2].grid(True, alpha=0.3)
    axs[2].legend([f"{ulab}$_{c}$" for c in AXES], fontsize=7, ncol=3, loc="upper right")
    axs[2].set_xlabel("t [s]")
    fig.suptitle(
        f"{run.label}: "
        f"{'relative position, velocity, force' if which == 'translation' else 'relative attitude, rate, torque'}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_approximation_error(run: RunSeries, err: np.ndarray, path: Path) -> Path:
    """Fig. 4: the residual of the lumped uncertainty after the network's compensation, per axis."""
    fig, axs = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    for ax, sl, lab in ((axs[0], slice(0, 3), "force [N]"), (axs[1], slice(3, 6), "torque [N m]")):
        ax.plot(run.t[:-1], err[:, sl], lw=0.8)
        ax.set_ylabel(f"residual {lab}")
        ax.grid(True, alpha=0.3)
        ax.legend([f"$\\epsilon_{c}$" for c in AXES], fontsize=7, ncol=3, loc="upper right")
    axs[1].set_xlabel("t [s]")
    fig.suptitle(f"{run.label}: d* minus the applied compensation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_comparison(runs: list[RunSeries], group: str, path: Path) -> Path:
    """Figs. 7-10: one state group (r, sigma, v, omega) of several runs, overlaid; plus the norm on a log axis."""
    sl, lab, unit = GROUPS[group]
    fig, axs = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    for run in runs:
        y = run.x[:, sl]
        for i in range(3):
            axs[i].plot(run.t, y[:, i], lw=1.0, label=run.label)
        axs[3].semilogy(run.t, np.maximum(np.linalg.norm(y, axis=1), 1e-12), lw=1.0, label=run.label)
    for i in range(3):
        axs[i].set_ylabel(f"{lab}$_{AXES[i]}$ [{unit}]")
    axs[3].set_ylabel(f"|{lab}| [{unit}]")
    for ax in axs:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axs[3].set_xlabel("t [s]")
    fig.suptitle(f"comparison of {lab}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_CAPTIONS = {
    "fig2_translation": "Fig. 2{of}: relative position r [m] and velocity v [m/s] (pursuer_body components) and the "
                        "applied control force f [N], against time",
    "fig3_rotation": "Fig. 3{of}: attitude sigma (MRP of pursuer_body relative to target_lvlh), angular rate omega "
                     "[rad/s] and the applied control torque tau [N m], against time",
    "fig4_approximation_error": "Fig. 4{of}: what remains of the lumped uncertainty d* after the network's and the "
                                "robust term's compensation, force [N] and torque [N m] per axis",
    "fig7_compare_r": "Fig. 7: relative position r of every run overlaid, per axis, and its norm on a log scale",
    "fig8_compare_sigma": "Fig. 8: attitude sigma of every run overlaid, per axis, and its norm on a log scale",
    "fig9_compare_v": "Fig. 9: relative velocity v of every run overlaid, per axis, and its norm on a log scale",
    "fig10_compare_omega": "Fig. 10: angular rate omega of every run overlaid, per axis, and its norm on a log scale",
}


def caption(path: Path, labels: list[str]) -> str:
    """What the figure file ``path`` of :func:`figure_set` shows (``labels``: the runs', in order)."""
    m = re.fullmatch(r"(fig\d+_[a-z_]+?)(?:_(\d+))?\.png", Path(path).name)
    if not m or m.group(1) not in _CAPTIONS:
        return Path(path).name
    i = int(m.group(2)) if m.group(2) is not None else (0 if len(labels) == 1 else None)
    of = f" ({labels[i]})" if i is not None and i < len(labels) else ""
    return _CAPTIONS[m.group(1)].format(of=of)


def figure_set(runs: list[RunSeries], out_dir: Path, approx_errors: dict[int, np.ndarray] | None = None) -> list[Path]:
    """Figs. 2-4 per run (suffix _<i> when several), Figs. 7-10 overlaying the runs when there are two or more."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []
    for i, run in enumerate(runs):
        tag = "" if len(runs) == 1 else f"_{i}"
        files.append(figure_states(run, "translation", out_dir / f"fig2_translation{tag}.png"))
        files.append(figure_states(run, "rotation", out_dir / f"fig3_rotation{tag}.png"))
        if approx_errors and i in approx_errors:
            files.append(figure_approximation_error(run, approx_errors[i],
                                                    out_dir / f"fig4_approximation_error{tag}.png"))
    for num, group in zip((7, 8, 9, 10), ("r", "sigma", "v", "omega")):
        if len(runs) < 2:
            break                                  # one run: a "comparison" of one line says nothing
        files.append(figure_comparison(runs, group, out_dir / f"fig{num}_compare_{group}.png"))
    return files
