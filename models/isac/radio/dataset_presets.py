"""Dataset sizes: ``tiny`` (CI), ``quick`` (minutes on a 2-core CPU), ``medium`` (15,000
training positions), ``paper`` (Sec. V).

The paper traces 20,000 positions, split into 15,000 for Stage 1 (position training) and
5,000 for Stage 2 (variance training), not overlapping; we add a held-out ``test`` split.
All splits come from one seeded draw of outdoor positions, taken in order, so they are
disjoint by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

SPLITS = ("stage1", "stage2", "test")


@dataclass(frozen=True)
class DatasetPreset:
    """Split sizes, the number of receivers traced per PathSolver call, and the solver rays."""

    name: str
    stage1: int
    stage2: int
    test: int
    chunk_size: int
    samples_per_src: int = 100_000

    @property
    def sizes(self) -> dict[str, int]:
        return {"stage1": self.stage1, "stage2": self.stage2, "test": self.test}

    @property
    def total(self) -> int:
        return self.stage1 + self.stage2 + self.test

    def scaled(self, total: int) -> dict[str, int]:
        """Split sizes for ``total`` positions in this preset's proportions (each ≥ 1)."""
        if total < len(SPLITS):
            raise ValueError(f"--positions must be at least {len(SPLITS)}, got {total}")
        sizes = {s: max(1, round(total * n / self.total)) for s, n in self.sizes.items()}
        sizes["stage1"] += total - sum(sizes.values())
        return sizes


PRESETS: dict[str, DatasetPreset] = {
    "tiny": DatasetPreset("tiny", stage1=16, stage2=8, test=8, chunk_size=8,
                          samples_per_src=10_000),
    "quick": DatasetPreset("quick", stage1=4000, stage2=1500, test=500, chunk_size=500),
    "medium": DatasetPreset("medium", stage1=11000, stage2=4000, test=1000, chunk_size=500),
    "paper": DatasetPreset("paper", stage1=15000, stage2=5000, test=2000, chunk_size=500),
}


def get_preset(name: str) -> DatasetPreset:
    """The preset called ``name`` (ValueError listing the known ones otherwise)."""
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown dataset preset {name!r}; known: {sorted(PRESETS)}") from None
