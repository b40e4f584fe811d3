"""The metrics of design.md section 11 on signals whose answers are known."""

import math

import numpy as np
import pytest

from flexforce.analysis.metrics import METRIC_KEYS, compute_metrics
from flexforce.analysis.results import SimulationResult, group_signals

RATE = 10000.0


def synthetic(horizon=6.0, rate=RATE, **overrides):
    """A run whose every signal is an analytic function of time."""
    t = np.arange(int(round(horizon * rate)) + 1) / rate
    n = len(t)
    zeros3 = np.zeros((n, 3))
    p_d = np.column_stack([np.full(n, 0.5), 0.1 * np.cos(t), 0.1 * np.sin(t)])
    signals = {
        "q": zeros3.copy(), "q_d": zeros3.copy(), "theta": zeros3.copy(),
        "theta_d": zeros3.copy(), "q_hat": zeros3.copy(),
        "p": p_d.copy(), "p_d": p_d, "F": np.full(n, 200.0),
        "F_d": np.full(n, 200.0), "tau": zeros3.copy(), "S": zeros3.copy(),
    }
    signals.update(overrides)
    return SimulationResult(t, signals, meta={
        "wall_time_s": 1.5, "rhs_evaluations": 10, "engine": "test",
        "solver": "none"})


def test_every_key_present_and_json_types():
    metrics = compute_metrics(synthetic(), 1.0, 2.0)
    assert tuple(metrics) == METRIC_KEYS
    assert metrics["rhs_evaluations"] == 10
    assert metrics["engine"] == "test"
    assert len(metrics["flex_max_rad"]) == 3


def test_position_error_is_in_plane_only():
    base = synthetic()
    t = base.time
    # 0.02 m into the wall along x (not an in-plane error) plus a constant
    # in-plane offset (3, 4) mm whose norm is 5 mm.
    p = base.signals["p_d"] + np.array([0.02, 0.003, 0.004])
    metrics = compute_metrics(synthetic(p=p), 1.0, 2.0)
    assert metrics["position_error_rms_m"] == pytest.approx(0.005, rel=1e-9)
    assert metrics["position_error_max_m"] == pytest.approx(0.005, rel=1e-9)
    assert metrics["penetration_mean_m"] == pytest.approx(0.02, rel=1e-9)
    assert len(t) == 60001


def test_force_windows_and_recovery():
    t = synthetic().time
    # A sine of amplitude 2 N before the disturbance, then an error of 5 N
    # that decays as 5 exp(-(t-2)/0.1): below 1 N after 0.1 ln 5 s.
    error = np.where(t < 2.0, 2.0 * np.sin(2 * np.pi * 10 * t),
                     5.0 * np.exp(-(t - 2.0) / 0.1))
    metrics = compute_metrics(synthetic(F=200.0 + error), 1.0, 2.0)
    assert metrics["force_error_rms_N_pre"] == pytest.approx(math.sqrt(2),
                                                             rel=1e-3)
    assert metrics["force_error_max_N_pre"] == pytest.approx(2.0, rel=1e-3)
    tail = 5.0 * math.exp(-0.5 / 0.1)
    assert metrics["force_error_max_N_post"] == pytest.approx(tail, rel=1e-3)
    assert metrics["force_recovery_s"] == pytest.approx(0.1 * math.log(5),
                                                        abs=2 / RATE)


def test_recovery_zero_when_force_never_leaves():
    metrics = compute_metrics(synthetic(), 1.0, 2.0)
    assert metrics["force_recovery_s"] == 0.0


def test_no_disturbance_leaves_post_windows_undefined():
    metrics = compute_metrics(synthetic(), 1.0, None)
    assert metrics["force_error_rms_N_post"] is None
    assert metrics["force_recovery_s"] is None
    assert metrics["force_error_rms_N_pre"] == 0.0


def test_convergence_time_of_a_decaying_error():
    t = synthetic().time
    error = 0.01 * np.exp(-t / 0.2)
    q = np.column_stack([error, error / 2, error / 4])
    metrics = compute_metrics(synthetic(q=q), 1.0, 2.0)
    assert metrics["convergence_s"] == pytest.approx(0.2 * math.log(10),
                                                     abs=2 / RATE)
    assert metrics["joint_error_rms_rad"][0] == pytest.approx(
        np.sqrt(np.mean(error[t >= 1.0] ** 2)), rel=1e-9)


def test_chattering_index_of_a_known_square_wave():
    t = synthetic().time
    # A square wave of amplitude 1 N m at 50 Hz has total variation
    # 2 N m per half period: 200 N m/s.
    square = np.sign(np.sin(2 * np.pi * 50 * t + 0.1))
    tau = np.column_stack([square, np.zeros_like(t), 3.0 * np.ones_like(t)])
    metrics = compute_metrics(synthetic(tau=tau), 1.0, 2.0)
    assert metrics["chattering_index"][0] == pytest.approx(200.0, rel=0.01)
    assert metrics["chattering_index"][1] == 0.0
    assert metrics["tau_peak_Nm"] == pytest.approx([1.0, 0.0, 3.0])


def test_high_frequency_torque_separates_switching_from_ringing():
    t = synthetic().time
    ringing = 10.0 * np.sin(2 * np.pi * 100 * t)      # joint ringing
    switching = 0.5 * np.sin(2 * np.pi * 2000 * t)    # switching
    tau = np.column_stack([ringing, ringing + switching, switching])
    metrics = compute_metrics(synthetic(tau=tau), 1.0, 2.0)
    hf = metrics["tau_hf_rms_Nm"]
    assert hf[0] < 0.02
    assert hf[1] == pytest.approx(0.5 / math.sqrt(2), rel=0.02)
    assert hf[2] == pytest.approx(0.5 / math.sqrt(2), rel=0.02)


def test_high_frequency_torque_undefined_on_a_coarse_log():
    metrics = compute_metrics(synthetic(rate=1000.0), 1.0, 2.0)
    assert metrics["tau_hf_rms_Nm"] == [None, None, None]


def test_group_signals_orders_vector_columns():
    labels = ["F", "q[1]", "q[0]", "q[2]"]
    values = np.array([[1.0, 20.0, 10.0, 30.0]])
    grouped = group_signals(labels, values)
    assert grouped["F"].tolist() == [1.0]
    assert grouped["q"].tolist() == [[10.0, 20.0, 30.0]]


def test_observer_error_counts_from_0_1_s():
    # design.md 11: max |q_hat - q| after 0.1 s. A 0.05 rad start error
    # that ends at 0.1 s, then a 1e-4 rad ripple.
    t = synthetic().time
    error = np.where(t < 0.1, 0.05, 1e-4 * np.sin(2 * np.pi * 7 * t))
    metrics = compute_metrics(
        synthetic(q_hat=np.column_stack([error] * 3)), 1.0, 2.0)
    np.testing.assert_allclose(metrics["observer_error_max_rad"], 1e-4,
                               rtol=1e-6)


def test_motor_error_is_theta_against_theta_d():
    # theta_d = q_d + 0.01 (the springs' deflection) and theta - theta_d a
    # 1 mrad sine: RMS 1e-3 / sqrt(2) over the whole periods of [1, 6] s;
    # theta - q_d would give about 0.01.
    t = synthetic().time
    theta_d = np.full((t.size, 3), 0.01)
    theta = theta_d + 1e-3 * np.sin(2 * np.pi * 5 * t)[:, None]
    metrics = compute_metrics(synthetic(theta=theta, theta_d=theta_d), 1.0,
                              None)
    np.testing.assert_allclose(metrics["motor_error_rms_rad"],
                               1e-3 / math.sqrt(2), rtol=1e-3)


def test_chattering_index_samples_the_torque_at_1_khz():
    # A 1 kHz sine sampled at 1 kHz is constant: it adds no variation, so
    # joint 1 keeps the 50 Hz square wave's 200 N m/s and joint 2, which
    # carries the sine alone, has none (design.md 11's 1 kHz resampling).
    t = synthetic().time
    square = np.sign(np.sin(2 * np.pi * 50 * t + 0.1))
    fast = 0.5 * np.sin(2 * np.pi * 1000 * t + 0.3)
    tau = np.column_stack([square + fast, fast, np.zeros_like(t)])
    metrics = compute_metrics(synthetic(tau=tau), 1.0, 2.0)
    assert metrics["chattering_index"][0] == pytest.approx(200.0, rel=0.01)
    assert metrics["chattering_index"][1] == pytest.approx(0.0, abs=1e-6)
