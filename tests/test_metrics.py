"""The metrics of design.md section 11 on signals whose answers are known."""

import math
import re
from pathlib import Path

import numpy as np
import pytest

from flexforce.analysis.metrics import (
    CHATTER_METRICS, METRIC_KEYS, POST_METRICS, STEADY_METRICS, compute_metrics,
    empty_metric_reasons)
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


def test_the_keys_are_design_md_section_11s_in_order():
    # metrics.json holds the keys that design.md section 11 lists, and no
    # other: every `name` of that section, in the order it names them.
    design = (Path(__file__).resolve().parent.parent / "docs"
              / "design.md").read_text()
    section = design.split("## 11. Metrics")[1].split("\n## ")[0]
    named = re.findall(r"`([A-Za-z][A-Za-z0-9_]*)`", section)
    assert tuple(dict.fromkeys(named)) == METRIC_KEYS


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


# --- every time window of design.md section 11 ------------------------------
#
# t_s = 1 s, t_dist = 2 s, horizon 6 s at 10 kHz: samples i = 0 .. 60000,
# t = i / RATE. The windows, as sample counts:
#   whole run       [0, 6]        60001 samples
#   observer        [0.1, 6]      i >= 1000
#   steady          [1, 6]        i = 10000 .. 60000   (50001)
#     of which      [1, 2)        i = 10000 .. 19999   (10000)
#     and           [2, 6]        i = 20000 .. 60000   (40001)
#   pre             [1, 2)        10000
#   post            [2.5, 6]      i = 25000 .. 60000   (35001)
# Every signal below is piecewise constant (or a known ramp / sine) on
# these segments, with something large in each part of the run that a
# window must leave out.

T_S, T_DIST = 1.0, 2.0
STEADY_N, PRE_N, AFTER_N, POST_N = 50001, 10000, 40001, 35001


def _segments(t, pieces):
    """Piecewise signal: `pieces` is [(start_s, value), ...] in order, each
    value (scalar or 3-vector) held from its start to the next start. The
    starts are placed by sample index so that the counts above are exact."""
    index = np.arange(t.size)
    first = np.asarray(pieces[0][1], float)
    out = np.zeros((t.size,) + first.shape)
    for k, (start, value) in enumerate(pieces):
        stop = pieces[k + 1][0] if k + 1 < len(pieces) else np.inf
        lo, hi = round(start * RATE), (np.inf if stop == np.inf
                                       else round(stop * RATE))
        out[(index >= lo) & (index < hi)] = value
    return out


def windowed_run():
    """A run with a feature in every window of design.md 11 (see above)."""
    base = synthetic()
    t = base.time
    assert t.size == 60001 and t[10000] == 1.0 and t[20000] == 2.0

    # Contact point: a 50 mm in-plane / 100 mm deep transient before t_s;
    # then 10 mm in plane, 20 mm deep over [1, 2); 5 mm, 10 mm over [2, 6].
    offset = _segments(t, [(0.0, [0.10, 0.030, 0.040]),
                           (1.0, [0.02, 0.006, 0.008]),
                           (2.0, [0.01, 0.003, -0.004])])
    p = base.signals["p_d"] + offset

    # Force error: 50 N before t_s; +2 then -3 N over the pre window; 8 N
    # just after t_dist, 0.5 N from 2.3 s (recovered), then +0.3 / -0.6 N
    # over the post window.
    F_d = 200.0 + 10.0 * np.sin(t)
    F = F_d + _segments(t, [(0.0, 50.0), (1.0, 2.0), (1.5, -3.0),
                            (2.0, 8.0), (2.3, 0.5), (2.5, 0.3), (4.0, -0.6)])

    # Joints: q_d moves and q != q_d, so theta - q and theta - q_d differ.
    q_d = (np.array([0.1, -0.2, 0.3])
           + 0.05 * np.sin(t)[:, None] * np.array([1.0, 2.0, 3.0]))
    scale = np.array([1.0, 1.5, 1.8])
    joint_error = _segments(t, [(0.0, 0.2 * scale), (0.7, 5e-4 * scale),
                                (2.0, 2e-4 * scale)])
    q = q_d + joint_error
    # Spring deflection theta - q: a constant, with a one-sample spike at
    # t = 0.5 s (before t_s, inside the whole run), negative on joint 2.
    deflection = np.tile([0.01, 0.02, 0.015], (t.size, 1))
    deflection[5000] = [0.05, -0.04, 0.03]
    theta = q + deflection
    motor_error = _segments(t, [(0.0, 0.3 * scale), (1.0, 1e-3 * scale),
                                (2.0, 4e-4 * scale)])
    theta_d = theta - motor_error
    # Observer: 50 mrad before 0.1 s, then 2, 1, 0.5 mrad until t_s (which
    # counts: its window starts at 0.1 s, not t_s), then 0.1 mrad.
    obs_scale = np.array([1.0, 0.5, 0.25])
    q_hat = q + _segments(t, [(0.0, 0.05 * np.ones(3)),
                              (0.1, 2e-3 * obs_scale),
                              (1.0, 1e-4 * np.ones(3))])

    # Torque: 100 N m before t_s; 3 N m ringing at 100 Hz over [1, 2); a
    # 100 Hz square wave of 5, 6, 7 N m only over [t_dist, t_dist + 0.5);
    # over the post window joint 1 a 0.4 N m/s ramp plus a 0.1 N m 2 kHz
    # sine (switching; sampled at 1 kHz it is constant), joint 2 a
    # -0.8 N m/s ramp, joint 3 a constant 1 N m.
    i = np.arange(t.size)
    tau = np.zeros((t.size, 3))
    tau[i < 10000] = 100.0
    pre_ring = (i >= 10000) & (i < 20000)
    tau[pre_ring] = 3.0 * np.sin(2 * np.pi * 100 * t[pre_ring])[:, None]
    burst = (i >= 20000) & (i < 25000)
    # a half period is 50 samples: +A on i = 20000..20049, -A on the next 50
    square = np.where(((i[burst] - 20000) // 50) % 2 == 0, 1.0, -1.0)
    tau[burst] = square[:, None] * np.array([5.0, 6.0, 7.0])
    post = i >= 25000
    tp = t[post] - 2.5
    tau[post, 0] = 0.4 * tp + 0.1 * np.sin(2 * np.pi * 2000 * t[post])
    tau[post, 1] = -0.8 * tp
    tau[post, 2] = 1.0

    # Sliding variable: large over [t_dist, t_dist + 0.5), small after.
    S = _segments(t, [(0.0, 9.0 * np.ones(3)), (2.0, 4.0 * np.ones(3)),
                      (2.5, np.array([0.1, 0.2, 0.3]))])

    return synthetic(p=p, F=F, F_d=F_d, q=q, q_d=q_d, theta=theta,
                     theta_d=theta_d, q_hat=q_hat, tau=tau, S=S)


@pytest.fixture(scope="module")
def windowed():
    return compute_metrics(windowed_run(), T_S, T_DIST)


def test_position_metrics_count_from_t_s(windowed):
    # design.md 11: from t_s to the end. In plane 10 mm on [1, 2) and 5 mm
    # on [2, 6]; depth 20 mm then 10 mm. The 50 mm / 100 mm before t_s must
    # not count.
    rms = math.sqrt((PRE_N * 0.010 ** 2 + AFTER_N * 0.005 ** 2) / STEADY_N)
    depth = (PRE_N * 0.02 + AFTER_N * 0.01) / STEADY_N
    assert windowed["position_error_rms_m"] == pytest.approx(rms, rel=1e-9)
    assert windowed["position_error_max_m"] == pytest.approx(0.010, rel=1e-9)
    assert windowed["penetration_mean_m"] == pytest.approx(depth, rel=1e-9)


def test_force_metrics_pre_post_and_recovery_windows(windowed):
    # pre [t_s, t_dist): +2 N for 5000 samples, -3 N for 5000; post
    # [t_dist + 0.5, end]: +0.3 N for 15000, -0.6 N for 20001; the 50 N
    # before t_s and the 8 N just after t_dist are in neither. |F - F_d|
    # falls below 1 N for good at 2.3 s.
    assert windowed["force_error_rms_N_pre"] == pytest.approx(
        math.sqrt((5000 * 2.0 ** 2 + 5000 * 3.0 ** 2) / PRE_N), rel=1e-9)
    assert windowed["force_error_max_N_pre"] == pytest.approx(3.0, rel=1e-9)
    assert windowed["force_error_rms_N_post"] == pytest.approx(
        math.sqrt((15000 * 0.3 ** 2 + 20001 * 0.6 ** 2) / POST_N), rel=1e-9)
    assert windowed["force_error_max_N_post"] == pytest.approx(0.6, rel=1e-9)
    assert windowed["force_recovery_s"] == pytest.approx(0.3, abs=1e-9)


def test_joint_motor_observer_and_convergence_windows(windowed):
    scale = np.array([1.0, 1.5, 1.8])
    # q - q_d and theta - theta_d from t_s: two constants on [1, 2), [2, 6].
    np.testing.assert_allclose(
        windowed["joint_error_rms_rad"],
        scale * math.sqrt((PRE_N * 5e-4 ** 2 + AFTER_N * 2e-4 ** 2)
                          / STEADY_N), rtol=1e-9)
    np.testing.assert_allclose(
        windowed["motor_error_rms_rad"],
        scale * math.sqrt((PRE_N * 1e-3 ** 2 + AFTER_N * 4e-4 ** 2)
                          / STEADY_N), rtol=1e-9)
    # After 0.1 s (not after t_s): the 2, 1, 0.5 mrad of [0.1, 1).
    np.testing.assert_allclose(windowed["observer_error_max_rad"],
                               [2e-3, 1e-3, 5e-4], rtol=1e-9)
    # |q - q_d| < 1e-3 on every joint from 0.7 s on (0.9 mrad at most).
    assert windowed["convergence_s"] == pytest.approx(0.7, abs=1e-9)


def test_flex_max_is_theta_minus_q_over_the_whole_run(windowed):
    # The spike of theta - q at t = 0.5 s (before t_s) is the maximum;
    # theta - q_d over [t_s, end] would give 10.5, 20.75, 15.9 mrad.
    np.testing.assert_allclose(windowed["flex_max_rad"], [0.05, 0.04, 0.03],
                               rtol=1e-9)


def test_torque_metrics_windows(windowed):
    # Chattering index over [t_dist + 0.5, end]: a ramp's total variation
    # per second is its slope (the 2 kHz sine on joint 1, sampled at 1 kHz,
    # adds none). The 100 Hz square wave of [t_dist, t_dist + 0.5) and the
    # 100 Hz ringing of [t_s, t_dist) must not count.
    chatter = windowed["chattering_index"]
    assert chatter[0] == pytest.approx(0.4, rel=1e-6)
    assert chatter[1] == pytest.approx(0.8, rel=1e-6)
    assert chatter[2] == pytest.approx(0.0, abs=1e-9)
    # Same window for the part above 500 Hz: the 2 kHz sine's RMS on joint
    # 1, nothing from a ramp or a constant (the square wave's harmonics
    # are outside the window).
    hf = windowed["tau_hf_rms_Nm"]
    assert hf[0] == pytest.approx(0.1 / math.sqrt(2), rel=0.02)
    assert hf[1] < 1e-3
    assert hf[2] < 1e-6
    # Peak over [t_s, end]: the square wave's 5, 6, 7 N m, not the 100 N m
    # before t_s (nor the post window's 1.5, 2.8, 1 N m).
    np.testing.assert_allclose(windowed["tau_peak_Nm"], [5.0, 6.0, 7.0],
                               rtol=1e-9)
    # Not in design.md 11: compute_metrics' docstring puts
    # sliding_max_steady in the chattering index's window, which leaves out
    # the 4 rad/s of [t_dist, t_dist + 0.5) and the 9 rad/s before.
    np.testing.assert_allclose(windowed["sliding_max_steady"],
                               [0.1, 0.2, 0.3], rtol=1e-9)
    assert windowed["simulated_s"] == pytest.approx(6.0)


@pytest.mark.parametrize("disturbance_time", [None, 7.0])
def test_torque_windows_without_a_disturbance_start_at_t_s(disturbance_time):
    # design.md 11: with no disturbance the chattering window is [t_s,
    # end]. A 50 N m, 100 Hz square wave before t_s, then ramps from 0 at
    # t_s: total variation per second = slope, peak = slope * 5 s.
    t = synthetic().time
    i = np.arange(t.size)
    square = np.where((i // 50) % 2 == 0, 50.0, -50.0)
    after = np.clip(t - T_S, 0.0, None)
    tau = np.column_stack([np.where(i < 10000, square, 0.4 * after),
                           np.where(i < 10000, square, -0.8 * after),
                           np.where(i < 10000, square, 1.0)])
    metrics = compute_metrics(synthetic(tau=tau), T_S, disturbance_time)
    assert metrics["chattering_index"][0] == pytest.approx(0.4, rel=1e-6)
    assert metrics["chattering_index"][1] == pytest.approx(0.8, rel=1e-6)
    assert metrics["chattering_index"][2] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(metrics["tau_peak_Nm"], [2.0, 4.0, 1.0],
                               rtol=1e-9)


def test_a_run_cut_short_on_a_nan_keeps_its_other_metrics():
    # A diverged run keeps the row on which the engine stopped, where a
    # block's output may already be NaN (design.md 11 windows, run to 3 s):
    # tau on joint 1 and F at the last sample. The 2 kHz, 0.1 N m sine of
    # joints 2 and 3 still has its RMS 0.1 / sqrt(2); joint 1's torque
    # metrics are undefined. The force error is 5 N from the payload on and
    # unknown at the end: it is never back within 1 N for good.
    t = synthetic(horizon=3.0).time
    tau = np.column_stack([np.zeros_like(t)]
                          + [0.1 * np.sin(2 * np.pi * 2000 * t)] * 2)
    tau[-1, 0] = np.nan
    F = np.where(t < T_DIST, 200.0, 205.0)
    F[-1] = np.nan
    metrics = compute_metrics(synthetic(horizon=3.0, tau=tau, F=F), T_S,
                              T_DIST)
    hf = metrics["tau_hf_rms_Nm"]
    assert hf[0] is None
    assert hf[1:] == pytest.approx([0.1 / math.sqrt(2)] * 2, rel=0.02)
    assert metrics["chattering_index"][0] is None
    assert metrics["force_recovery_s"] is None


def test_chattering_index_needs_1_khz_samples():
    # design.md 11 samples tau at 1 kHz. A log at 500 Hz cannot: a 250 Hz
    # sine, 1000 N m/s at 1 kHz (samples 0, 1, 0, -1), would read 0 there.
    # Nor can a window shorter than one 1 kHz period (0.2 ms after
    # t_dist + 0.5 s): no two samples, no variation to count.
    def sine(t):
        return np.column_stack([np.sin(2 * np.pi * 250 * t)] * 3)

    fine = synthetic(rate=1000.0).time
    assert compute_metrics(synthetic(rate=1000.0, tau=sine(fine)), T_S,
                           T_DIST)["chattering_index"] == pytest.approx(
        [1000.0] * 3, rel=1e-9)
    coarse = synthetic(rate=500.0).time
    assert compute_metrics(synthetic(rate=500.0, tau=sine(coarse)), T_S,
                           T_DIST)["chattering_index"] == [None] * 3
    short = synthetic(horizon=T_DIST + 0.5002).time
    assert compute_metrics(synthetic(horizon=T_DIST + 0.5002,
                                     tau=sine(short)), T_S,
                           T_DIST)["chattering_index"] == [None] * 3


@pytest.mark.parametrize("horizon", [0.05, 0.1, 0.5, 1.0, 1.5, 2.0, 2.2,
                                     2.5, 3.0])
def test_empty_metrics_are_those_empty_metric_reasons_names(horizon):
    # What compute_metrics leaves empty on a run that ends at `horizon` and
    # what empty_metric_reasons (the notes of `flexforce run` and of the
    # report) says will be empty are the same keys. A window that starts
    # where the run ends holds one sample and no time: it is empty (a
    # horizon of exactly t_s or t_dist + 0.5 s). (Windows of a few
    # milliseconds, too short for the torque metrics, are not judged here.)
    t = synthetic(horizon=horizon).time
    tau = np.column_stack([np.sin(2 * np.pi * 50 * t)] * 3)
    metrics = compute_metrics(synthetic(horizon=horizon, tau=tau), T_S,
                              T_DIST)
    judged = set(STEADY_METRICS + POST_METRICS + CHATTER_METRICS
                 + ("observer_error_max_rad",))
    empty = {key for key in judged if metrics[key] is None
             or metrics[key] == [None, None, None]}
    assert empty == set(empty_metric_reasons(horizon, T_S, T_DIST))


def test_high_frequency_torque_splits_at_500_hz():
    # design.md 11: the part of tau above 500 Hz. 1 N m at 250 Hz (below)
    # and 1 N m at 1 kHz (above), one per joint, and both on joint 3. The
    # high-pass is not a brick wall: it passes 0.4% of 250 Hz and 99.6%
    # of 1 kHz, inside the bounds below; a cut-off at 250 Hz or 1 kHz
    # would pass half of one of them.
    t = synthetic().time
    low = np.sin(2 * np.pi * 250 * t)
    high = np.sin(2 * np.pi * 1000 * t + 0.3)
    metrics = compute_metrics(
        synthetic(tau=np.column_stack([low, high, low + high])), T_S, T_DIST)
    hf = metrics["tau_hf_rms_Nm"]
    assert hf[0] < 0.01
    assert hf[1] == pytest.approx(1 / math.sqrt(2), rel=0.01)
    assert hf[2] == pytest.approx(1 / math.sqrt(2), rel=0.01)


@pytest.mark.parametrize("rate", [1000.0, 2000.0, 10000.0, 20000.0])
def test_chattering_index_does_not_depend_on_the_log_rate(rate):
    # Sampled at 1 kHz, a sine of amplitude A at f = 50 or 250 Hz has its
    # peaks among the samples: total variation 4 A f per second, whatever
    # the rate of the log that the 1 kHz samples come from.
    t = synthetic(rate=rate).time
    tau = np.column_stack([2.0 * np.sin(2 * np.pi * 50 * t),
                           np.sin(2 * np.pi * 250 * t), np.ones_like(t)])
    metrics = compute_metrics(synthetic(rate=rate, tau=tau), T_S, T_DIST)
    np.testing.assert_allclose(metrics["chattering_index"],
                               [400.0, 1000.0, 0.0], rtol=1e-9, atol=1e-9)


def test_recovery_undefined_when_the_force_never_comes_back():
    # 5 N off from the payload to the end: never within 1 N for good.
    t = synthetic().time
    F = np.where(t < T_DIST, 200.0, 205.0)
    assert compute_metrics(synthetic(F=F), T_S,
                           T_DIST)["force_recovery_s"] is None


def test_a_tilted_wall_of_its_own_rest_point():
    # Wall normal n = (1, 1, 0) / sqrt(2), passed unnormalised, through
    # p_e = (0.5, 0.1, 0); in-plane unit vectors u = (1, -1, 0) / sqrt(2)
    # and z. The contact point sits 20 mm along n, 3 mm along u and 4 mm
    # along z off p_d = p_e + 10 mm n + r (cos t u + sin t z): in-plane
    # error 5 mm, penetration 30 mm.
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    u = np.array([1.0, -1.0, 0.0]) / math.sqrt(2)
    z = np.array([0.0, 0.0, 1.0])
    wall_point = np.array([0.5, 0.1, 0.0])
    t = synthetic().time
    p_d = (wall_point + 0.01 * n + 0.1 * np.cos(t)[:, None] * u
           + 0.1 * np.sin(t)[:, None] * z)
    p = p_d + 0.02 * n + 0.003 * u + 0.004 * z
    metrics = compute_metrics(synthetic(p=p, p_d=p_d), T_S, T_DIST,
                              wall_normal=3.0 * n, wall_point=wall_point)
    assert metrics["position_error_rms_m"] == pytest.approx(0.005, rel=1e-9)
    assert metrics["position_error_max_m"] == pytest.approx(0.005, rel=1e-9)
    assert metrics["penetration_mean_m"] == pytest.approx(0.03, rel=1e-9)


def test_without_a_disturbance_the_chattering_window_is_all_of_t_s_to_end():
    # design.md 11: [t_s, end] when there is no disturbance. All of the
    # torque's variation is a 10 N m rise over [t_s, t_s + 0.2 s]: 10 N m
    # over the window's 5 s, 2 N m/s. A window that started later would
    # miss the rise.
    t = synthetic().time
    rise = 10.0 * np.clip((t - T_S) / 0.2, 0.0, 1.0)
    tau = np.column_stack([rise, np.zeros_like(t), np.zeros_like(t)])
    metrics = compute_metrics(synthetic(tau=tau), T_S, None)
    assert metrics["chattering_index"][0] == pytest.approx(2.0, rel=1e-9)


def test_high_frequency_torque_of_ringing_cut_at_its_peak():
    # The window [t_dist + 0.5, end] starts and ends on a peak of a 10 N m
    # cosine at 100 Hz (joint ringing, below 500 Hz): its curvature, not
    # its value, is largest there, which a filter run on the window alone
    # sees as an edge. Joint 1 adds 0.01 N m at 2 kHz (switching), whose
    # RMS 0.01 / sqrt(2) is the answer; joint 3, the ringing alone, has
    # none above 500 Hz (the high-pass leaks 3e-6 of 100 Hz: 2e-5 N m).
    t = synthetic().time
    ringing = 10.0 * np.cos(2 * np.pi * 100 * t)
    switching = 0.01 * np.sin(2 * np.pi * 2000 * t)
    tau = np.column_stack([ringing + switching, switching, ringing])
    hf = compute_metrics(synthetic(tau=tau), T_S, T_DIST)["tau_hf_rms_Nm"]
    assert hf[0] == pytest.approx(0.01 / math.sqrt(2), rel=0.01)
    assert hf[1] == pytest.approx(0.01 / math.sqrt(2), rel=0.01)
    assert hf[2] < 1e-4


def test_high_frequency_torque_of_a_10_ms_window():
    # A run that ends 10 ms into the post window (short test runs and
    # sweeps do) still has tau_hf_rms_Nm: its edges shrink to a quarter
    # of the window, which leaves 5 ms, 10 periods of a 2 kHz sine.
    t = synthetic(horizon=T_DIST + 0.51).time
    tau = np.column_stack([0.1 * np.sin(2 * np.pi * 2000 * t)] * 3)
    metrics = compute_metrics(synthetic(horizon=T_DIST + 0.51, tau=tau), T_S,
                              T_DIST)
    assert metrics["tau_hf_rms_Nm"] == pytest.approx([0.1 / math.sqrt(2)] * 3,
                                                      rel=0.02)
