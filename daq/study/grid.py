"""The cells of a study's grid, in grid order, and the seeds of each cell.

The grid crosses rigs, error settings, model extensions, strategies, posture counts, noise levels
and replicates, in this order (the last varies fastest); a cell's `index` is its place in that
order, and the table is sorted by it. A cell's coordinates are its indices along each dimension.

Seeds derive from the study's seed and the coordinates that each random draw depends on
(`numpy.random.SeedSequence`), never from the order in which cells happen to run. A replicate is
one draw of everything random, shared by every setting of the other dimensions, so that they are
compared on the same rig and the same noise (a paired comparison):

- the true rig's geometric errors: rig, replicate (error settings with the same geometric errors,
  such as `table1` and `paper`, differ only in their effects);
- the hold-out postures: rig, replicate; their measurement noise: rig, noise level, replicate;
- the plan (the strategy's random draws): rig, strategy, posture count, replicate;
- the campaign's measurement noise: rig, strategy, posture count, noise level, replicate.

So the cells that differ only in their model extension identify the very same campaign's data,
and those that differ only in their error setting measure the same postures of the same rig.

Adding a value at the end of a dimension's list leaves the seeds of the existing cells as they
were.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from daq.study.study_file import Study

DIMENSIONS = ("rig", "errors", "model_extension", "strategy", "postures", "noise", "replicate")
# one stream tag per kind of draw, so that two kinds never share a seed
_TRUTH, _HOLD_PLAN, _HOLD_NOISE, _PLAN, _NOISE = range(5)


@dataclasses.dataclass(frozen=True)
class Cell:
    """One synthetic campaign and identification of the grid: its settings and coordinates."""

    index: int
    coords: tuple[int, int, int, int, int, int, int]
    rig: str
    errors: str
    model_extension: str
    strategy: str
    postures: int
    noise: float
    replicate: int

    def settings(self) -> dict[str, object]:
        """The cell's settings as table columns."""
        return {
            "index": self.index,
            "rig": self.rig,
            "errors": self.errors,
            "model_extension": self.model_extension,
            "strategy": self.strategy,
            "postures": self.postures,
            "noise": self.noise,
            "replicate": self.replicate,
        }


@dataclasses.dataclass(frozen=True)
class CellSeeds:
    """The seeds of one cell's random draws (see the module)."""

    truth: int
    holdout_plan: int
    holdout_noise: int
    plan: int
    noise: int


def _seed(study_seed: int, tag: int, *coords: int) -> int:
    state = np.random.SeedSequence([study_seed, tag, *coords]).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))  # 63 bits: fits every seed the project takes


def cell_seeds(study_seed: int, cell: Cell) -> CellSeeds:
    """The seeds of `cell` in a study seeded with `study_seed`."""
    r, _, _, s, p, n, k = cell.coords
    return CellSeeds(
        truth=_seed(study_seed, _TRUTH, r, k),
        holdout_plan=_seed(study_seed, _HOLD_PLAN, r, k),
        holdout_noise=_seed(study_seed, _HOLD_NOISE, r, n, k),
        plan=_seed(study_seed, _PLAN, r, s, p, k),
        noise=_seed(study_seed, _NOISE, r, s, p, n, k),
    )


def cells(study: Study) -> list[Cell]:
    """Every cell of the study's grid, in grid order."""
    g = study.spec.grid
    dims = (
        g.rigs,
        g.errors,
        g.model_extensions,
        g.strategies,
        g.postures,
        g.noise,
        range(g.seeds),
    )
    out = []
    for index, coords in enumerate(itertools.product(*(range(len(d)) for d in dims))):
        r, e, x, s, p, n, k = coords
        out.append(
            Cell(
                index=index,
                coords=coords,
                rig=g.rigs[r],
                errors=g.errors[e],
                model_extension=g.model_extensions[x],
                strategy=g.strategies[s],
                postures=g.postures[p],
                noise=float(g.noise[n]),
                replicate=k,
            )
        )
    return out
