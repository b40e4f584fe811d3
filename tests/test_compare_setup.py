"""What each controller name of ``flexforce compare`` builds.

:func:`~flexforce.analysis.compare.controller_setup` turns a name into a
scenario (the switching block's ``stc_sign``) and block replacements. The
expectations are written out here from the descriptions of
:data:`~flexforce.analysis.compare_names.CONTROLLERS`, not read from the
code under test, so that a name wired to the wrong sign or block fails.
The ``rigid`` controller's static behaviour (the links settle ``K^-1 (G(q)
+ J(q)^T f)`` short of q_d, the load held by the integral term, as
:mod:`flexforce.blocks.baselines` states) is checked with the blocks'
kernels at a static pose, against the robot's gravity and Jacobian.
"""

import numpy as np
import pytest

from flexforce.analysis.compare import controller_setup
from flexforce.analysis.compare_names import CONTROLLERS
from flexforce.analysis.simulate import initial_state
from flexforce.blocks.baselines import (MotorPDParams, RigidParams,
                                        SlidingModeParams, motor_pd_output,
                                        rigid_idm_output,
                                        rigid_observer_output,
                                        sliding_mode_output)
from flexforce.blocks.fuzzy import SwitchingParams
from flexforce.blocks.robot import gravity, wrist_jacobian
from flexforce.diagrams.hybrid import hybrid_force_position, paper_blocks
from flexforce.diagrams.scenario import default_scenario

# name -> (stc_sign of the returned scenario, or None for "left as given";
#          {replaced block: (output kernel, params class)}), from the
# descriptions in compare_names.CONTROLLERS:
EXPECTED = {
    # "super-twisting with the fuzzy sign (the paper's)"
    "fstsmc": ("fuzzy", {}),
    # "super-twisting with the plain sign"
    "stsmc": ("sign", {}),
    # "super-twisting with a boundary layer sat(S / stc_phi)"
    "stsmc-bl": ("sat", {}),
    # "first-order sliding mode u_eq - k sign(S), k = 10 N m"
    "smc": ("sign", {"controller": (sliding_mode_output,
                                    SlidingModeParams)}),
    # "motor-side PD with spring-torque feed-forward": it does not use sgn
    "pd": (None, {"controller": (motor_pd_output, MotorPDParams)}),
    # "super-twisting (fuzzy sign) with theta_d = q_d, q_hat = theta"
    "rigid": ("fuzzy", {"idm": (rigid_idm_output, RigidParams),
                        "observer": (rigid_observer_output, RigidParams)}),
}

MODES = ("fuzzy", "sign", "sat")


def with_sign(scenario, mode):
    return scenario.replace(sign=SwitchingParams(stc_sign=mode))


def test_every_controller_name_has_an_expectation():
    assert set(EXPECTED) == set(CONTROLLERS)


@pytest.mark.parametrize("start", MODES)
@pytest.mark.parametrize("name", list(EXPECTED))
def test_controller_setup_sets_the_sign_and_the_blocks(name, start):
    # Started from each sign, so that a name which leaves the scenario's
    # sign as it is fails for the starts that are not its own.
    given = with_sign(default_scenario(), start)
    scenario, replace = controller_setup(name, given)
    sign, blocks = EXPECTED[name]
    assert scenario.sign.stc_sign == (start if sign is None else sign)
    # Nothing else of the scenario changes.
    assert (scenario.replace(sign=given.sign).to_toml() == given.to_toml())
    assert set(replace) == set(blocks)
    for block_name, (kernel, params_type) in blocks.items():
        block = replace[block_name]
        assert block.output_kernel is kernel, block_name
        assert type(block.block_params) is params_type, block_name


@pytest.mark.parametrize("name", ["smc", "pd"])
def test_baselines_keep_their_documented_defaults(name):
    # The compare's baselines take the controller's B, K (and SMC its
    # beta) and their own defaults otherwise: k = 10 N m, w = 150 1/s,
    # zeta = 0.5.
    scenario = default_scenario()
    model = scenario.block_params()["controller"]
    params = controller_setup(name, scenario)[1]["controller"].block_params
    assert np.allclose(params.motor_inertia, model.motor_inertia)
    assert np.allclose(params.joint_stiffness, model.joint_stiffness)
    if name == "smc":
        assert np.allclose(params.gain, 10.0)
        assert np.allclose(params.beta, model.beta)
    else:
        assert np.allclose(params.bandwidth, 150.0)
        assert np.allclose(params.damping_ratio, 0.5)


def _evaluate(block, values, state=None, update=False):
    """A block's kernel at the signals `values` (base name -> array)."""
    u = []
    for label in block.input_labels:
        base, _, index = label.partition("[")
        value = np.atleast_1d(values[base])
        u.append(value[int(index[:-1])] if index else value[0])
    x = np.zeros(block.nstates) if state is None else np.asarray(state, float)
    kernel = block.update_kernel if update else block.output_kernel
    y = kernel(0.0, x, np.asarray(u, float), block.block_params.pack())
    if update:
        return y
    out = {}
    for label, value in zip(block.output_labels, y):
        out.setdefault(label.partition("[")[0], []).append(value)
    return {key: np.array(v) for key, v in out.items()}


def _start_pose(scenario):
    diagram = hybrid_force_position(scenario)
    x0 = initial_state(diagram, scenario)
    labels = diagram.state_labels
    return np.array([x0[labels.index(f"plant_q[{i}]")] for i in range(3)])


def test_rigid_rests_offset_by_the_load_over_the_stiffness():
    scenario, replace = controller_setup("rigid", default_scenario())
    blocks = {**paper_blocks(scenario), **replace}
    plant = scenario.block_params()["plant"]
    # A static pose (the task's start) pressing on the wall with some force
    # on the environment, N.
    q = _start_pose(scenario)
    f = np.array([20.0, -35.0, 180.0])
    load = (gravity(q, plant.robot, 0.0, plant.gravity)
            + wrist_jacobian(q, plant.robot).T @ f)
    offset = load / plant.joint_stiffness
    assert np.all(np.abs(offset) > 1e-5)
    # The documented rest: links at q, the springs carrying the load
    # (theta = q + offset), the motors on their reference theta_d = q_d =
    # theta (S = 0), i.e. q_d - q = K^-1 (G + J^T f); the integral term
    # holds the whole load, w = -(G + J^T f).
    theta = q + offset
    zero = np.zeros(3)
    signals = {"q_d": theta, "dq_d": zero, "ddq_d": zero, "dddq_d": zero,
               "ddddq_d": zero, "F_d": np.linalg.norm(f),
               "F": np.linalg.norm(f),
               "theta": theta, "dtheta": zero, "tau": zero, "f": f}
    signals.update(_evaluate(blocks["idm"], signals))
    assert np.array_equal(signals["theta_d"], theta)
    signals.update(_evaluate(blocks["observer"], signals))
    assert np.array_equal(signals["q_hat"], theta)
    w = -load
    signals["sgn"] = zero       # filled in below, once S is known
    signals.update(_evaluate(blocks["controller"], signals, w))
    assert np.allclose(signals["S"], 0.0, atol=1e-15)
    # The sign block's filter at rest (S_lowpass = S, dS = 0).
    signals.update(_evaluate(blocks["sign"], signals, signals["S"]))
    assert np.allclose(signals["sgn"], 0.0, atol=1e-15)
    signals.update(_evaluate(blocks["controller"], signals, w))
    # No spring, gravity or contact term in the law: the torque is -w.
    assert np.allclose(signals["tau"], load, rtol=1e-12)
    # The fuzzy sign at (0, 0) is 0 to rounding, so w' = alpha sgn is too.
    assert np.allclose(_evaluate(blocks["controller"], signals, w,
                                 update=True), 0.0, atol=1e-12)
    rates = _evaluate(blocks["plant"], signals,
                      np.concatenate([q, zero, theta, zero]), update=True)
    assert np.allclose(rates, 0.0, atol=1e-8)
    # The links at q_d instead (no offset) are not at rest: they fall.
    rates = _evaluate(blocks["plant"], {**signals, "tau": zero},
                      np.concatenate([theta, zero, theta, zero]),
                      update=True)
    assert np.max(np.abs(rates[3:6])) > 1.0


def test_rigid_starts_off_the_surface_by_the_gravity_deflection():
    # The task starts with the springs carrying gravity, theta(0) = q0 +
    # K^-1 G(q0), and theta_d(0) = q_d(0) = q0: S(0) = beta K^-1 G(q0),
    # and the integral term starts at 0.
    scenario, replace = controller_setup("rigid", default_scenario())
    diagram = hybrid_force_position(scenario, replace=replace)
    x0 = initial_state(diagram, scenario)
    states = diagram.state_labels
    q0 = np.array([x0[states.index(f"plant_q[{i}]")] for i in range(3)])
    w0 = [x0[states.index(f"controller_w[{i}]")] for i in range(3)]
    assert np.array_equal(w0, np.zeros(3))
    y0 = diagram.output(0.0, x0, np.zeros(0))
    outputs = diagram.output_labels
    S0 = np.array([y0[outputs.index(f"S[{i}]")] for i in range(3)])
    plant = scenario.block_params()["plant"]
    beta = scenario.block_params()["controller"].beta
    expected = (beta * gravity(q0, plant.robot, 0.0, plant.gravity)
                / plant.joint_stiffness)
    assert np.max(np.abs(expected)) > 1e-3
    assert np.allclose(S0, expected, rtol=1e-9, atol=1e-12)
