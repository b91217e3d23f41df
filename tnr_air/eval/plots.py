"""Pictures of an evaluation: cumulative shift-error curves and recall@N curves, one line per extractor."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tnr_air.eval.shift_eval import VprRanks
from tnr_air.plotting import pyplot, save

# the thresholds `eval shift` reports
SHIFT_LIMITS_PX = (20, 35)


def plot_shift_errors(errors: dict[str, np.ndarray], path: Path, title: str = "") -> Path:
    """Share of pairs whose |dx| (left) and |dy| (right) error is at most the x value, per extractor.
    `errors`: extractor -> (pairs, 2) array of |dx|, |dy| errors (inf: no shift)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    limit = np.linspace(0, 100, 401)
    for name, err in errors.items():
        for axis, ax in enumerate(axes):
            share = (err[:, axis][None, :] <= limit[:, None]).mean(axis=1)
            within = float(np.mean(err[:, axis] <= SHIFT_LIMITS_PX[0]))
            ax.plot(limit, share, lw=1.6, label=f"{name} ({within:.0%} within {SHIFT_LIMITS_PX[0]} px)")
    for axis, ax in enumerate(axes):
        for px in SHIFT_LIMITS_PX:
            ax.axvline(px, color="0.5", ls="--", lw=0.8)
        ax.set_xlabel(f"|{'dx' if axis == 0 else 'dy'} error| (px)")
        ax.set_xlim(0, 100)
        ax.set_ylim(0, 1.01)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of pairs")
    for ax in axes:
        ax.legend(fontsize=8, loc="lower right")
    n = next(iter(errors.values())).shape[0] if errors else 0
    fig.suptitle(title or f"Shift error, {n} pairs")
    return save(fig, path)


def plot_vpr_recall(ranks: dict[str, VprRanks], path: Path, title: str = "") -> Path:
    """recall@N (the true place among the N best) for N = 1..top_k, per extractor; the dashed line of the same
    colour is the share of queries whose place survived stage 1, the most stage 2 can reach."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, r in ranks.items():
        ns = np.arange(1, max(r.top_k, 1) + 1)
        recall = [float(np.mean((r.rank >= 0) & (r.rank < k))) for k in ns]
        line, = ax.plot(ns, recall, "-", lw=1.6, drawstyle="steps-post", label=f"{name} (recall@1 {recall[0]:.0%})")
        ax.axhline(float(np.mean(r.in_stage1)), color=line.get_color(), ls="--", lw=0.9)
    ax.set_xscale("log")
    ax.set_xlabel("N (candidates accepted)")
    ax.set_ylabel("recall@N")
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="lower right")
    n = len(next(iter(ranks.values())).rank) if ranks else 0
    ax.set_title(title or f"Place recognition, {n} queries (dashed: kept by stage 1)")
    return save(fig, path)


# the localisation modes as `eval localize --plot` shades them
MODE_COLOURS = {"initialising": "0.85", "tracking": "tab:green", "lost": "tab:red"}


def plot_localize(runs: list, path: Path, title: str = "") -> Path:
    """Estimated place (one line per seed) and true place (black) over the frames, one panel per start; the
    background is shaded by the first seed's mode (grey initialising, green tracking, red lost).
    `runs`: one extractor's list of tnr_air.eval.localize_eval.LocalizeRun."""
    plt = pyplot()
    starts = sorted({r.start for r in runs})
    fig, axes = plt.subplots(len(starts), 1, figsize=(9, 2.4 * len(starts) + 0.6), squeeze=False, sharex=True)
    for ax, start in zip(axes[:, 0], starts):
        mine = [r for r in runs if r.start == start]
        shaded = mine[0]
        for k, (frame, mode) in enumerate(zip(shaded.frames, shaded.mode)):
            ax.axvspan(frame - 0.5, frame + 0.5, color=MODE_COLOURS.get(mode, "white"), alpha=0.25, lw=0,
                       label=mode if mode not in shaded.mode[:k] else None)
        truth = np.array(shaded.truth, float)
        if (truth >= 0).any():
            ax.plot(shaded.frames, np.where(truth >= 0, truth, np.nan), "k-", lw=2.2, alpha=0.6, label="true place")
        for r in mine:
            ax.plot(r.frames, r.node, ".-", ms=2.5, lw=0.8, label=f"estimate, seed {r.seed}")
        ax.set_ylabel("place")
        ax.set_title(f"start at frame {start}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=3, loc="upper left")
    axes[-1, 0].set_xlabel("repeat frame")
    fig.suptitle(title or "Localisation along the route")
    return save(fig, path)


def plot_experiences(results: list, path: Path, title: str = "") -> Path:
    """Median (line) and worst (markers) |dx error| per session, the route that learns beside the taught-only
    one. `results`: tnr_air.eval.experiences_eval.SessionResult, in session order."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    for learn, colour, label in ((True, "tab:green", "learns"), (False, "tab:grey", "taught only")):
        mine = [r for r in results if r.learn == learn]
        x = np.arange(len(mine))
        err = [np.where(np.isfinite(r.dx_err), r.dx_err, np.nan) for r in mine]
        ax.plot(x, [np.nanmedian(e) for e in err], "-o", color=colour, ms=3, label=f"{label}: median")
        ax.plot(x, [np.nanmax(e) for e in err], "v", color=colour, ms=6, label=f"{label}: worst")
        ax.set_xticks(x, [r.session for r in mine], rotation=45, ha="right", fontsize=8)
    for px in SHIFT_LIMITS_PX:
        ax.axhline(px, color="0.5", ls="--", lw=0.8)
    ax.set_ylabel("|dx error| (px)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "Shift error per session")
    fig.tight_layout()
    return save(fig, path)
