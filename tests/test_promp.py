"""Tests of dereps.promp: ProMP fit, reproduction, moments, conditioning (Eqs. 1-8).

References are computed independently of the implementation wherever possible:
the basis is rebuilt from Eq. 2, ``Psi_t`` from Eq. 1, the MLE from Eq. 6 and
the log-likelihood of Eq. 8 with ``scipy.stats.multivariate_normal``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import stats

from dereps.demos.demonstration import Demonstration
from dereps.errors import ConfigError, DemonstrationError, DerepsError, InvalidInputError
from dereps.layout import dofs_to_poses, pose_layout
from dereps.promp import GaussianBasis, ProMP, ViaPoint, phase_of
from dereps.rotations import quat_angle, quat_from_axis_angle

# ------------------------------------------------------------------ helpers
FREQS = np.array([0.5, 1.0, 2.0])  # cycles per unit phase: smooth, at most 2 periods


def sinusoid_demos(rng: np.random.Generator, M: int, n_dofs: int):
    """``M`` demos ``(t, q, qdot, f)`` of sums of sinusoids of the phase.

    Lengths T in [80, 250] and durations in [1.5, 3] s differ per demo.  Each
    DoF is ``sum_j a_j sin(2 pi f_j z + p_j) + c`` with demo-specific
    amplitudes, phases and offsets around common values; ``qdot`` is the exact
    time derivative and ``f(z)`` the exact values at any phases.
    """
    base_a = rng.uniform(0.2, 1.0, (n_dofs, FREQS.size))
    base_p = rng.uniform(0, 2 * np.pi, (n_dofs, FREQS.size))
    demos = []
    for _ in range(M):
        T = int(rng.integers(80, 251))
        dur = float(rng.uniform(1.5, 3.0))
        t = np.linspace(0.0, dur, T) + 10.0  # non-zero start time
        z = (t - t[0]) / dur
        a = base_a * (1 + 0.1 * rng.standard_normal(base_a.shape))
        p = base_p + 0.1 * rng.standard_normal(base_p.shape)
        c = 0.1 * rng.standard_normal(n_dofs)

        def f(z, a=a, p=p, c=c):
            arg = 2 * np.pi * FREQS[None, None, :] * np.asarray(z)[:, None, None] + p[None]
            return np.sum(a * np.sin(arg), axis=-1) + c  # (T, n)

        arg = 2 * np.pi * FREQS[None, None, :] * z[:, None, None] + p[None]  # (T, n, F)
        qdot = np.sum(a * np.cos(arg) * 2 * np.pi * FREQS, axis=-1) / dur
        demos.append((t, f(z), qdot, f))
    return demos


def explicit_psi(promp: ProMP, z: float, duration: float) -> np.ndarray:
    """``Psi_t`` of Eq. 1 built from Eq. 2 by hand, rows ``x_1, xdot_1, x_2, ...``."""
    c = np.linspace(-promp.basis.margin, 1 + promp.basis.margin, promp.n_basis)
    h = ((1 + 2 * promp.basis.margin) / (promp.n_basis - 1)) ** 2
    phi = np.exp(-((z - c) ** 2) / (2 * h))
    dphi = -(z - c) / h * phi / duration
    P = np.zeros((2 * promp.n_dofs, promp.dim))
    for d in range(promp.n_dofs):
        P[2 * d, d * promp.n_basis : (d + 1) * promp.n_basis] = phi
        P[2 * d + 1, d * promp.n_basis : (d + 1) * promp.n_basis] = dphi
    return P


@pytest.fixture(scope="module")
def demos3():
    return sinusoid_demos(np.random.default_rng(0), 20, 3)


@pytest.fixture(scope="module")
def promp3(demos3):
    return ProMP.fit([(t, q) for t, q, *_ in demos3])


def correlated_pose_demos(rng: np.random.Generator, M: int = 30, correlated: bool = True):
    """Two-arm pose demos; arm 1 follows arm 0 (shared per-demo offsets) if ``correlated``."""
    demos = []
    for _ in range(M):
        T = int(rng.integers(90, 160))
        t = np.linspace(0.0, rng.uniform(2.0, 4.0), T)
        z = t / t[-1]
        off0 = 0.03 * rng.standard_normal(3)
        bump0 = 0.02 * rng.standard_normal(3)
        if correlated:
            off1, bump1 = off0 + 0.002 * rng.standard_normal(3), bump0
        else:
            off1, bump1 = 0.03 * rng.standard_normal(3), 0.02 * rng.standard_normal(3)
        path = np.stack([0.4 + 0.2 * z, 0.1 * np.sin(np.pi * z), 0.5 - 0.1 * z**2], -1)
        shape = np.sin(np.pi * z)[:, None]
        poses = np.zeros((T, 2, 7))
        poses[:, 0, :3] = path + off0 + shape * bump0
        poses[:, 1, :3] = path + np.array([0.0, 0.6, 0.0]) + off1 + shape * bump1
        ang = 0.8 * z + 0.05 * rng.standard_normal()
        poses[:, 0, 3:] = quat_from_axis_angle([0.0, 0.0, 1.0], ang)
        poses[:, 1, 3:] = quat_from_axis_angle([0.0, 0.0, 1.0], -ang)
        demos.append(Demonstration.from_arrays(t, poses))
    return demos


@pytest.fixture(scope="module")
def pose_promp():
    return ProMP.fit_poses(correlated_pose_demos(np.random.default_rng(1)))


# ---------------------------------------------------------------- fit (Eq. 1-6)
def test_fit_reproduces_demos_of_different_lengths_and_durations(demos3, promp3):
    # Default basis: 30 kernels on [-0.05, 1.05].  Measured max error 6.6e-4
    # (amplitudes 0.2-1 per sinusoid); centres exactly on [0, 1] (margin 0) ring
    # at the ends: measured 4.9e-2, checked below.
    assert promp3.n_basis == 30 and promp3.basis.margin == 0.05
    lengths = {len(t) for t, *_ in demos3}
    assert len(lengths) > 5  # the demos really have different lengths
    for i, (t, q, *_) in enumerate(demos3):
        pos, _ = promp3.trajectories(promp3.demo_weights[i], phase_of(t))
        assert np.abs(pos - q).max() < 1e-3, i
    # the reproduced (mean) trajectory is the mean of the demos on one phase grid
    z = np.linspace(0, 1, 301)
    ref = np.mean([f(z) for *_, f in demos3], axis=0)
    mean_pos, _ = promp3.mean_trajectory(z)
    assert np.abs(mean_pos - ref).max() < 1e-3
    assert promp3.duration == pytest.approx(np.mean([t[-1] - t[0] for t, *_ in demos3]))
    ringing = ProMP.fit([(t, q) for t, q, *_ in demos3], basis=GaussianBasis(30, margin=0.0))
    err = max(np.abs(ringing.trajectories(ringing.demo_weights[i], phase_of(t))[0] - q).max()
              for i, (t, q, *_) in enumerate(demos3))
    assert err > 1e-2


def test_fit_weights_are_ridge_regression_eq4(demos3, promp3):
    basis = promp3.basis
    for i in (0, 7):
        t, q, *_ = demos3[i]
        phi, _ = basis(phase_of(t))
        w = np.linalg.lstsq(phi, q, rcond=None)[0]  # (N, n); the ridge 1e-12 is negligible
        pos_ls = phi @ w
        pos = promp3.trajectories(promp3.demo_weights[i], phase_of(t))[0]
        np.testing.assert_allclose(pos, pos_ls, atol=1e-8)
        # residual variance used for Sigma_Y
        wi, res = ProMP.fit_weights(t, q, basis)
        np.testing.assert_array_equal(wi, promp3.demo_weights[i])
        np.testing.assert_allclose(res, np.mean((q - pos) ** 2, axis=0), rtol=1e-6)


def test_fit_moments_are_mle_eq6_plus_documented_regulariser(promp3):
    W = promp3.demo_weights
    M = W.shape[0]
    mu = W.mean(axis=0)
    S = (W - mu).T @ (W - mu) / M  # Eq. 6: MLE, 1/M
    reg = 1e-4 * np.mean(np.diag(S)) + 1e-12  # documented defaults cov_reg, min_var
    np.testing.assert_allclose(promp3.mean, mu, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(promp3.cov, S + reg * np.eye(promp3.dim), rtol=1e-10, atol=1e-16)
    np.linalg.cholesky(promp3.cov)  # positive definite although rank(S) = M - 1 < D
    assert np.linalg.matrix_rank(S) < promp3.dim


def test_velocities_match_finite_differences(promp3, demos3):
    z = np.linspace(0, 1, 20001)
    for duration in (None, 0.7, 5.0):
        dur = promp3.duration if duration is None else duration
        pos, vel = promp3.mean_trajectory(z, duration)
        fd = np.gradient(pos, z * dur, axis=0, edge_order=2)  # d pos / d t, t = z * duration
        scale = np.abs(vel).max()
        assert np.abs(vel - fd).max() < 2e-6 * scale, duration
    # velocity scales exactly as 1 / duration
    _, v1 = promp3.mean_trajectory(z, 1.0)
    _, v2 = promp3.mean_trajectory(z, 2.0)
    np.testing.assert_allclose(v1, 2.0 * v2, rtol=1e-13)
    # a demo's own weights with its own duration give its true velocity
    # (measured max error 1.9 % of the peak speed, the derivative of the fit
    # error at the ends; 0.11 % in the interior)
    for i in (0, 3):
        t, _, qdot, _ = demos3[i]
        _, vel = promp3.trajectories(promp3.demo_weights[i], phase_of(t), t[-1] - t[0])
        inner = slice(len(t) // 10, -len(t) // 10)
        assert np.abs(vel - qdot).max() < 0.05 * np.abs(qdot).max()
        assert np.abs(vel - qdot)[inner].max() < 0.005 * np.abs(qdot).max()
        # the wrong duration is visibly wrong
        _, wrong = promp3.trajectories(promp3.demo_weights[i], phase_of(t), 2 * (t[-1] - t[0]))
        assert np.abs(wrong - qdot)[inner].max() > 0.2 * np.abs(qdot).max()


def test_trajectories_batch_shape_and_linearity(promp3):
    rng = np.random.default_rng(5)
    W = promp3.sample_weights(rng, 6).reshape(2, 3, -1)
    z = np.linspace(0, 1, 17)
    pos, vel = promp3.trajectories(W, z)
    assert pos.shape == (2, 3, 17, 3) and vel.shape == (2, 3, 17, 3)
    p0, v0 = promp3.trajectories(W[1, 2], z)
    np.testing.assert_allclose(pos[1, 2], p0, rtol=1e-13)
    np.testing.assert_allclose(vel[1, 2], v0, rtol=1e-13)
    with pytest.raises(InvalidInputError):
        promp3.trajectories(np.zeros(promp3.dim + 1), z)


# ------------------------------------------------------------ moments (Eq. 7)
def test_state_distribution_matches_explicit_psi(promp3):
    for z in (0.0, 0.33, 1.0):
        for duration in (None, 1.7):
            mean, cov = promp3.state_distribution([z], duration)
            P = explicit_psi(promp3, z, duration or promp3.duration)
            sy = np.zeros(2 * promp3.n_dofs)
            sy[0::2] = promp3.obs_var
            np.testing.assert_allclose(mean[0], P @ promp3.mean, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(
                cov[0], P @ promp3.cov @ P.T + np.diag(sy), rtol=1e-9, atol=1e-14
            )


def test_state_distribution_matches_sample_moments(promp3):
    rng = np.random.default_rng(2)
    n = 40_000
    z = np.array([0.05, 0.5, 0.93])
    pos, vel = promp3.sample_trajectories(rng, n, z)  # (n, G, d)
    assert pos.shape == (n, 3, 3)
    Y = np.empty((n, 3, 6))
    Y[..., 0::2], Y[..., 1::2] = pos, vel  # the x_1, xdot_1, x_2, ... order of Eq. 1
    mean, cov = promp3.state_distribution(z)
    sy = np.zeros(6)
    sy[0::2] = promp3.obs_var
    for g in range(z.size):
        C = cov[g] - np.diag(sy)  # samples are noise-free trajectories Psi Omega
        sd = np.sqrt(np.diag(C))
        se_mean = sd / np.sqrt(n)
        assert np.all(np.abs(Y[:, g].mean(0) - mean[g]) < 5 * se_mean)
        S = np.cov(Y[:, g].T)
        se_cov = np.sqrt((np.outer(sd, sd) ** 2 + C**2) / n)  # Gaussian SE of a covariance
        assert np.all(np.abs(S - C) < 5 * se_cov), np.max(np.abs(S - C) / se_cov)
        # the test has power: a covariance 5 % off fails it
        assert np.any(np.abs(S - 1.05 * C) >= 5 * se_cov)


def test_position_distribution_matches_state_distribution(pose_promp):
    z = np.linspace(0, 1, 23)
    m_fast, c_fast = pose_promp.position_distribution(z)
    m_ref, c_ref = pose_promp.state_distribution(z)
    assert m_fast.shape == (23, 14) and c_fast.shape == (23, 14, 14)
    np.testing.assert_allclose(m_fast, m_ref[:, 0::2], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(c_fast, c_ref[:, 0::2, 0::2], rtol=1e-8, atol=1e-15)


# ------------------------------------------------------------ conditioning
def test_condition_reproduces_via_point_positions_and_velocities(pose_promp):
    z = 0.4
    m0, _ = pose_promp.state_distribution([z])
    pos0, vel0 = m0[0, 0::2], m0[0, 1::2]
    lay = pose_promp.layout
    i_pos = list(lay.indices("arm0.pos"))
    i_x1 = list(lay.indices("arm1.x"))
    target_pos = pos0[i_pos] + np.array([0.02, -0.015, 0.01])
    target_vel = vel0[i_pos] + np.array([0.05, 0.0, -0.03])
    target_x1 = pos0[i_x1] - 0.01
    # arm1.x is asked to move against its strong correlation with arm0.x: a
    # demanding, badly conditioned observation.  noise = 0 is exact (measured
    # error 1.2e-8); the default noise 1e-10 leaves 1.2e-6.
    vps = [
        ViaPoint(z, "arm0.pos", target_pos, target_vel, noise=0.0),
        ViaPoint(z, "arm1.x", target_x1, noise=0.0),
    ]
    mean_before = pose_promp.mean.copy()
    c = pose_promp.condition(vps)
    np.testing.assert_array_equal(pose_promp.mean, mean_before)  # self is unchanged
    pos, vel = c.trajectories(c.mean, [z])
    np.testing.assert_allclose(pos[0, i_pos], target_pos, atol=1e-7)
    np.testing.assert_allclose(vel[0, i_pos], target_vel, atol=1e-7)
    np.testing.assert_allclose(pos[0, i_x1], target_x1, atol=1e-7)
    cd = pose_promp.condition([dataclasses.replace(v, noise=1e-10) for v in vps])
    pos_d, vel_d = cd.trajectories(cd.mean, [z])
    np.testing.assert_allclose(pos_d[0, i_pos], target_pos, atol=1e-5)
    # conditioned covariance at the via-point collapses (weight-space part, no Sigma_Y)
    P = explicit_psi(c, z, c.duration)
    prior_var = np.diag(P @ pose_promp.cov @ P.T)
    post_var = np.diag(P @ c.cov @ P.T)
    rows = [2 * i for i in i_pos + i_x1] + [2 * i + 1 for i in i_pos]
    assert np.all(post_var[rows] < 1e-6 * prior_var[rows])  # measured <= 3e-8
    # unobserved rows keep a sizeable share of their variance somewhere else
    P0 = explicit_psi(c, 0.0, c.duration)
    assert np.diag(P0 @ c.cov @ P0.T)[2 * lay.indices("arm0.qz")[0]] > 0.1 * np.diag(
        P0 @ pose_promp.cov @ P0.T
    )[2 * lay.indices("arm0.qz")[0]]
    np.linalg.cholesky(c.cov + 1e-12 * np.eye(c.dim))  # still a covariance
    assert pose_promp.condition([]) is pose_promp


@pytest.mark.parametrize("correlated", [True, False])
def test_conditioning_one_arm_moves_the_other_when_correlated(correlated):
    promp = ProMP.fit_poses(correlated_pose_demos(np.random.default_rng(3), correlated=correlated))
    z = 0.6
    lay = promp.layout
    i0, i1 = list(lay.indices("arm0.pos")), list(lay.indices("arm1.pos"))
    m0, _ = promp.position_distribution([z])
    delta = np.array([0.03, -0.02, 0.025])
    c = promp.condition([ViaPoint(z, "arm0.pos", m0[0, i0] + delta)])
    m1, _ = c.position_distribution([z])
    moved = m1[0, i1] - m0[0, i1]
    np.testing.assert_allclose(m1[0, i0], m0[0, i0] + delta, atol=1e-6)
    # Reference: the linear regression of arm 1 on arm 0 across the demos'
    # positions at z, Cov(y1, y0) Cov(y0)^-1 delta (what conditioning the
    # Gaussian must do, up to the small regulariser).  Measured agreement
    # 1e-5 |delta|; correlated demos move arm 1 by delta to 2 %, independent
    # ones by an unrelated vector (|moved - delta| = 1.4 |delta|).
    Y = promp.trajectories(promp.demo_weights, [z])[0][:, 0, :]
    C = np.cov(Y.T)
    ref = C[np.ix_(i1, i0)] @ np.linalg.solve(C[np.ix_(i0, i0)], delta)
    assert np.linalg.norm(moved - ref) < 1e-3 * np.linalg.norm(delta)
    if correlated:
        assert np.linalg.norm(moved - delta) < 0.1 * np.linalg.norm(delta)
    else:
        assert np.linalg.norm(moved - delta) > 0.5 * np.linalg.norm(delta)


def test_condition_rejects_bad_via_points(pose_promp):
    with pytest.raises(InvalidInputError):
        pose_promp.condition([ViaPoint(0.5, "arm0.pos", [0.0, np.nan, 0.0])])
    with pytest.raises(InvalidInputError):
        pose_promp.condition([ViaPoint(0.5, "arm0.pos", [0.0, 0.0])])
    with pytest.raises(InvalidInputError):
        pose_promp.condition([ViaPoint(1.5, "arm0.pos", [0.0, 0.0, 0.0])])
    with pytest.raises(DerepsError):
        pose_promp.condition([ViaPoint(0.5, "arm9.pos", [0.0, 0.0, 0.0])])


# ---------------------------------------------------------------- degenerate
def test_single_demo_raises(demos3):
    t, q, *_ = demos3[0]
    with pytest.raises(DemonstrationError):
        ProMP.fit([(t, q)])
    with pytest.raises(DemonstrationError):
        ProMP.fit([])


def test_identical_demos_are_regularised(demos3):
    t, q, *_ = demos3[0]
    p = ProMP.fit([(t, q), (t.copy(), q.copy())])
    # MLE covariance is exactly 0; the documented regulariser leaves min_var * I
    np.testing.assert_allclose(p.cov, 1e-12 * np.eye(p.dim), rtol=1e-12, atol=0)
    np.linalg.cholesky(p.cov)
    w = p.sample_weights(np.random.default_rng(0), 3)
    assert np.all(np.isfinite(w))
    assert np.isfinite(p.log_likelihood(t, q))
    p2 = ProMP.fit([(t, q), (t, q)], min_var=1e-6)
    np.testing.assert_allclose(np.diag(p2.cov), 1e-6)


def test_invalid_configuration_and_demonstrations_raise(demos3):
    for n in (0, 1, 2.5):
        with pytest.raises(ConfigError):
            GaussianBasis(n)
    with pytest.raises(ConfigError):
        GaussianBasis(10, width=-1.0)
    t, q, *_ = demos3[0]
    t2, q2, *_ = demos3[1]
    with pytest.raises(ConfigError):
        ProMP.fit([(t, q), (t2, q2)], ridge=-1.0)
    qn = q.copy()
    qn[4, 1] = np.nan
    with pytest.raises(DemonstrationError):
        ProMP.fit([(t, qn), (t2, q2)])
    with pytest.raises(DemonstrationError):
        ProMP.fit([(t[::-1], q), (t2, q2)])  # time not increasing
    with pytest.raises(DemonstrationError):
        ProMP.fit([(t, q[:, :2]), (t2, q2)])  # inconsistent DoF counts
    with pytest.raises(DerepsError):
        ProMP.fit([(t, q), (t2, q2)], layout=pose_layout(1))


# ------------------------------------------------------- likelihood (Eq. 8)
def test_log_likelihood_equals_scipy_eq8(promp3):
    # a held-out demo of the same family: the 21st of the fixture's generator
    t, q, *_ = sinusoid_demos(np.random.default_rng(0), 21, 3)[-1]
    z = phase_of(t)
    ref = 0.0
    for g in range(t.size):
        P = explicit_psi(promp3, z[g], promp3.duration)[0::2]
        cov = P @ promp3.cov @ P.T + np.diag(promp3.obs_var)
        ref += stats.multivariate_normal(P @ promp3.mean, cov).logpdf(q[g])
    ll = promp3.log_likelihood(t, q)
    assert ll == pytest.approx(ref, rel=1e-8)
    # a demo-like trajectory is more likely than the same one shifted
    assert promp3.log_likelihood(t, q + 0.5) < ll - 100


def test_log_likelihood_rejects_nan_values(promp3, demos3):
    t, q, *_ = demos3[0]
    bad = q.copy()
    bad[3, 1] = np.nan
    with pytest.raises(DerepsError):  # not a NaN log-likelihood
        promp3.log_likelihood(t, bad)
    tb = t.copy()
    tb[2] = np.nan
    with pytest.raises(DerepsError):
        promp3.log_likelihood(tb, q)


def test_log_likelihood_rejects_mismatched_lengths(promp3, demos3):
    t, q, *_ = demos3[0]
    with pytest.raises(InvalidInputError):  # not numpy's broadcast ValueError
        promp3.log_likelihood(t[:10], q[:5])
    with pytest.raises(InvalidInputError):  # not a silent broadcast to NaN
        promp3.log_likelihood(t[:1], q[:5])
    with pytest.raises(InvalidInputError):
        promp3.log_likelihood(t, q[:, :2])


def test_inputs_are_not_mutated_nor_aliased(demos3):
    trajs = [(t.copy(), q.copy()) for t, q, *_ in demos3[:5]]
    copies = [(t.copy(), q.copy()) for t, q in trajs]
    p = ProMP.fit(trajs)
    for (t, q), (tc, qc) in zip(trajs, copies, strict=True):
        np.testing.assert_array_equal(t, tc)
        np.testing.assert_array_equal(q, qc)
    mean = p.mean.copy()
    trajs[0][1][:] += 100.0  # the fitted ProMP holds copies, not views of the inputs
    np.testing.assert_array_equal(p.mean, mean)
    t, q = copies[1]
    tq = (t.copy(), q.copy())
    p.log_likelihood(t, q)
    W = p.sample_weights(np.random.default_rng(0), 2)
    Wc = W.copy()
    z = np.linspace(0, 1, 7)
    zc = z.copy()
    p.trajectories(W, z)
    target = np.array([0.1, 0.2, 0.3])
    p.condition([ViaPoint(0.5, [0, 1, 2], target, target)])
    np.testing.assert_array_equal(t, tq[0])
    np.testing.assert_array_equal(q, tq[1])
    np.testing.assert_array_equal(W, Wc)
    np.testing.assert_array_equal(z, zc)
    np.testing.assert_array_equal(target, [0.1, 0.2, 0.3])


# --------------------------------------------------------------- pose demos
def test_fit_poses_makes_flipped_quaternions_continuous():
    rng = np.random.default_rng(6)
    true_q, demos, times = [], [], []
    for i in range(8):
        T = int(rng.integers(60, 140))
        t = np.linspace(0.0, rng.uniform(1.0, 2.0), T)
        z = t / t[-1]
        poses = np.zeros((T, 2, 7))
        poses[:, :, :3] = rng.normal(0, 0.01, 3) + z[:, None, None] * np.array([0.3, 0.1, -0.2])
        q0 = quat_from_axis_angle([1.0, 0.5, 0.2], 1.2 * z + 0.05 * rng.standard_normal())
        q1 = quat_from_axis_angle([0.0, 1.0, -1.0], -0.9 * z + 2.5)
        q = np.stack([q0, q1], axis=1)
        true_q.append(q)
        signs = rng.choice([-1.0, 1.0], size=(T, 2, 1))  # random flips at every step
        if i == 0:
            signs[0] = -1.0  # the reference (demo 0, step 0) is itself flipped
        poses[:, :, 3:] = q * signs
        demos.append(Demonstration.from_arrays(t, poses))
        times.append(t)
    p = ProMP.fit_poses(demos)
    assert p.layout.indices("arm1.quat") == (10, 11, 12, 13)
    quat_idx = list(p.layout.indices("quat"))
    for i, (t, q) in enumerate(zip(times, true_q, strict=True)):
        pos, _ = p.trajectories(p.demo_weights[i], phase_of(t))
        # continuous and all in the hemisphere of demo 0's (flipped) first quaternion
        expected = -q.reshape(len(t), -1)
        assert np.abs(pos[:, quat_idx] - expected).max() < 1e-3, i
        _, qr = dofs_to_poses(pos)
        assert quat_angle(qr, q).max() < 2e-3
    # the mean trajectory has no jumps and renormalises to unit quaternions
    mp, _ = p.mean_trajectory(np.linspace(0, 1, 200))
    assert np.abs(np.diff(mp[:, quat_idx], axis=0)).max() < 0.02
    _, qm = dofs_to_poses(mp)
    np.testing.assert_allclose(np.linalg.norm(qm, axis=-1), 1.0, atol=1e-12)
    assert np.abs(np.linalg.norm(mp[:, 3:7], axis=-1) - 1).max() > 0  # raw DoFs are not unit
