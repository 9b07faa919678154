"""Write resources/data/ict_head_regions.npz from the shipped ict_head template.

    python3 scripts/make_regions.py

The derivation is :func:`symfactor_core.clinical.regions.derive_ict_regions`;
tests/test_clinical_regions.py checks that the shipped file equals it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from symfactor_core.clinical.regions import REGION_NAMES, derive_ict_regions
from symfactor_core.datasets import load_dataset
from symfactor_core.files import atomic_write


def main() -> None:
    ds = load_dataset("ict_head")
    label = derive_ict_regions(ds.vertices, ds.faces, ds.topology, ds.landmarks)
    out = Path(__file__).resolve().parents[1] / "resources" / "data" / "ict_head_regions.npz"

    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, label=label, names=np.array(REGION_NAMES))

    atomic_write(out, write, overwrite=True, what="regions")
    print(f"wrote {out}: " + ", ".join(f"{n} {int(np.sum(label == k))}" for k, n in enumerate(REGION_NAMES)))


if __name__ == "__main__":
    main()
