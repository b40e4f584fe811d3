"""Baseline controllers: their laws, their closed loops, and the paper's task.

The laws are checked against the formulas written out here; the closed
loops against python-control's linearisation and the analytic reaching
phase of sliding mode; and each baseline in the paper's diagram against
loose tracking bounds over a short python-control run.
"""

import control as ct
import numpy as np
import pytest

from flexforce.analysis.compare import controller_setup
from flexforce.analysis.simulate import simulate
from flexforce.blocks.baselines import (MotorPDParams, SlidingModeParams,
                                        motor_pd, rigid_idm, rigid_observer,
                                        sliding_mode)
from flexforce.blocks.fuzzy import SwitchingParams, switching
from flexforce.blocks.params import signals
from flexforce.diagrams.hybrid import check_wiring, hybrid_force_position
from flexforce.diagrams.scenario import ModelSettings, default_scenario

B = np.array([0.78403, 2.32481, 0.57687])
K = np.array([7.61e5, 7.16e5, 2.16e5])


def controller_inputs(rng):
    """Random theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, sgn."""
    values = {name: rng.normal(size=3) * scale for name, scale in (
        ("theta", 1.0), ("dtheta", 0.5), ("theta_d", 1.0),
        ("dtheta_d", 0.5), ("ddtheta_d", 2.0), ("q_hat", 1.0))}
    values["sgn"] = rng.uniform(-1, 1, size=3)
    return values, np.concatenate(list(values.values()))


def test_sliding_mode_law(rng):
    beta, gain = np.array([40.0, 60.0, 80.0]), np.array([5.0, 10.0, 20.0])
    block = sliding_mode(beta=beta, gain=gain)
    for _ in range(5):
        v, u = controller_inputs(rng)
        e, de = v["theta"] - v["theta_d"], v["dtheta"] - v["dtheta_d"]
        y = block.output(0.0, [], u)
        assert np.allclose(y[3:], beta * e + de, rtol=1e-13)
        expected = (B * (v["ddtheta_d"] - beta * de) + K * (v["theta"]
                    - v["q_hat"]) - gain * v["sgn"])
        assert np.allclose(y[:3], expected, rtol=1e-12, atol=1e-9)


def test_pd_law(rng):
    w, zeta = np.array([100.0, 150.0, 200.0]), np.array([0.3, 0.5, 1.0])
    block = motor_pd(bandwidth=w, damping_ratio=zeta)
    kp = B * w ** 2
    kd = 2 * zeta * np.sqrt((kp + K) * B)
    # The gains that MotorPDParams reports are the ones the law uses.
    np.testing.assert_allclose(block.block_params.stiffness_gain, kp,
                               rtol=1e-14)
    np.testing.assert_allclose(block.block_params.damping_gain, kd,
                               rtol=1e-14)
    for _ in range(5):
        v, u = controller_inputs(rng)
        q_d = rng.normal(size=3)
        e, de = v["theta"] - v["theta_d"], v["dtheta"] - v["dtheta_d"]
        y = block.output(0.0, [], np.concatenate([u, q_d]))
        expected = (B * v["ddtheta_d"] + K * (v["theta_d"] - q_d)
                    - kp * e - kd * de)
        assert np.allclose(y[:3], expected, rtol=1e-12, atol=1e-9)
        assert np.allclose(y[3:], de + w * e, rtol=1e-13)
        # Neither q_hat nor sgn is used.
        u[-6:] = 0.0
        assert np.allclose(block.output(0.0, [], np.concatenate([u, q_d]))
                           [:3], expected)


def motor_on_fixed_link(motor_inertia, joint_stiffness):
    """b theta'' = tau - K theta: each motor on a spring to a fixed link."""
    def update(t, x, u, params):
        return np.concatenate([x[3:], (u - joint_stiffness * x[:3])
                               / motor_inertia])
    return ct.nlsys(update, lambda t, x, u, params: x,
                    inputs=signals("tau"),
                    outputs=signals("theta") + signals("dtheta"),
                    states=6, name="motor")


def test_pd_closed_loop_poles_are_the_designed_ones():
    # Motors on springs to links held at q = q_d = 0: the motor error's
    # poles are those of s^2 + 2 zeta w_m s + w_m^2, w_m^2 = (B w^2 + K) / B.
    w, zeta = np.array([80.0, 150.0, 300.0]), np.array([0.5, 1.0, 0.8])
    pd = motor_pd(bandwidth=w, damping_ratio=zeta)
    loop = ct.interconnect(
        [pd, motor_on_fixed_link(B, K)],
        inplist=signals("theta_d") + signals("dtheta_d")
        + signals("ddtheta_d") + signals("q_hat") + signals("sgn")
        + signals("q_d"),
        outlist=signals("theta"), ignore_outputs=signals("S"))
    linear = ct.linearize(loop, np.zeros(6), np.zeros(18))
    poles = np.sort_complex(np.linalg.eigvals(linear.A))
    natural = np.sqrt((B * w ** 2 + K) / B)
    expected = np.sort_complex(np.concatenate(
        [np.roots([1.0, 2 * z * wm, wm ** 2])
         for wm, z in zip(natural, zeta)]))
    assert np.allclose(poles, expected, rtol=1e-6)


def test_default_pd_is_the_documented_one():
    # The guide's pd: w = 150 rad/s, zeta = 0.5. On motors held by springs
    # to fixed links, python-control's damp() of the loop gives zeta = 0.5
    # at sqrt(w^2 + K / B) (575 to 1000 rad/s), and a step of theta_d
    # overshoots by exp(-pi zeta / sqrt(1 - zeta^2)) = 16.3 % to a final
    # value of 1 (the spring feed-forward K (theta_d - q_d) balances the
    # spring at any theta_d).
    loop = ct.interconnect(
        [motor_pd(), motor_on_fixed_link(B, K)],
        inplist=signals("theta_d") + signals("dtheta_d")
        + signals("ddtheta_d") + signals("q_hat") + signals("sgn")
        + signals("q_d"),
        outlist=signals("theta"), ignore_outputs=signals("S"))
    linear = ct.linearize(loop, np.zeros(6), np.zeros(18))
    natural, damping, _ = ct.damp(linear, doprint=False)
    np.testing.assert_allclose(damping, 0.5, rtol=1e-9)
    np.testing.assert_allclose(np.unique(natural.round(6)),
                               np.sort(np.sqrt(150.0 ** 2 + K / B)),
                               rtol=1e-9)
    overshoot = 100 * np.exp(-np.pi * 0.5 / np.sqrt(1 - 0.5 ** 2))
    for joint in range(3):
        channel = linear[joint, joint]          # theta_d[j] -> theta[j]
        np.testing.assert_allclose(ct.dcgain(channel), 1.0, rtol=1e-12)
        assert ct.step_info(channel)["Overshoot"] == pytest.approx(
            overshoot, abs=0.1)


def test_default_sliding_mode_gains_are_the_documented_ones():
    # The guide's smc: k = 10 N m and the super-twisting surface's beta =
    # 60 1/s (design.md section 12).
    params = SlidingModeParams()
    np.testing.assert_array_equal(params.gain, 10.0)
    np.testing.assert_array_equal(params.beta, 60.0)


def sliding_mode_on_fixed_link(beta, gain, phi):
    """SMC with the boundary-layer sign on motors held by springs to fixed
    links; the reference and the links at rest at 0 (q_hat = 0). States:
    the switching block's S' filter, then theta and dtheta."""
    names = (signals("theta_d") + signals("dtheta_d") + signals("ddtheta_d")
             + signals("q_hat"))
    at_rest = ct.nlsys(None, lambda t, x, u, params: np.zeros(12),
                       inputs=0, outputs=names, name="at_rest")
    return ct.interconnect(
        [at_rest, sliding_mode(beta=beta, gain=gain),
         switching(stc_sign="sat", stc_phi=phi), motor_on_fixed_link(B, K)],
        inplist=[], outlist=signals("S"), ignore_outputs=signals("dS"))


def test_sliding_mode_in_the_layer_has_the_textbook_poles():
    # Inside the layer sgn = S / phi and the loop is linear: b S' = -k S /
    # phi pulls S in at k / (b phi), and on the surface e' = -beta e. The
    # switching block's S' filter (1000 rad/s, design.md section 10) adds
    # its own pole and feeds nothing back in this mode.
    beta, gain, phi = np.array([40.0, 60.0, 80.0]), np.array([10.0, 20.0,
                                                              5.0]), 1e-3
    loop = sliding_mode_on_fixed_link(beta, gain, phi)
    poles = ct.poles(ct.linearize(loop, np.zeros(loop.nstates), []))
    expected = np.concatenate([-beta, -gain / (B * phi), [-1000.0] * 3])
    np.testing.assert_allclose(np.sort(poles.real), np.sort(expected),
                               rtol=1e-9)
    np.testing.assert_allclose(poles.imag, 0.0, atol=1e-9)


def test_sliding_mode_reaches_the_layer_at_the_rate_k_over_b():
    # With the model exact, b S' = -k sgn(S): S falls linearly at k / b
    # until the boundary layer (the sign block in "sat" mode).
    beta, gain, phi = 60.0, np.array([10.0, 20.0, 5.0]), 1e-3
    loop = sliding_mode_on_fixed_link(beta, gain, phi)
    theta0 = np.array([1e-3, -2e-3, 1.5e-3])
    S0 = beta * theta0
    reach = B * (np.abs(S0) - phi) / gain
    time = np.linspace(0.0, 0.9 * reach.min(), 30)
    x0 = np.concatenate([S0, theta0, np.zeros(3)])
    response = ct.input_output_response(
        loop, time, 0.0, x0, solve_ivp_method="RK45",
        solve_ivp_kwargs=dict(rtol=1e-9, atol=1e-12, max_step=1e-4))
    expected = S0[:, None] - np.sign(S0)[:, None] * (gain / B)[:, None] * time
    assert np.allclose(response.outputs, expected, rtol=1e-6, atol=1e-8)
    # After the reaching phase S stays in the layer.
    late = ct.input_output_response(
        loop, np.linspace(0, 2 * reach.max(), 20), 0.0, x0,
        solve_ivp_method="RK45",
        solve_ivp_kwargs=dict(rtol=1e-9, atol=1e-12, max_step=1e-4))
    assert np.all(np.abs(late.outputs[:, -1]) <= phi)


def test_rigid_blocks_pass_the_motor_signals_through(rng):
    u = rng.normal(size=9)
    assert np.array_equal(rigid_idm().output(0.0, [], u), u)
    assert np.array_equal(rigid_observer().output(0.0, [], u[:6]), u[:6])
    scenario, replace = controller_setup("rigid", default_scenario())
    diagram = hybrid_force_position(scenario, replace=replace)
    check_wiring(diagram.syslist)
    names = [s.name for s in diagram.syslist]
    assert diagram.syslist[names.index("observer")].nstates == 0


def test_parameters_are_validated():
    with pytest.raises(ValueError, match=r"smc_gain: must be > 0, got -1"):
        SlidingModeParams(gain=-1.0)
    with pytest.raises(ValueError, match=r"pd_bandwidth: must be a number"):
        MotorPDParams(bandwidth=[1.0, 2.0])
    with pytest.raises(ValueError, match=r"pd_damping_ratio: must be > 0"):
        motor_pd(damping_ratio=0.0)


def test_baselines_take_the_controllers_model():
    scenario = default_scenario()
    scenario = scenario.replace(model=ModelSettings(inertia_error=0.1,
                                                    stiffness_error=-0.05))
    for name in ("smc", "pd"):
        _, replace = controller_setup(name, scenario)
        params = replace["controller"].block_params
        assert np.allclose(params.motor_inertia, 1.1 * B)
        assert np.allclose(params.joint_stiffness, 0.95 * K)


# The plain sign makes python-control's adaptive solver crawl (S crosses
# zero on every step), so the full-diagram runs here use the switching
# block's boundary layer for SMC; the plain-sign variants run in
# flexforce compare with the compiled engine.
@pytest.mark.parametrize("name, sign", [("smc", "sat"), ("pd", None),
                                        ("rigid", None)])
def test_baseline_tracks_the_task(name, sign):
    scenario, replace = controller_setup(name, default_scenario())
    if sign is not None:
        scenario = scenario.replace(sign=SwitchingParams(stc_sign=sign))
    diagram = hybrid_force_position(scenario, replace=replace)
    result = simulate(diagram, scenario, horizon=0.03,
                      engine="python-control")
    sig = result.signals
    assert result.ok
    # Loose: the links stay within 5 mrad (about 3 mm at the wrist) of q_d
    # through the start, where the force builds up (no run this short
    # reaches F_d); the paper's controller stays within 0.2 mrad.
    assert np.max(np.abs(sig["q"] - sig["q_d"])) < 5e-3
    assert sig["F"][-1] > 20.0
    assert np.all(np.isfinite(sig["tau"]))
