"""Render the shipped ict_head regions to docs/images/regions.png (front, left side, back).

    xvfb-run -a python3 scripts/render_regions.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyvista as pv

from symfactor_core.clinical.regions import load_regions
from symfactor_core.datasets import load_dataset


def main() -> None:
    head = load_dataset("ict_head")
    reg = load_regions()
    f = head.faces
    mesh = pv.PolyData(head.vertices, np.c_[np.full(len(f), 3), f].ravel())
    mesh["region"] = reg.label.astype(float)
    p = pv.Plotter(off_screen=True, shape=(1, 3), window_size=(1800, 760), border=False)
    cams = {"front": (0, 0, 500), "subject's left": (500, 20, 40), "back": (0, 0, -500)}
    for k, (title, pos) in enumerate(cams.items()):
        p.subplot(0, k)
        p.set_background("white")
        p.add_mesh(mesh, scalars="region", cmap="tab20", clim=[0, 19], show_scalar_bar=False, smooth_shading=True)
        p.camera_position = [pos, (0, -15, 10), (0, 1, 0)]
        p.camera.zoom(0.8)
        p.add_text(title, position="upper_left", font_size=12, color="black")
    p.subplot(0, 2)
    p.add_legend([(n, _tab20(k)) for k, n in enumerate(reg.names)], bcolor="white", size=(0.22, 0.42),
                 loc="lower right", face="rectangle")
    out = Path(__file__).resolve().parents[1] / "docs" / "images" / "regions.png"
    p.screenshot(str(out))
    p.close()
    print(f"wrote {out}")


def _tab20(k: int) -> str:
    import matplotlib

    r, g, b, _ = matplotlib.colormaps["tab20"](k / 19.0 * (19.0 / 20.0) + 0.5 / 20.0)
    return f"#{int(r * 255):02x}{int(g * 255):02x}{int(b * 255):02x}"


if __name__ == "__main__":
    main()
