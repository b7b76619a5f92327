"""Triangulation and covariance of stereo verticals (SCIENCE.md section 7) against closed forms,
finite differences and seeded Monte Carlo of image noise."""
import subprocess
import sys

import numpy as np
import pytest

from mobi_stereo.triangulation import covariance, covariance_closed_form, head_to_base, jacobian, triangulate

F, D = 500.0, 0.15          # f [px], d = baseline / 2 [m]


def project(X, Z):
    return F * (X + D) / Z, F * (X - D) / Z


@pytest.mark.parametrize("X,Z", [(0.0, 3.0), (1.2, 4.0), (-0.9, 2.5), (2.0, 8.0)])
def test_triangulate_inverts_projection_and_jacobian_matches_finite_differences(X, Z):
    xl, xr = project(X, Z)
    Xe, Ze = triangulate(xl, xr, F, D)
    assert Xe == pytest.approx(X, abs=1e-12) and Ze == pytest.approx(Z, abs=1e-12)
    J = jacobian(xl, xr, F, D)[0]
    h = 1e-5
    num = np.column_stack([
        (np.array(triangulate(xl + h, xr, F, D)) - np.array(triangulate(xl - h, xr, F, D))) / (2 * h),
        (np.array(triangulate(xl, xr + h, F, D)) - np.array(triangulate(xl, xr - h, F, D))) / (2 * h)])
    assert np.allclose(J, num, rtol=1e-6, atol=1e-10)
    # equal sigmas: the closed form of SCIENCE.md section 7
    assert np.allclose(covariance(xl, xr, F, D, 0.3)[0], covariance_closed_form(xl, xr, F, D, 0.3)[0], rtol=1e-12)


@pytest.mark.parametrize("X,Z,sign", [(1.0, 4.0, +1), (-1.5, 5.0, -1), (0.6, 2.0, +1)])
def test_covariance_against_monte_carlo_including_off_diagonal_sign(X, Z, sign):
    rng = np.random.default_rng(20261214)
    sigma, n = 0.3, 200_000
    xl, xr = project(X, Z)
    sl = xl + sigma * rng.standard_normal(n)
    sr = xr + sigma * rng.standard_normal(n)
    Xs, Zs = triangulate(sl, sr, F, D)
    emp = np.cov(np.vstack([Xs, Zs]))
    C = covariance(xl, xr, F, D, sigma)[0]
    # linearisation holds to ~1 % at these depths; the sample covariance to ~0.5 % (n = 2e5)
    assert np.allclose(np.diag(emp), np.diag(C), rtol=0.03)
    rho_emp = emp[0, 1] / np.sqrt(emp[0, 0] * emp[1, 1])
    rho = C[0, 1] / np.sqrt(C[0, 0] * C[1, 1])
    assert rho_emp == pytest.approx(rho, abs=0.02)
    # the usual frame: the off-diagonal has the sign of X (of x_l + x_r), opposite to the paper's eq 6
    assert np.sign(C[0, 1]) == np.sign(emp[0, 1]) == sign
    paper_offdiag = -4 * D ** 2 * sigma ** 2 / (xr - xl) ** 4 * F * (xl + xr)
    assert np.sign(paper_offdiag) == -sign
    # on the axis: sigma_Z = Z^2 sigma / (sqrt 2 d f), sigma_X = Z sigma / (sqrt 2 f)
    c0 = covariance(*project(0.0, Z), F, D, sigma)[0]
    assert np.sqrt(c0[1, 1]) == pytest.approx(Z ** 2 * sigma / (np.sqrt(2) * D * F))
    assert np.sqrt(c0[0, 0]) == pytest.approx(Z * sigma / (np.sqrt(2) * F))


def test_unequal_sigmas_monte_carlo():
    rng = np.random.default_rng(5)
    xl, xr = project(0.4, 3.0)
    sl, sr, n = 0.2, 0.6, 200_000
    Xs, Zs = triangulate(xl + sl * rng.standard_normal(n), xr + sr * rng.standard_normal(n), F, D)
    emp = np.cov(np.vstack([Xs, Zs]))
    C = covariance(xl, xr, F, D, sl, sr)[0]
    assert np.allclose(emp, C, rtol=0.04, atol=1e-3 * np.sqrt(C[0, 0] * C[1, 1]))


def test_head_to_base_frames_and_head_angle_noise_monte_carlo():
    XZ = np.array([[0.5, 3.0], [-1.0, 6.0]])
    C = covariance(*project(XZ[:, 0], XZ[:, 1]), F, D, 0.2)
    pan = 0.4
    p, Cb = head_to_base(XZ, C, pan)
    # pan = 0: x forward = Z, y left = -X
    p0, _ = head_to_base(XZ, C, 0.0)
    assert np.allclose(p0, np.column_stack([XZ[:, 1], -XZ[:, 0]]))
    c, s = np.cos(pan), np.sin(pan)
    assert np.allclose(p, p0 @ np.array([[c, -s], [s, c]]).T)
    # head angle noise: Monte Carlo of pan and image noise together
    rng = np.random.default_rng(11)
    n, sp = 200_000, 0.01
    xl, xr = project(XZ[1, 0], XZ[1, 1])
    Xs, Zs = triangulate(xl + 0.2 * rng.standard_normal(n), xr + 0.2 * rng.standard_normal(n), F, D)
    a = pan + sp * rng.standard_normal(n)
    bx = np.cos(a) * Zs + np.sin(a) * Xs
    by = np.sin(a) * Zs - np.cos(a) * Xs
    emp = np.cov(np.vstack([bx, by]))
    _, Cn = head_to_base(XZ[1:], C[1:], pan, sigma_pan=sp)
    assert np.allclose(emp, Cn[0], rtol=0.04, atol=0.02 * np.sqrt(Cn[0, 0, 0] * Cn[0, 1, 1]))
    assert np.linalg.eigvalsh(Cn[0]).min() > 0


def test_tilt_term_matches_finite_difference_of_detilt_error():
    # a tilt error e rotates the level rays about the baseline axis: x -> x / (cos e - y_n sin e)
    X, Z, y_px = 0.3, 5.0, 80.0
    xl, xr = project(X, Z)
    e = 1e-4
    yn = y_px / F
    Xe, Ze = triangulate(xl / (np.cos(e) - yn * np.sin(e)), xr / (np.cos(e) - yn * np.sin(e)), F, D)
    dZ = (Ze - Z) / e
    C = covariance(xl, xr, F, D, 1e-9)
    _, Cb = head_to_base(np.array([[X, Z]]), C, 0.0, sigma_tilt=1.0, y_row=[y_px], f=F)
    assert np.sqrt(Cb[0, 0, 0]) == pytest.approx(abs(dZ), rel=1e-3)      # base x = head Z at pan 0
    assert abs(Xe - X) < 1e-9 * 10


def test_core_modules_do_not_import_rclpy():
    code = ("import sys, mobi_stereo.triangulation, mobi_stereo.edges, mobi_stereo.matching, "
            "mobi_stereo.pipeline; assert 'rclpy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
