"""Unidentifiable parameters are reported as unidentifiable, never with a small standard deviation:
in the covariance, in the identification result, in the JSON summary and in the table."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rich.console import Console

from calib import (
    Geometry,
    IdentifyOptions,
    Measurements,
    device_readings,
    hexaslide,
    identify,
    inverse_kinematics,
)
from calib.statistics import (
    GRAM_MAX_CONDITION,
    NULL_TOL,
    analyse_jacobian,
    correlation,
    covariance_from_svd,
)
from calib.workspace import sample_postures
from daq.identification_report import run_identification
from daq.runfile import RunData
from daq.tables import identifiability_lines, parameter_table
from sim_devices import ErrorModel, true_geometry


def _jacobian() -> tuple[np.ndarray, np.ndarray]:
    """J (40, 5) whose third column repeats the first and whose fourth is zero, and the reduced
    J (40, 3) of the identifiable model (columns a, b, c)."""
    rng = np.random.default_rng(1)
    a, b, c = rng.normal(size=(3, 40))
    J = np.column_stack([a, 3.0 * b, a, np.zeros(40), 1e-3 * c])
    return J, np.column_stack([a, 3.0 * b, 1e-3 * c])


def test_null_directions_get_unbounded_variance() -> None:
    J, _ = _jacobian()
    names = ("p1", "p2", "p3", "p4", "p5")
    ident, scale, vt = analyse_jacobian(J, names)
    assert ident.rank == 3 and ident.n_free == 5
    assert list(ident.identifiable) == [False, True, False, False, True]
    assert ident.unidentifiable == ("p1", "p3", "p4")
    # the two unseen directions, by name: p1 - p3 (the repeated column) and p4 (the zero one)
    spans = sorted(tuple(sorted(n for n, _ in w.loadings)) for w in ident.null_directions)
    assert spans == [("p1", "p3"), ("p4",)]
    cov = covariance_from_svd(J, scale, vt, ident.singular_values, 2.0, ident.rank)
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.isinf(sd[[0, 2, 3]]))
    assert np.all(np.isnan(cov[0, [1, 2, 3, 4]])) and np.all(np.isnan(cov[[1, 2, 3, 4], 0]))
    c = correlation(cov)
    assert np.isnan(c[0, 1]) and c[0, 0] == 1.0 and c[1, 1] == 1.0


def test_identifiable_parameters_keep_their_exact_variance() -> None:
    # p2 and p5 do not move along the null space: their variance is that of the model in which
    # the repeated column is one parameter, not the truncation's guess
    J, J_red = _jacobian()
    ident, scale, vt = analyse_jacobian(J, ("p1", "p2", "p3", "p4", "p5"))
    cov = covariance_from_svd(J, scale, vt, ident.singular_values, 2.0, ident.rank)
    exact = 2.0 * np.linalg.inv(J_red.T @ J_red)
    np.testing.assert_allclose(np.diag(cov)[[1, 4]], np.diag(exact)[[1, 2]], rtol=1e-10)


def test_a_weak_but_seen_direction_stays_finite() -> None:
    # a column nearly repeating another (1e-6 apart, far above the rank tolerance) is poorly
    # identified, with a large but finite variance: it is not confused with the null space
    J, _ = _jacobian()
    J[:, 2] += 1e-6 * np.random.default_rng(2).normal(size=40)
    J[:, 3] = np.random.default_rng(3).normal(size=40)
    ident, scale, vt = analyse_jacobian(J, ("p1", "p2", "p3", "p4", "p5"))
    assert ident.rank == 5 and ident.identifiable.all() and not ident.unidentifiable
    cov = covariance_from_svd(J, scale, vt, ident.singular_values, 1.0, ident.rank)
    sd = np.sqrt(np.diag(cov))
    assert np.all(np.isfinite(sd)) and sd[0] > 1e4 * sd[1]
    assert NULL_TOL < 1e-3


def _svd_reference(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Singular values and right singular vectors of J's column-scaled form by numpy's SVD,
    each vector's largest loading made positive."""
    _, s, vt = np.linalg.svd(J / np.linalg.norm(J, axis=0), full_matrices=False)
    big = np.argmax(np.abs(vt), axis=1)
    return s, vt * np.sign(vt[np.arange(len(vt)), big])[:, None]


def test_the_normal_matrix_route_gives_the_svd_of_a_well_conditioned_jacobian() -> None:
    rng = np.random.default_rng(7)
    base = rng.normal(size=(400, 8))
    base[:, 5] = base[:, 4] + 0.05 * base[:, 5]  # two nearly repeated columns: the weak pair
    J = base * np.logspace(-4, 2, 8)  # columns of very different scales
    s_ref, vt_ref = _svd_reference(J)
    assert s_ref[0] / s_ref[-1] < GRAM_MAX_CONDITION
    ident, scale, vt = analyse_jacobian(J, tuple(f"p{i}" for i in range(8)))
    np.testing.assert_allclose(ident.singular_values, s_ref, rtol=1e-12)
    np.testing.assert_allclose(vt, vt_ref, rtol=0, atol=1e-10)
    cov = covariance_from_svd(J, scale, vt, ident.singular_values, 1.0, ident.rank)
    np.testing.assert_allclose(cov, np.linalg.inv(J.T @ J), rtol=1e-9)
    assert sorted(n for n, _ in ident.weak[0].loadings[:2]) == ["p4", "p5"]


def test_an_ill_conditioned_jacobian_is_decomposed_by_the_svd_itself() -> None:
    # scaled condition number 1e7, beyond what the normal matrix resolves: the smallest singular
    # value as accurate as the SVD gives it (the normal matrix would carry an error near 1e-2)
    rng = np.random.default_rng(8)
    u, _ = np.linalg.qr(rng.normal(size=(300, 6)))
    w, _ = np.linalg.qr(rng.normal(size=(6, 6)))
    J = (u * np.logspace(0, -7, 6)) @ w.T
    s_ref, _ = _svd_reference(J)
    assert s_ref[0] / s_ref[-1] > 10 * GRAM_MAX_CONDITION
    ident, _, _ = analyse_jacobian(J, tuple(f"p{i}" for i in range(6)))
    np.testing.assert_allclose(ident.singular_values, s_ref, rtol=1e-8)
    assert ident.rank == 6


def _planar_campaign() -> tuple[Geometry, Measurements, Geometry]:
    """Noise-free readings of a true rig at postures with x = 0: the device's second inclination
    beta is zero at every one, so nothing depends on the inclinometers' angle gamma."""
    nominal = hexaslide()
    rng = np.random.default_rng(21)
    truth = true_geometry(nominal, ErrorModel(), rng)
    x = sample_postures(truth, 150, rng)
    x[:, 0] = 0.0
    lvdt, alpha, beta = device_readings(truth, x[:, :3])
    assert np.max(np.abs(beta)) < 1e-15
    m = Measurements(inverse_kinematics(truth, x), lvdt, alpha, beta, x[:, 5], x)
    return nominal, m, truth


def test_identify_reports_an_unseen_parameter_as_unidentifiable() -> None:
    nominal, m, _ = _planar_campaign()
    r = identify(nominal, m)
    gamma = r.names.index("device.gamma")
    assert r.identifiability.unidentifiable == ("device.gamma",)
    assert not r.identifiable[gamma] and np.isinf(r.std[gamma])
    others = np.delete(np.arange(56), gamma)
    assert r.identifiable[others].all() and np.all(np.isfinite(r.std[others]))
    assert r.identifiability.rank == 55
    assert np.isnan(r.correlation[-1, 0])


def test_json_and_table_say_unidentifiable(tmp_path: Path) -> None:
    nominal, m, truth = _planar_campaign()
    run = RunData(tmp_path / "run.h5", nominal, m, np.ones(len(m), bool), truth, {}, ())
    report = run_identification(run)
    s = json.loads(json.dumps(report.summary(), allow_nan=False))  # strict JSON: no inf, no NaN
    assert s["parameters"]["device.gamma"]["std"] is None
    assert s["parameters"]["device.gamma"]["identifiable"] is False
    assert s["parameters"]["device.gamma"]["free"] is True
    assert s["parameter_std"]["device.gamma"] is None
    assert s["parameter_identifiable"]["device.gamma"] is False
    assert s["parameters"]["device.L0"]["identifiable"] is True
    assert s["parameters"]["device.L0"]["std"] > 0
    assert s["unidentifiable"] == ["device.gamma"]
    assert [list(d["loadings"]) for d in s["null_directions"]] == [["device.gamma"]]
    assert s["condition_number"] is None or s["condition_number"] > 1e12
    console = Console(width=200, record=True)
    console.print(parameter_table(report))
    rows = {line.split()[1]: line for line in console.export_text().splitlines() if "│" in line}
    assert "unidentifiable" in rows["device.gamma"]
    assert "unidentifiable" not in rows["device.L0"]
    assert any(
        "not identifiable" in line and "device.gamma" in line
        for line in identifiability_lines(report)
    )


def test_fixed_parameters_are_neither_identifiable_nor_not(tmp_path: Path) -> None:
    nominal, m, truth = _planar_campaign()
    run = RunData(tmp_path / "run.h5", nominal, m, np.ones(len(m), bool), truth, {}, ())
    report = run_identification(run, options=IdentifyOptions(fixed=("device.gamma",)))
    s = report.summary()
    assert s["parameters"]["device.gamma"]["identifiable"] is None
    assert s["unidentifiable"] == [] and "device.gamma" not in s["parameter_std"]
    assert report.result.identifiable.sum() == 55
