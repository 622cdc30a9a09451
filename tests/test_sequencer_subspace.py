"""The subspace with margins: the closed-form worst cases against brute force, sampling, thinning,
device coordinates."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib import Geometry, inverse_kinematics
from sequencer.devicecoords import from_device, to_device
from sequencer.limits import Limits, ModelError
from sequencer.subspace import evaluate, max_tilt, radial_band, sample, thin, tilt_cap
from tests.conftest import RIGS

ADAPTED = Limits(model_error=ModelError(0.003, 0.003, 0.3))


def test_worst_cases_bound_every_error_in_the_cylinder(rig: Geometry) -> None:
    lim = Limits()
    poses = sample(rig, lim, 40, np.random.default_rng(3))
    ev = evaluate(rig, lim, poses)
    rng = np.random.default_rng(4)
    me = lim.model_error
    n = 4000
    ang = rng.uniform(0, 2 * np.pi, n)
    rad = me.lateral * np.sqrt(rng.uniform(0, 1, n))
    rad[:8] = me.lateral  # the rim and the caps, where the extremes lie
    dz = rng.uniform(-1, 1, n) * me.vertical
    dz[:4], dz[4:8] = me.vertical, -me.vertical
    d = np.stack([rad * np.cos(ang), rad * np.sin(ang), dz], axis=1)
    p = poses[:, None, :3] + d[None]
    length = np.linalg.norm(p, axis=2) - rig.L0
    tilt = np.arccos(p[..., 2] / np.linalg.norm(p, axis=2))
    assert np.all(length <= ev.lvdt_high[:, None] + 1e-12)
    assert np.all(length >= ev.lvdt_low[:, None] - 1e-12)
    assert np.all(tilt <= ev.tilt_upper[:, None] + 1e-12)
    # and the bounds are attained, on the cylinder's rim in the platform's own direction
    ph = poses[:, :2] / np.linalg.norm(poses[:, :2], axis=1)[:, None]
    far = poses[:, :3] + np.column_stack([me.lateral * ph, np.full(len(poses), me.vertical)])
    np.testing.assert_allclose(np.linalg.norm(far, axis=1) - rig.L0, ev.lvdt_high, atol=1e-15)


@pytest.mark.parametrize("rig_name", list(RIGS))
@pytest.mark.parametrize("lim", [Limits(), ADAPTED], ids=["prior", "adapted"])
def test_samples_are_inside_and_spread(rig_name: str, lim: Limits) -> None:
    g = RIGS[rig_name]()
    poses = sample(g, lim, 500, np.random.default_rng(5))
    assert len(poses) == 500
    ev = evaluate(g, lim, poses)
    assert ev.ok.all()
    tilt = np.degrees(np.arccos(poses[:, 2] / np.linalg.norm(poses[:, :3], axis=1)))
    assert tilt.max() > 0.8 * math.degrees(max_tilt(g, lim))
    lo, hi = radial_band(g, lim, np.radians(tilt))
    r = np.linalg.norm(poses[:, :3], axis=1)
    assert np.all((r >= lo - 1e-12) & (r <= hi + 1e-12))


def test_the_margins_shrink_the_subspace_and_adapting_widens_it(rig: Geometry) -> None:
    prior, adapted = max_tilt(rig, Limits()), max_tilt(rig, ADAPTED)
    assert math.degrees(prior) < 12.0 < 19.0 < math.degrees(adapted) <= 20.0
    assert tilt_cap(rig, Limits()) >= prior
    none = Limits(model_error=ModelError(0.0, 0.0, 0.0))
    lo, hi = radial_band(rig, none, np.array([0.0]))
    assert lo[0] == pytest.approx(rig.L0 - rig.lvdt_range + none.lvdt_margin)
    assert hi[0] == pytest.approx(rig.L0 + rig.lvdt_range - none.lvdt_margin)
    huge = Limits(model_error=ModelError(0.0, 0.02, 0.0))
    assert max_tilt(rig, huge) == -1.0
    assert len(sample(rig, huge, 10, np.random.default_rng(1))) == 0


def test_every_limit_is_told(rig: Geometry) -> None:
    exact = Limits(model_error=ModelError(0.0, 0.0, 0.0))
    home = np.array([0.0, 0.0, rig.L0, 0.0, 0.0, 0.0])
    t = math.radians(21.0)
    tilted = np.array([rig.L0 * math.sin(t), 0.0, rig.L0 * math.cos(t), 0.0, 0.0, 0.0])
    bad = np.array(
        [
            home + [0, 0, 0.012, 0, 0, 0],
            tilted,
            home + [0, 0, 0, math.radians(7), 0, 0],
            home + [0, 0, 0, 0, 0, math.radians(16)],
            home + [0, 0, 0.50, 0, 0, 0],
        ]
    )
    ev = evaluate(rig, exact, bad)
    assert not ev.ok.any()
    said = [ev.why(i) for i in range(len(bad))]
    assert said[0].startswith("LVDT +12.00 mm") and "11.70 mm" in said[0]
    assert said[1].startswith("upper U joint tilted up to 21.00 deg")
    assert said[2].startswith("platform tilted 7.00 deg")
    assert said[3].startswith("phi 16.00 deg")
    assert said[4].startswith("unreachable: chain")
    assert evaluate(rig, exact, home[None]).why(0) == "inside"
    # the model error's margins refuse what the nominal alone would accept
    near_edge = home + [0, 0, 0.009, 0, 0, 0]
    assert evaluate(rig, exact, near_edge[None]).ok[0]
    assert not evaluate(rig, Limits(), near_edge[None]).ok[0]


def test_thinning_keeps_the_earlier_rows_apart() -> None:
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 0.01, (3000, 6))
    keep = thin(x, 0.004)
    assert 0 < len(keep) < len(x) and keep[0] == 0
    kept = x[keep]
    d = np.max(np.abs(kept[:, None] - kept[None]), axis=2)
    np.fill_diagonal(d, np.inf)
    assert d.min() >= 0.004
    # every dropped row is too close to a kept one before it
    dropped = np.setdiff1d(np.arange(len(x)), keep)
    for j in dropped[:50]:
        earlier = keep[keep < j]
        assert np.min(np.max(np.abs(x[earlier] - x[j]), axis=1)) < 0.004
    np.testing.assert_array_equal(thin(x, 0.004), keep)


@pytest.mark.parametrize("rig_name", list(RIGS))
def test_device_coordinates_round_trip(rig_name: str) -> None:
    g = RIGS[rig_name]()
    poses = sample(g, ADAPTED, 200, np.random.default_rng(8))
    q = to_device(g, ADAPTED, poses)
    assert np.all((q[:, 2] >= -1e-9) & (q[:, 2] <= 1 + 1e-9))
    np.testing.assert_allclose(from_device(g, ADAPTED, q), poses, atol=1e-12)
    # a straight line in device coordinates keeps the LVDT band and the tilt
    s = np.linspace(0, 1, 50)[:, None]
    line = from_device(g, ADAPTED, q[0] + s * (q[1] - q[0]))
    ev = evaluate(g, ADAPTED, line, inverse_kinematics(g, line), condition=False)
    assert ev.checks()["lvdt"].all() and ev.checks()["tilt_upper"].all()
