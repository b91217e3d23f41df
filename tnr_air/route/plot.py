"""Pictures of a route: the path from above with its nodes, and a contact sheet of node images."""

from __future__ import annotations

import math
import os

import cv2
import numpy as np

from tnr_air.plotting import pyplot
from tnr_air.route.store import RouteMap


def plot_route(route: RouteMap, out_png: str | os.PathLike) -> None:
    """The route from above (east to the right, north up) with its nodes coloured by distance."""
    plt = pyplot()
    poses = route.poses()
    d = route.distances
    fig, ax = plt.subplots(figsize=(7, 7), dpi=100)
    try:
        if len(poses):
            ax.plot(poses[:, 1], poses[:, 0], "-", color="0.6", lw=1, zorder=1)
            sc = ax.scatter(poses[:, 1], poses[:, 0], c=d, s=14, cmap="viridis", zorder=2)
            fig.colorbar(sc, ax=ax, label="distance along route (m)", shrink=0.8)
            # heading ticks, at most ~40 so long routes stay legible
            step = max(1, len(poses) // 40)
            p = poses[::step]
            scale = 0.03 * max(np.ptp(poses[:, 0]), np.ptp(poses[:, 1]), 1.0)
            ax.quiver(p[:, 1], p[:, 0], np.sin(p[:, 3]) * scale, np.cos(p[:, 3]) * scale, angles="xy",
                      scale_units="xy", scale=1, width=0.003, color="tab:red", zorder=3)
            ax.annotate("start", (poses[0, 1], poses[0, 0]), textcoords="offset points", xytext=(5, 5))
            ax.annotate(f"end ({len(poses) - 1})", (poses[-1, 1], poses[-1, 0]), textcoords="offset points",
                        xytext=(5, 5))
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("y, east / right (m)")
        ax.set_ylabel("x, north / ahead (m)")
        length = float(d[-1] - d[0]) if d.size else 0.0
        ax.set_title(f"{route.path.name}: {len(route)} nodes, {length:.1f} m")
        ax.grid(True, alpha=0.3)
        fig.savefig(os.fspath(out_png))
    finally:
        plt.close(fig)


def contact_sheet(route: RouteMap, out_png: str | os.PathLike, max_images: int = 48, columns: int = 8,
                  tile_px: int = 160) -> list[int]:
    """Evenly spaced node images in a grid, each labelled with its index and distance. Returns the indices."""
    n = len(route)
    if n == 0:
        cv2.imwrite(os.fspath(out_png), np.full((tile_px, tile_px, 3), 255, np.uint8))
        return []
    indices = sorted(set(np.linspace(0, n - 1, min(n, max_images)).round().astype(int).tolist()))
    cols = min(columns, len(indices))
    rows = math.ceil(len(indices) / cols)
    m = route.metadata
    tile_h = max(1, round(tile_px * m.working_height / m.working_width))
    sheet = np.full((rows * tile_h, cols * tile_px, 3), 255, np.uint8)
    d = route.distances
    for k, i in enumerate(indices):
        tile = cv2.resize(route.image(i), (tile_px, tile_h), interpolation=cv2.INTER_AREA)
        label = f"{i}  {d[i]:.1f} m"
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(tile, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        r, c = divmod(k, cols)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_px:(c + 1) * tile_px] = tile
    cv2.imwrite(os.fspath(out_png), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    return indices
