"""The same plans on a box and on the same patch as a height field, in a collected dataset.

The default dataset holds the planar and inclined zero-shot plans twice: on the boxes and on
the patches compiled as height fields (same seeds, same plans). The label is a property of the
skill and the surface, not of how the surface is compiled, if each pair costs the same:

    python scripts/label_pairs.py [--data data/default]

Prints, per pair of surfaces: skills paired, the ratio of their energies (mean ± std, extremes)
and the mean energy per skill.
"""

from __future__ import annotations

import argparse

import numpy as np

from tmskills.data import load_dataset
from tmskills.schema import energy_from_power


def skill_energies(df, surface: str) -> dict[tuple[str, int], float]:
    """Energy the tank paid per skill of ``surface``, by (pattern, seed) (J)."""
    rows = df[df["surface"] == surface]
    return {
        (pattern, int(seed)): float(energy_from_power(g["power_w"].to_numpy(), g["t_s"].to_numpy())[-1])
        for (pattern, seed), g in rows.groupby(["pattern", "seed"])
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default="data/default")
    args = p.parse_args()
    df = load_dataset(args.data)
    df = df[np.isclose(df["friction"], 0.4)]
    print(
        f"{'box':10s} {'height field':16s} {'pairs':>5s} {'energy ratio (field / box)':>30s} "
        f"{'mean J (box, field)':>20s}"
    )
    for box in ("planar", "inclined"):
        a, b = skill_energies(df, box), skill_energies(df, f"{box}_hfield")
        seeds = sorted(set(a) & set(b))
        ratio = np.array([b[s] / a[s] for s in seeds])
        print(
            f"{box:10s} {box + '_hfield':16s} {len(seeds):5d} {ratio.mean():10.5f} ± {ratio.std():.5f} "
            f"[{ratio.min():.5f}, {ratio.max():.5f}] {np.mean([a[s] for s in seeds]):9.3f} "
            f"{np.mean([b[s] for s in seeds]):8.3f}"
        )


if __name__ == "__main__":
    main()
