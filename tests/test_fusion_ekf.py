"""PoseEkf: angle wrapping, gating, covariance health, odom continuity, NIS consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ductd.fusion import FusionConfig, PoseEkf, pose_residual, wrap_angle
from ductd.fusion.ekf import compose_pose, invert_pose
from ductd.fusion.synthetic import anisotropic_covariance

BASE_M = 0.14
angles = st.floats(-50.0, 50.0, allow_nan=False)


def is_spd(p: np.ndarray) -> bool:
    return bool(np.array_equal(p, p.T) and np.linalg.eigvalsh(p).min() > 0.0)


@given(angles)
def test_wrap_angle_range_and_equivalence(a: float) -> None:
    w = wrap_angle(a)
    assert -math.pi <= w < math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@given(st.floats(-math.pi, math.pi), st.floats(-0.5, 0.5))
def test_pose_residual_is_the_short_way_round(theta: float, delta: float) -> None:
    z = np.array([[0.0], [0.0], [wrap_angle(theta + delta)]])
    hx = np.array([[0.0], [0.0], [theta]])
    assert pose_residual(z, hx)[2, 0] == pytest.approx(delta, abs=1e-9)


@given(
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles),
    st.tuples(st.floats(-5, 5), st.floats(-5, 5), angles),
)
def test_compose_with_inverse_is_identity(a: tuple, b: tuple) -> None:
    back = compose_pose(compose_pose(a, b), invert_pose(b))
    assert back[0] == pytest.approx(a[0], abs=1e-9)
    assert back[1] == pytest.approx(a[1], abs=1e-9)
    assert wrap_angle(back[2] - a[2]) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("theta", [math.pi - 0.01, -math.pi + 0.01])
def test_pose_update_across_pi_wraps(theta: float) -> None:
    ekf = PoseEkf(FusionConfig(initial_yaw_std_rad=0.1), BASE_M, initial_pose=(0.0, 0.0, theta))
    z = (0.0, 0.0, wrap_angle(theta + math.copysign(0.03, theta)))  # 0.03 rad across ±pi
    result = ekf.update_pose(z, np.diag([1e-4, 1e-4, 0.01**2]))
    assert result.accepted
    assert abs(float(result.innovation[2, 0])) == pytest.approx(0.03, abs=1e-9)
    yaw = ekf.map_pose[2]
    assert -math.pi <= yaw < math.pi
    assert abs(wrap_angle(yaw - z[2])) < 0.005  # pulled almost all the way, the short way


def test_predict_moves_along_heading_and_turns() -> None:
    ekf = PoseEkf(FusionConfig(), BASE_M, initial_pose=(1.0, 2.0, math.pi / 2))
    ekf.predict(0.1, 0.01, 0.01)
    x, y, yaw = ekf.map_pose
    assert (x, y, yaw) == pytest.approx((1.0, 2.01, math.pi / 2), abs=1e-12)
    assert ekf.x[3] == pytest.approx(0.1)
    ekf.predict(0.1, -0.007, 0.007)  # turn in place by 0.1 rad
    assert ekf.map_pose[2] == pytest.approx(math.pi / 2 + 0.1)
    assert ekf.x[4] == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ekf.predict(0.0, 0.0, 0.0)


def test_slip_inflates_process_noise() -> None:
    calm, slippy = PoseEkf(FusionConfig(), BASE_M), PoseEkf(FusionConfig(), BASE_M)
    for _ in range(50):
        calm.predict(0.02, 0.002, 0.002)
        slippy.predict(0.02, 0.002, 0.002, slipping=True)
    ratio = slippy.map_covariance[0, 0] / calm.map_covariance[0, 0]
    assert ratio > 10.0


def test_outlier_pose_is_gated_and_counted() -> None:
    ekf = PoseEkf(FusionConfig(), BASE_M)
    r = np.diag([0.01**2, 0.01**2, 0.01**2])
    before = ekf.x
    result = ekf.update_pose((1.0, 0.0, 0.0), r)
    assert not result.accepted and result.nis > result.gate
    assert ekf.gated_pose_updates == 1 and ekf.accepted_pose_updates == 0
    assert np.array_equal(ekf.x, before)
    good = ekf.update_pose((0.005, -0.005, 0.002), r)
    assert good.accepted and good.nis < good.gate
    assert ekf.accepted_pose_updates == 1
    assert ekf.last_pose_update is good


def test_gated_poses_are_forced_after_a_long_disagreement() -> None:
    config = FusionConfig.model_validate({"gating": {"pose_force_after": 3}})
    ekf = PoseEkf(config, BASE_M)
    r = np.eye(3) * 1e-4
    results = [ekf.update_pose((2.0, 0.0, 0.0), r) for _ in range(4)]
    assert [x.accepted for x in results] == [False, False, False, True]
    assert results[-1].forced and ekf.forced_pose_updates == 1
    assert ekf.map_pose[0] == pytest.approx(2.0, abs=0.01)


def test_gyro_outlier_gated_and_invalid_inputs_rejected() -> None:
    ekf = PoseEkf(FusionConfig(), BASE_M)
    assert not ekf.update_gyro(30.0, 1e-4).accepted  # a glitched I2C read
    assert ekf.gated_gyro_updates == 1
    assert not ekf.update_gyro(math.nan).valid
    assert not ekf.update_pose((0.0, math.inf, 0.0), np.eye(3)).valid
    assert ekf.invalid_gyro_updates == 1 and ekf.invalid_pose_updates == 1
    with pytest.raises(ValueError):
        ekf.update_pose((0.0, 0.0, 0.0), np.eye(2))


def test_odom_pose_never_jumps_on_scan_updates() -> None:
    ekf = PoseEkf(FusionConfig(), BASE_M)
    for _ in range(200):
        ekf.predict(0.02, 0.002, 0.0022)
    odom_before, map_before = ekf.odom_pose, ekf.map_pose
    result = ekf.update_pose(
        (map_before[0] + 0.05, map_before[1] - 0.03, map_before[2] + 0.02), np.eye(3) * 1e-3
    )
    assert result.accepted
    assert ekf.map_pose[0] - map_before[0] > 0.005  # the map pose jumped ...
    assert ekf.odom_pose == pytest.approx(odom_before, abs=1e-12)  # ... odom did not
    # and odom keeps moving by the same increments as map afterwards
    ekf.predict(0.02, 0.002, 0.002)
    step_map = compose_pose(invert_pose(compose_pose(ekf.map_to_odom, odom_before)), ekf.map_pose)
    step_odom = compose_pose(invert_pose(odom_before), ekf.odom_pose)
    assert step_map == pytest.approx(step_odom, abs=1e-9)
    # the odom covariance is dead reckoning: scan matches did not shrink it
    assert np.trace(ekf.odom_covariance) > np.trace(ekf.map_covariance)


@settings(max_examples=5, deadline=None, derandomize=True)
@given(st.integers(0, 2**31 - 1))
def test_covariance_stays_symmetric_pd_over_long_runs(seed: int) -> None:
    rng = np.random.default_rng(seed)
    ekf = PoseEkf(FusionConfig(), BASE_M)
    for i in range(2500):
        d = rng.normal(0.0, 0.003, 2) * (rng.random() < 0.8)
        ekf.predict(0.02, float(d[0]), float(d[1]), slipping=bool(rng.random() < 0.05))
        ekf.update_gyro(float(rng.normal(0.0, 0.05)))
        if i % 5 == 0:
            axis = float(rng.uniform(-math.pi, math.pi))
            r = anisotropic_covariance(axis, float(10 ** rng.uniform(-2, 2)), 0.01, 0.01)
            ekf.update_pose(np.array(ekf.map_pose) + rng.normal(0, 0.01, 3), r)
        if i % 500 == 0:
            assert is_spd(ekf.P)
    assert is_spd(ekf.P)
    assert is_spd(ekf.odom_covariance)
    assert np.all(np.isfinite(ekf.x))


def test_nis_is_consistent_when_the_model_is_right() -> None:
    """Noise drawn from the filter's own model: mean NIS ≈ measurement dimension.

    The odometry noise is given per second here (the per-metre terms are zero): noise
    proportional to the *measured* motion cannot be sampled exactly from the truth.
    """
    config = FusionConfig.model_validate(
        {
            "odometry": {
                "odom_var_per_m_m": 0.0,
                "odom_var_per_rad_m": 0.0,
                "yaw_var_per_m_rad": 0.0,
                "yaw_var_per_rad_rad": 0.0,
                "odom_var_floor_m2_s": 4e-5,
                "yaw_var_floor_rad2_s": 1e-5,
            }
        }
    )
    odo, gyro_cfg = config.odometry, config.gyro
    rng = np.random.default_rng(7)
    ekf = PoseEkf(config, BASE_M)
    truth = np.zeros(3)
    bias = 0.02
    dt = 0.02
    sd_ds, sd_dth = (
        math.sqrt(odo.odom_var_floor_m2_s * dt),
        math.sqrt(odo.yaw_var_floor_rad2_s * dt),
    )
    r_scan = anisotropic_covariance(0.4, 0.03, 0.01, 0.01)
    pose_nis, gyro_nis = [], []
    for i in range(6000):
        v, w = 0.08, 0.3 * math.sin(0.2 * i * dt)
        ds, dth = v * dt, w * dt
        ds_meas, dth_meas = ds + rng.normal(0, sd_ds), dth + rng.normal(0, sd_dth)
        heading = truth[2] + 0.5 * dth
        truth += (ds * math.cos(heading), ds * math.sin(heading), dth)
        bias += gyro_cfg.bias_walk_rad_s2 * math.sqrt(dt) * rng.normal()
        ekf.predict(dt, ds_meas - dth_meas * BASE_M / 2, ds_meas + dth_meas * BASE_M / 2)
        gyro = w + bias + rng.normal(0, math.sqrt(gyro_cfg.gyro_var_rad2_s2))
        g = ekf.update_gyro(gyro)
        if i > 500:
            gyro_nis.append(g.nis)
        if i % 5 == 0:
            z = truth + rng.multivariate_normal(np.zeros(3), r_scan)
            p = ekf.update_pose(z, r_scan)
            if i > 500:
                pose_nis.append(p.nis)
    assert np.mean(pose_nis) == pytest.approx(3.0, rel=0.1)
    assert np.mean(gyro_nis) == pytest.approx(1.0, rel=0.1)
    assert ekf.gated_pose_updates <= 0.005 * len(pose_nis) + 2
    assert ekf.gyro_bias_rad_s == pytest.approx(bias, abs=3 * ekf.gyro_bias_std_rad_s)


def test_reset_pose_moves_the_map_pose_but_not_the_odom_pose() -> None:
    ekf = PoseEkf(FusionConfig(), wheel_base_m=0.14)
    for _ in range(50):
        ekf.predict(0.02, 0.002, 0.0021)
    odom_before = ekf.odom_pose
    covariance = np.diag([0.01, 0.02, 0.003])
    ekf.reset_pose((1.5, -0.5, 3.2), covariance)
    assert ekf.map_pose[:2] == pytest.approx((1.5, -0.5))
    assert ekf.map_pose[2] == pytest.approx(3.2 - 2 * np.pi)  # wrapped
    np.testing.assert_allclose(ekf.map_covariance, covariance)
    assert ekf.odom_pose == pytest.approx(odom_before)
    with pytest.raises(ValueError, match="3x3"):
        ekf.reset_pose((0.0, 0.0, 0.0), np.eye(2))


def _correlated_ekf() -> PoseEkf:
    """An EKF that drove a curve: its x, y and heading errors are correlated."""
    ekf = PoseEkf(FusionConfig(initial_yaw_std_rad=0.05), wheel_base_m=BASE_M)
    for k in range(200):
        ekf.predict(0.02, 0.0018 + 0.0004 * math.sin(0.05 * k), 0.0022)
    return ekf


def test_a_fixed_direction_is_never_moved_by_a_pose_update() -> None:
    """Along a featureless duct (here: along x) a scan match says nothing; with that
    direction fixed, a correction across it and of the heading leaves x alone, though
    the state's correlations would otherwise move it (checked without ``fixed``)."""
    along = np.array([[1.0], [0.0], [0.0]])
    r = np.diag([1e4, 1e-4, 1e-4])
    free = _correlated_ekf()
    pinned = _correlated_ekf()
    x0, y0, t0 = pinned.map_pose
    z = (x0, y0 + 0.03, t0 + 0.02)
    assert free.update_pose(z, r).accepted
    odom_before = pinned.odom_pose
    result = pinned.update_pose(z, r, fixed=along)
    assert result.accepted
    assert abs(free.map_pose[0] - x0) > 1e-3  # the correlations move x ...
    assert pinned.map_pose[0] == pytest.approx(x0, abs=1e-12)  # ... unless it is fixed
    assert pinned.map_pose[1] == pytest.approx(free.map_pose[1], abs=5e-3)
    assert abs(wrap_angle(pinned.map_pose[2] - t0)) > 0.01  # the heading was corrected
    assert is_spd(pinned.P)
    assert pinned.P[0, 0] >= free.P[0, 0]  # less was learnt about x
    assert pinned.odom_pose == pytest.approx(odom_before)  # the jump went into map -> odom
    with pytest.raises(ValueError, match="finite"):
        pinned.update_pose(z, r, fixed=np.array([[math.nan], [0.0], [0.0]]))


def test_stacked_covariance_products_equal_one_matrix_at_a_time() -> None:
    """predict and the gyro update move the map and odom covariances in one stacked
    product each: the values are exactly those of filterpy's predict and of the Joseph
    update done on each matrix alone (the formulas as first written, here)."""
    from filterpy.kalman import ExtendedKalmanFilter

    from ductd.fusion.ekf import H_GYRO, STATE_DIM

    ekf = PoseEkf(FusionConfig(), wheel_base_m=0.14)
    rng = np.random.default_rng(5)
    for step in range(400):
        kf = ekf.filter
        p_before, odom_before, x_before = kf.P.copy(), ekf._p_odom.copy(), kf.x.copy()
        dl, dr = (float(v) for v in rng.normal(0.002, 0.001, 2))
        ekf.predict(0.02 + 0.01 * rng.random(), dl, dr, slipping=step % 7 == 0)
        # filterpy's own predict from the same state, F and Q
        reference = ExtendedKalmanFilter(dim_x=STATE_DIM, dim_z=1)
        reference.x, reference.P, reference.F, reference.Q = x_before, p_before, kf.F, kf.Q
        reference.predict_x = lambda u: None  # (the state moved as before: compared below)
        reference.predict()
        assert np.array_equal(kf.P_prior, reference.P)
        assert np.array_equal(kf.P, 0.5 * (reference.P + reference.P.T))
        odom = kf.F @ odom_before @ kf.F.T + kf.Q
        assert np.array_equal(ekf._p_odom, 0.5 * (odom + odom.T))
        # the gyro update, each covariance alone
        p_before, odom_before, x_before = kf.P.copy(), ekf._p_odom.copy(), kf.x.copy()
        var = 1e-4 * (1.0 + rng.random())
        omega = float(x_before[4, 0] + x_before[5, 0] + rng.normal(0.0, 0.005))
        result = ekf.update_gyro(omega, var)
        if not result.accepted:
            continue

        def joseph(p: np.ndarray, var: float) -> tuple[np.ndarray, np.ndarray]:
            pht = p @ H_GYRO.T
            k = pht / (float((H_GYRO @ pht)[0, 0]) + var)
            i_kh = np.eye(STATE_DIM) - k @ H_GYRO
            out = i_kh @ p @ i_kh.T + (var * k) @ k.T
            return 0.5 * (out + out.T), k

        p_new, k = joseph(p_before, var)
        assert np.array_equal(kf.P, p_new) and np.array_equal(kf.K, k)
        assert np.array_equal(ekf._p_odom, joseph(odom_before, var)[0])
        x_new = x_before + k * float(result.innovation[0, 0])
        x_new[2, 0] = (x_new[2, 0] + math.pi) % (2.0 * math.pi) - math.pi
        assert np.array_equal(kf.x, x_new)
