"""Tests of the super-twisting controller (design.md section 9)."""

import math

import control as ct
import numpy as np
import pytest

from flexforce.blocks.plant import (JOINT_STIFFNESS, MOTOR_INERTIA,
                                    PlantParams, plant_update)
from flexforce.blocks.super_twisting import (SuperTwistingParams,
                                             check_gains, super_twisting,
                                             twisting_rate, twisting_term)

# The disturbed sliding variable b S' = u + d(t), d = D sin(omega t):
# |d'| / b <= D omega / b = L.
INERTIA, AMPLITUDE, FREQUENCY = 2.0, 4.0, 10.0
BOUND = AMPLITUDE * FREQUENCY / INERTIA                  # L = 20 rad/s^3
GOOD = dict(lam=50.0, alpha=60.0)   # k1 = 25 >= 20 = sqrt(4 L (k2+L)/(k2-L))
BAD = dict(lam=50.0, alpha=20.0)    # k2 = 10 < L
# Windows after reaching; each holds a peak of |d'| (omega t = pi, 2 pi).
EARLY, LATE = (0.25, 0.5), (0.55, 0.8)


def sliding_response(lam, alpha, step, duration=0.8, sliding0=0.5):
    """Explicit Euler on b S' = twisting term + d, plain sign.

    Returns the times, S and S' (S' at the start of each step).
    """
    n = int(round(duration / step))
    times = np.arange(n + 1) * step
    sliding = np.empty(n + 1)
    rate = np.empty(n + 1)
    s, w = sliding0, 0.0
    for i in range(n):
        sgn = float(np.sign(s))
        rate[i] = (twisting_term(lam, s, sgn, w)
                   + AMPLITUDE * math.sin(FREQUENCY * times[i])) / INERTIA
        sliding[i] = s
        s += step * rate[i]
        w += step * twisting_rate(alpha, sgn)
    sliding[n], rate[n] = s, rate[n - 1]
    return times, sliding, rate


def peak(times, values, window):
    inside = (times >= window[0]) & (times <= window[1])
    return np.abs(values[inside]).max()


def test_levant_gains_reach_second_order_sliding():
    report = check_gains(GOOD["lam"], GOOD["alpha"], INERTIA, BOUND)
    assert report.levant.all()
    fine, coarse = 1e-5, 2e-5
    times, sliding, rate = sliding_response(**GOOD, step=fine)
    outside = np.nonzero(np.abs(sliding) >= 1e-6)[0]
    assert times[outside[-1]] < EARLY[0], "S does not settle near 0"
    times_c, sliding_c, rate_c = sliding_response(**GOOD, step=coarse)
    # S = S' = 0 in continuous time: what remains is the sampling's
    # O(h^2) in S and O(h) in S' (Levant's accuracy of 2-sliding), so
    # halving the step quarters S and halves S'.
    for window in (EARLY, LATE):
        s_ratio = peak(times_c, sliding_c, window) / peak(times, sliding,
                                                          window)
        rate_ratio = peak(times_c, rate_c, window) / peak(times, rate, window)
        assert 3.0 < s_ratio < 5.0
        assert 1.5 < rate_ratio < 2.5
    assert peak(times, rate, LATE) < 1e-2


def test_gains_below_the_perturbation_rate_keep_oscillating():
    report = check_gains(BAD["lam"], BAD["alpha"], INERTIA, BOUND)
    assert not report.levant.any()
    amplitudes = []
    for step in (1e-5, 2e-5):
        times, sliding, rate = sliding_response(**BAD, step=step)
        amplitudes.append(peak(times, sliding, LATE))
        # No decay from one peak of |d'| to the next.
        assert peak(times, sliding, LATE) > 0.5 * peak(times, sliding, EARLY)
        assert peak(times, rate, LATE) > 2e-2
    # The residual is the perturbation's, not the sampling's.
    assert amplitudes[0] > 1e-4
    assert amplitudes[0] == pytest.approx(amplitudes[1], rel=0.2)


def random_case(rng):
    params = dict(beta=rng.uniform(10, 100, 3), lam=rng.uniform(5, 80, 3),
                  alpha=rng.uniform(100, 1000, 3),
                  motor_inertia=rng.uniform(0.3, 3.0, 3),
                  joint_stiffness=rng.uniform(1e5, 1e6, 3))
    signals = {name: rng.normal(scale=0.5, size=3) for name in
               ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d",
                "q_hat")}
    signals["sgn"] = rng.uniform(-1, 1, 3)
    return params, signals, rng.normal(scale=5.0, size=3)


def expected_torque(params, signals, w):
    error = signals["theta"] - signals["theta_d"]
    error_rate = signals["dtheta"] - signals["dtheta_d"]
    sliding = params["beta"] * error + error_rate
    torque = (params["motor_inertia"]
              * (-params["beta"] * error_rate + signals["ddtheta_d"])
              + params["joint_stiffness"] * (signals["theta"]
                                             - signals["q_hat"])
              - params["lam"] * np.sqrt(np.abs(sliding)) * signals["sgn"]
              - w)
    return torque, sliding


def input_vector(controller, signals):
    u = np.empty(controller.ninputs)
    for name, values in signals.items():
        for i in range(3):
            u[controller.input_labels.index(f"{name}[{i}]")] = values[i]
    return u


def test_block_output_and_dynamics_match_the_law():
    rng = np.random.default_rng(3)
    for _ in range(5):
        params, signals, w = random_case(rng)
        controller = super_twisting(**params)
        u = input_vector(controller, signals)
        torque, sliding = expected_torque(params, signals, w)
        y = controller.output(0.0, w, u)
        np.testing.assert_allclose(y[0:3], torque, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(y[3:6], sliding, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(controller.dynamics(0.0, w, u),
                                   params["alpha"] * signals["sgn"],
                                   rtol=1e-13)


def test_params_change_per_simulation_without_rebuilding():
    rng = np.random.default_rng(4)
    params, signals, w = random_case(rng)
    controller = super_twisting()
    u = input_vector(controller, signals)
    flat = {"stc_beta": params["beta"], "stc_lambda": params["lam"],
            "stc_alpha": params["alpha"],
            "stc_motor_inertia": params["motor_inertia"],
            "stc_joint_stiffness": params["joint_stiffness"]}
    torque, _ = expected_torque(params, signals, w)
    np.testing.assert_allclose(controller.output(0.0, w, u, params=flat)[0:3],
                               torque, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(controller.dynamics(0.0, w, u, params=flat),
                               params["alpha"] * signals["sgn"], rtol=1e-13)


def test_integral_state_ramps_at_alpha_sgn():
    controller = super_twisting(alpha=(600.0, 900.0, 300.0))
    sgn = np.array([1.0, -1.0, 0.25])
    times = np.linspace(0.0, 0.1, 11)
    inputs = np.zeros((controller.ninputs, times.size))
    for i in range(3):
        inputs[controller.input_labels.index(f"sgn[{i}]")] = sgn[i]
    w0 = np.array([1.0, -2.0, 0.5])
    response = ct.input_output_response(controller, times, inputs, X0=w0)
    expected = w0[:, None] + (np.array([600.0, 900.0, 300.0]) * sgn)[:, None] \
        * times
    np.testing.assert_allclose(response.states, expected, rtol=1e-9,
                               atol=1e-9)
    # All other inputs are 0, so S = 0 and tau = -w.
    np.testing.assert_allclose(response.outputs[0:3], -expected, rtol=1e-9,
                               atol=1e-9)


@pytest.mark.parametrize("observer_error", [0.0, 1e-4])
def test_closed_loop_sliding_dynamics_with_the_plant(observer_error):
    # Through the plant's own motor equation: b S' = twisting term +
    # K (q - q_hat) when the controller's B and K are the plant's.
    rng = np.random.default_rng(5)
    plant = PlantParams(payload_mass=0.0)
    controller = super_twisting()
    q, dq = rng.normal(scale=0.3, size=3), rng.normal(scale=0.3, size=3)
    theta, dtheta = q + rng.normal(scale=1e-3, size=3), rng.normal(size=3)
    signals = dict(theta=theta, dtheta=dtheta,
                   theta_d=theta + rng.normal(scale=1e-3, size=3),
                   dtheta_d=dtheta + rng.normal(scale=1e-2, size=3),
                   ddtheta_d=rng.normal(size=3),
                   q_hat=q + observer_error, sgn=np.array([1.0, -1.0, 0.3]))
    w = rng.normal(size=3)
    y = controller.output(0.0, w, input_vector(controller, signals))
    dx = plant_update(0.0, np.concatenate([q, dq, theta, dtheta]),
                      np.concatenate([y[0:3], np.zeros(3)]), plant.pack())
    beta = 60.0
    sliding_rate = (beta * (dtheta - signals["dtheta_d"]) + dx[9:12]
                    - signals["ddtheta_d"])
    twisting = -40.0 * np.sqrt(np.abs(y[3:6])) * signals["sgn"] - w
    np.testing.assert_allclose(
        np.asarray(MOTOR_INERTIA) * sliding_rate,
        twisting + np.asarray(JOINT_STIFFNESS) * (q - signals["q_hat"]),
        rtol=1e-9, atol=1e-6)


@pytest.mark.parametrize("overrides, key", [
    (dict(beta=-1.0), "stc_beta"),
    (dict(lam=(40.0, 40.0)), "stc_lambda"),
    (dict(lam=0.0), "stc_lambda"),
    (dict(alpha=(600.0, float("nan"), 600.0)), "stc_alpha"),
    (dict(alpha=-3.0), "stc_alpha"),
    (dict(motor_inertia=0.0), "stc_motor_inertia"),
    (dict(joint_stiffness=(1.0, 2.0, 3.0, 4.0)), "stc_joint_stiffness"),
    (dict(joint_stiffness="stiff"), "stc_joint_stiffness"),
])
def test_bad_parameters_are_rejected(overrides, key):
    with pytest.raises(ValueError, match=key):
        SuperTwistingParams(**overrides)
    with pytest.raises(ValueError, match=key):
        super_twisting(**overrides)


def test_bad_parameters_are_rejected_at_simulation_time():
    controller = super_twisting()
    with pytest.raises(ValueError, match="stc_lambda"):
        controller.output(0.0, np.zeros(3), np.zeros(21),
                          params={"stc_lambda": -1.0})


def test_check_gains_on_hand_worked_cases():
    def levant(k1, k2, L):
        return k2 > L and k1 ** 2 >= 4 * L * (k2 + L) / (k2 - L)

    def moreno_osorio(k1, k2, L):
        return k2 > 3 * L + 2 * L ** 2 / k1 ** 2

    # (lam, alpha, b, L) -> k1 = lam / b, k2 = alpha / b.
    cases = [
        (3.0, 3.0, 1.0, 1.0),    # 9 >= 8: Levant only; 3 <= 3 + 2/9
        (1.0, 10.0, 1.0, 1.0),   # 1 < 44/9: Moreno-Osorio only; 10 > 5
        (8.0, 12.0, 2.0, 2.0),   # k1^2 = 16 = 4*2*8/4 exactly: Levant
        (7.8, 12.0, 2.0, 2.0),   # k1^2 = 15.21 < 16
        (50.0, 4.0, 2.0, 2.0),   # k2 = L: neither
        (0.1, 0.1, 1.0, 0.0),    # no perturbation: both
        (40.0, 600.0, 1.0, 100.0),
        (2.0, 3.5, 1.0, 1.0),    # k2 = 3 + 2/4 exactly: Moreno-Osorio is strict
    ]
    truth = [(True, False), (False, True), (True, False), (False, False),
             (False, False), (True, True), (True, True), (False, False)]
    for (lam, alpha, b, L), (want_levant, want_moreno) in zip(cases, truth):
        k1, k2 = lam / b, alpha / b
        assert levant(k1, k2, L) == want_levant
        assert moreno_osorio(k1, k2, L) == want_moreno
        (check,) = check_gains(lam, alpha, b, L)
        assert check.levant == want_levant
        assert check.moreno_osorio == want_moreno
        assert check.k1 == pytest.approx(k1) and check.k2 == pytest.approx(k2)
        assert ("Levant satisfied" in str(check)) == want_levant
        assert ("Moreno-Osorio satisfied" in str(check)) == want_moreno


def worst_lyapunov_rate(k1, k2, L, directions=4001):
    """Largest ``|zeta1| V'`` of the Moreno-Osorio V on the unit circle.

    With ``zeta = (|x1|^(1/2) sgn(x1), x2)`` the perturbed algorithm reads
    ``zeta' = (A zeta + (0, |zeta1| rho)) / |zeta1|``, ``A = [[-k1/2, 1/2],
    [-k2, 0]]``, so for ``V = zeta^T P zeta``, ``P = [[2 k2 + k1^2/2,
    -k1/2], [-k1/2, 1]]``, ``|zeta1| V' = zeta^T (A^T P + P A) zeta + 2 rho
    |zeta1| (P zeta)_2``; the worst ``|rho| <= L`` takes the sign that
    makes the last term positive. The form is homogeneous of degree 2, so
    the unit circle covers every zeta.
    """
    P = np.array([[2 * k2 + k1 ** 2 / 2, -k1 / 2], [-k1 / 2, 1.0]])
    A = np.array([[-k1 / 2, 0.5], [-k2, 0.0]])
    angles = np.linspace(0.0, np.pi, directions)
    zeta = np.stack([np.cos(angles), np.sin(angles)])
    nominal = np.einsum("in,ij,jn->n", zeta, A.T @ P + P @ A, zeta)
    perturbation = 2 * L * np.abs(zeta[0]) * np.abs(P[1] @ zeta)
    return np.max(nominal + perturbation)


def test_moreno_osorio_verdict_makes_the_lyapunov_function_decrease():
    # Independent of the formula: wherever check_gains accepts the gains,
    # V must decrease along every perturbation |rho| <= L; gains just above
    # the reported threshold are the hardest case it accepts.
    rng = np.random.default_rng(6)
    for _ in range(50):
        k1, L = rng.uniform(0.2, 50.0), rng.uniform(0.1, 100.0)
        (probe,) = check_gains(k1, 1.0, 1.0, L)
        k2 = probe.moreno_osorio_k2_min * (1 + 1e-6)
        (check,) = check_gains(k1, k2, 1.0, L)
        assert check.moreno_osorio
        assert worst_lyapunov_rate(k1, k2, L) < 0
    # The reference itself can fail: with k2 below L the worst
    # perturbation makes V grow.
    assert worst_lyapunov_rate(10.0, 0.9, 1.0) > 0


def test_check_gains_is_vectorised_over_joints():
    lam = np.array([40.0, 40.0, 10.0])
    L = np.array([100.0, 100.0, 300.0])
    report = check_gains(lam, 600.0, MOTOR_INERTIA, L)
    assert len(report) == 3
    for i, check in enumerate(report):
        k1, k2 = lam[i] / MOTOR_INERTIA[i], 600.0 / MOTOR_INERTIA[i]
        assert check.joint == i
        assert check.levant == (
            k2 > L[i] and k1 ** 2 >= 4 * L[i] * (k2 + L[i]) / (k2 - L[i]))
        assert check.moreno_osorio == (k2 > 3 * L[i] + 2 * L[i] ** 2 / k1 ** 2)
        assert check.levant_k1_min == pytest.approx(
            math.sqrt(4 * L[i] * (k2 + L[i]) / (k2 - L[i])))
    np.testing.assert_array_equal(report.levant,
                                  [c.levant for c in report])
    assert str(report).count("\n") == 2


@pytest.mark.parametrize("args, name", [
    ((-40.0, 600.0, 1.0, 10.0), "lam"),
    ((40.0, 0.0, 1.0, 10.0), "alpha"),
    ((40.0, 600.0, float("nan"), 10.0), "b"),
    ((40.0, 600.0, 1.0, -1.0), "L"),
    ((40.0, 600.0, (1.0, 2.0), (1.0, 2.0, 3.0)), "broadcast"),
    # An empty report would pass report.levant.all() for no joint at all.
    (([], 600.0, 1.0, 10.0), "lam: must hold at least one value"),
])
def test_check_gains_rejects_bad_input(args, name):
    with pytest.raises(ValueError, match=name):
        check_gains(*args)
