"""Pictures of flights: the demo's report and `tnr-air report LOG` for a flight log."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tnr_air.plotting import pyplot, save


def demo_report(out_dir: Path, taught_xy: np.ndarray, rows: list[dict]) -> list[Path]:
    """top_view.png, deviation.png, localisation.png and report.md in out_dir."""
    plt = pyplot()
    out = []
    fig, ax = plt.subplots(figsize=(7, 6))
    # NED: x north (up on the page), y east (right)
    ax.plot(taught_xy[:, 1], taught_xy[:, 0], "k-", lw=3, alpha=0.35, label="taught path")
    for r in rows:
        xy = np.array(r["series"]["xy"]) if r["series"]["xy"] else np.zeros((0, 2))
        if len(xy):
            ax.plot(xy[:, 1], xy[:, 0], lw=1.2, label=r["scenario"])
            ax.plot(xy[0, 1], xy[0, 0], "o", ms=4, color=ax.lines[-1].get_color())
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Top view: taught path and repeats (ground truth)")
    out.append(save(fig, out_dir / "top_view.png"))

    fig, ax = plt.subplots(figsize=(8, 4))
    for r in rows:
        s = r["series"]
        ax.plot(s["true_m"], np.array(s["dev_m"]) * 100, lw=1, label=r["scenario"])
    ax.set_xlabel("distance along the taught path (m)")
    ax.set_ylabel("deviation (cm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Deviation from the taught path")
    out.append(save(fig, out_dir / "deviation.png"))

    fig, axes = plt.subplots(len(rows), 1, figsize=(8, 2.3 * len(rows)), sharex=True, squeeze=False)
    for ax, r in zip(axes[:, 0], rows):
        s = r["series"]
        ax.plot(s["t"], s["true_m"], "k-", lw=2, alpha=0.4, label="true")
        ax.plot(s["t"], s["est_m"], "-", lw=1, label="estimate")
        lost = np.array([m != "tracking" for m in s["mode"]])
        if lost.any():
            ax.fill_between(s["t"], 0, max(s["true_m"] + [1]), where=lost, color="red", alpha=0.1,
                            label="not tracking")
        ax.set_ylabel("m")
        ax.set_title(r["scenario"], fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle("Localisation along the route over time")
    out.append(save(fig, out_dir / "localisation.png"))

    lines = ["# tnr-air demo report", "", "| scenario | completed | mean dev (cm) | max dev (cm) | final error (cm) "
             "| loop Hz |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['scenario']} | {'yes' if r['completed'] else 'no'} | {r['mean_dev_cm']:.0f} | "
                     f"{r['max_dev_cm']:.0f} | {r['final_error_cm']:.0f} | {r['loop_hz']:.1f} |")
    lines += ["", "![top view](top_view.png)", "", "![deviation](deviation.png)", "",
              "![localisation](localisation.png)", ""]
    (out_dir / "report.md").write_text("\n".join(lines))
    out.append(out_dir / "report.md")
    return out


def log_report(log_path: Path, out_dir: Path, data: dict | None = None) -> list[Path]:
    """Distance estimate and confidence over time, shifts, commands (and ground truth when logged); `data`: the
    log as read_flight_log gave it, when the caller has read it already."""
    from tnr_air.flightlog import read_flight_log

    plt = pyplot()
    data = read_flight_log(log_path) if data is None else data
    steps = data["steps"]
    if not steps:
        raise ValueError(f"{log_path}: the flight log has no steps")
    out_dir.mkdir(parents=True, exist_ok=True)
    t = np.array([s["t_s"] for s in steps])

    def col(key):
        return np.array([np.nan if s.get(key) is None else s[key] for s in steps], float)

    fig, axes = plt.subplots(5, 1, figsize=(9, 12.5), sharex=True)
    axes[0].plot(t, col("distance_m"), label="estimate")
    truth = [s.get("true_pose") for s in steps]
    ref = None
    if data["route"] is not None and all(p is not None for p in truth):
        from tnr_air.eval.path import PathProgress, PathRef

        progress = PathProgress(PathRef(np.array(data["route"]["xy_m"])))
        axes[0].plot(t, [progress.update(p[:2]) for p in truth], "k-", alpha=0.4, lw=2,
                     label="true (along the taught nodes, step by step)")
    # where along the route the flight learned (experiences added) and where a learned view matched
    added = [s for s in steps if s.get("learned") == "added"]
    if added:
        axes[0].plot([s["t_s"] for s in added], [s["distance_m"] for s in added], "^", color="tab:red", ms=6,
                     label=f"experience added ({len(added)})")
    matched = [s for s in steps if (s.get("experience") or 0) > 0]
    if matched:
        axes[0].plot([s["t_s"] for s in matched], [s["distance_m"] for s in matched], ".", color="tab:purple",
                     ms=3, label="a learned view matched")
    axes[0].set_ylabel("along route (m)")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, col("confidence"), color="tab:green")
    axes[1].set_ylabel("confidence")
    axes[1].set_ylim(0, 1.05)
    axes[2].plot(t, col("dx_px"), label="dx")
    axes[2].plot(t, col("dy_px"), label="dy")
    axes[2].set_ylabel("shift (px)")
    axes[2].legend(fontsize=8)
    axes[3].plot(t, col("forward_m_s"), label="forward m/s")
    axes[3].plot(t, col("right_m_s"), label="right m/s")
    axes[3].plot(t, col("yaw_rate_rad_s"), label="yaw rate rad/s")
    axes[3].plot(t, col("down_m_s"), label="down m/s")
    axes[3].set_ylabel("command")
    axes[3].legend(fontsize=8)
    # the lateral offset from the images (right of the taught path positive), with its 1-sigma band
    lat, std = 100 * col("lateral_m"), 100 * col("lateral_std_m")
    axes[4].plot(t, lat, color="tab:blue", label="estimate (fused)")
    axes[4].fill_between(t, lat - std, lat + std, color="tab:blue", alpha=0.2, label="+-1 sigma")
    axes[4].plot(t, 100 * col("lateral_measured_m"), ".", ms=2, color="tab:orange", label="per-frame measurement")
    if ref is not None:
        axes[4].plot(t, [100 * ref.signed_offset(p[:2]) for p in truth], "k-", alpha=0.4, lw=2,
                     label="true (from the taught nodes)")
    axes[4].set_ylabel("right of the path (cm)")
    axes[4].set_xlabel("time (s)")
    axes[4].legend(fontsize=8)
    for ax in axes:
        ax.grid(alpha=0.3)
    # a log that ended early says so where the pictures are looked at, not only on the terminal
    fig.suptitle(f"Flight log {log_path.name}" + (f"\n{data['ended']}" if data.get("ended") else ""))
    return [save(fig, out_dir / f"{log_path.stem}_report.png")]


def lateral_summary(steps: list[dict]) -> str:
    """One line on the lateral offset of a flight log: how often it was measured and steered by, and its size."""
    frames = [s for s in steps if "lateral_status" in s]
    if not frames:
        return "lateral offset: not in this log (lateral correction off, or a log from before it)"
    measured = [s for s in frames if s.get("lateral_measured_m") is not None]
    usable = [s for s in frames if s.get("lateral_usable")]
    if not usable:
        return f"lateral offset: measured in {len(measured)} of {len(frames)} steps, never certain enough to steer by"
    offset = np.abs([s["lateral_m"] for s in usable])
    std = np.array([s["lateral_std_m"] for s in usable])
    return (f"lateral offset: measured in {100 * len(measured) / len(frames):.0f}% of {len(frames)} steps, steered by "
            f"in {100 * len(usable) / len(frames):.0f}%; |offset| median {100 * np.median(offset):.1f} cm, max "
            f"{100 * offset.max():.1f} cm; std median {100 * np.median(std):.1f} cm")


def experiences_summary(steps: list[dict]) -> str:
    """One line on what the flight learned and which views it matched (tnr_air/route/learning.py)."""
    if not any("experience" in s for s in steps):
        return "experiences: not in this log (a log from before routes learned)"
    added = [s for s in steps if s.get("learned") == "added"]
    frames = [s for s in steps if s.get("confirmed") and s.get("dx_px") is not None]
    learned_view = [s for s in frames if (s.get("experience") or 0) > 0]
    where = ", ".join(f"{s['distance_m']:.1f}" for s in added[:12]) + (" ..." if len(added) > 12 else "")
    passes = [s for s in steps if s.get("learned") == "matched"]
    tentative = [s for s in passes if s.get("learned_tentative") is not None]
    scores = [s["learned_score"] for s in added + passes if s.get("learned_score") is not None]
    line = (f"experiences: {len(added)} added while flying" + (f" at {where} m" if added else "")
            + (" (kept only if the flight completed)" if added else "")
            + f"; {len(passes)} node(s) passed matched an existing view well, "
              f"{sum((s.get('learned_experience') or 0) > 0 for s in passes)} of them a learned one"
            + (f", {len(tentative)} of them written as tentative views (kept where the flight was new as a whole)"
               if tentative else "")
            + (f"; median score {np.median(scores):.1f}" if scores else ""))
    if frames:
        views = sorted({s["experience"] for s in learned_view})
        line += (f"; a learned view matched in {100 * len(learned_view) / len(frames):.0f}% of {len(frames)} "
                 f"confirmed frames" + (f" (ids {' '.join(map(str, views[:12]))})" if views else ""))
    return line

