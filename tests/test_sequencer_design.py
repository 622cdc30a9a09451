"""Observability at the nominal and the optimal designs."""

from __future__ import annotations

import numpy as np
import pytest

from calib import Geometry, IdentifyOptions, identify
from calib.parameters import match_names
from sequencer.design import (
    a_optimal,
    d_optimal,
    identifiability,
    information_blocks,
    nominal_measurements,
)
from sequencer.limits import Limits
from sequencer.subspace import sample


@pytest.fixture(scope="module")
def candidates(rig: Geometry) -> np.ndarray:
    return sample(rig, Limits(), 600, np.random.default_rng(11))


def _logdet(b: np.ndarray) -> float:
    return float(np.linalg.slogdet(np.einsum("nki,nkj->ij", b, b))[1])


def test_blocks_are_the_identifications_jacobian(rig: Geometry, candidates: np.ndarray) -> None:
    poses = candidates[:40]
    fixed = ("chain*.l",)
    result = identify(rig, nominal_measurements(rig, poses), IdentifyOptions(fixed=fixed))
    free = ~match_names(fixed)
    ident = identifiability(information_blocks(rig, poses, free), free)
    np.testing.assert_allclose(
        ident.singular_values, result.identifiability.singular_values, rtol=1e-6
    )
    assert ident.rank == result.identifiability.rank == 50
    assert [w.loadings[0][0] for w in ident.weak] == [
        w.loadings[0][0] for w in result.identifiability.weak
    ]


def test_d_optimal_beats_random_and_is_deterministic(rig: Geometry, candidates: np.ndarray) -> None:
    blocks = information_blocks(rig, candidates)
    idx = d_optimal(blocks, 40)
    assert len(np.unique(idx)) == 40
    np.testing.assert_array_equal(idx, d_optimal(blocks, 40))
    rand = [
        _logdet(blocks[np.random.default_rng(s).choice(600, 40, replace=False)]) for s in range(5)
    ]
    assert _logdet(blocks[idx]) > max(rand) + 56 * np.log(1.5)  # 1.5x the information per param
    # no single exchange improves the design (DETMAX's stopping rule, up to the tolerance)
    best = _logdet(blocks[idx])
    rng = np.random.default_rng(0)
    others = np.setdiff1d(np.arange(600), idx)
    for _ in range(30):
        trial = idx.copy()
        trial[rng.integers(40)] = rng.choice(others)
        assert _logdet(blocks[trial]) <= best + 1e-6


def test_a_design_with_a_prior_completes_it(rig: Geometry, candidates: np.ndarray) -> None:
    blocks = information_blocks(rig, candidates)
    first = np.arange(20)
    prior = np.einsum("nki,nkj->ij", blocks[first], blocks[first])
    rest = blocks[20:]
    idx = d_optimal(rest, 20, prior=prior)
    alone = d_optimal(rest, 20)
    both = np.concatenate([blocks[first], rest[idx]])
    assert _logdet(both) >= _logdet(np.concatenate([blocks[first], rest[alone]])) - 1e-9
    with pytest.raises(ValueError, match="cannot choose"):
        d_optimal(rest, 10_000)


def test_a_optimal_lowers_the_mean_variance(rig: Geometry, candidates: np.ndarray) -> None:
    blocks = information_blocks(rig, candidates[:300])
    scale = np.sqrt(np.mean(np.sum(blocks**2, axis=1), axis=0))

    def mean_var(idx: np.ndarray) -> float:
        b = blocks[idx] / scale
        return float(np.trace(np.linalg.inv(np.einsum("nki,nkj->ij", b, b))))

    ia = a_optimal(blocks, 30)
    idd = d_optimal(blocks, 30)
    assert len(np.unique(ia)) == 30
    assert mean_var(ia) <= mean_var(idd) + 1e-12
