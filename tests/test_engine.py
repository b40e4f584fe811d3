"""Tests of the compiled simulation engine, analysis/engine/.

The diagrams are assembled here from the blocks that exist (plant, wall,
circle reference) and from small KernelSystem blocks defined below: a
set-point block (closed-form IK plus gravity feed-forward), a joint PID on
the motor angles, a sampled encoder with quantisation and seeded noise,
and linear blocks with a closed-form solution. The references are
python-control's own simulation of the same diagram, an exact matrix
exponential, and an independent loop built from python-control's
interconnection for the multirate scheme.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import subprocess
import sys
import textwrap
import types
import warnings
from pathlib import Path
from typing import ClassVar

import control as ct
import numpy as np
import pytest
import scipy.linalg
import scipy.stats
from numba import njit

from flexforce.analysis.engine import compile_diagram
from flexforce.analysis.engine.graph import source_digests
from flexforce.blocks.sensors import gaussian_noise
from flexforce.blocks.environment import wall
from flexforce.blocks.params import (BlockParams, Layout, as_vector, signals,
                                     whole_steps)
from flexforce.blocks.plant import (JOINT_STIFFNESS, flexible_joint_plant,
                                    static_motor_angles)
from flexforce.blocks.reference import circle
from flexforce.blocks.robot import (GRAVITY, PUMA560, ROBOT_VECTOR_SIZE,
                                    inverse_kinematics, rnea_pose,
                                    inverse_kinematics_pose)
import flexforce.blocks.robot
from flexforce.blocks.system import KernelSystem

# --------------------------------------------------------------------------
# Test blocks
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SetpointParams(BlockParams):
    """Model of the set-point block (keys ``sp_*``)."""

    prefix: ClassVar[str] = "sp_"
    layout: ClassVar[Layout] = Layout(("joint_stiffness", 3), ("gravity", 3),
                                      ("robot", ROBOT_VECTOR_SIZE))
    joint_stiffness: object = JOINT_STIFFNESS
    gravity: object = GRAVITY

    def __post_init__(self):
        object.__setattr__(self, "joint_stiffness", as_vector(
            self.key("joint_stiffness"), self.joint_stiffness, 3,
            positive=True))
        object.__setattr__(self, "gravity", as_vector(
            self.key("gravity"), self.gravity, 3))

    def packed_field(self, name):
        if name == "robot":
            return PUMA560.as_array()
        return super().packed_field(name)


@njit(cache=True)
def setpoint_output(t, x, u, p):
    """theta_d = q_d + K^-1 G(q_d) and tau_ff = G(q_d), q_d = IK(p_d).

    python-control's first sweep of each evaluation feeds zeros, whose IK
    is NaN; zeros keep that NaN from spreading through its connection map.
    """
    if (u == 0.0).all():
        return np.zeros(6)
    robot = p[6:6 + ROBOT_VECTOR_SIZE]
    q_d, _ = inverse_kinematics_pose(robot, u[0:3], True, True)
    zero = np.zeros(3)
    gravity_torque = rnea_pose(robot, 0.0, q_d, zero, zero, p[3:6], zero)
    y = np.empty(6)
    y[0:3] = q_d + gravity_torque / p[0:3]
    y[3:6] = gravity_torque
    return y


def setpoint(name="setpoint"):
    return KernelSystem(SetpointParams(), update=None, output=setpoint_output,
                        inputs=signals("p_d"),
                        outputs=signals("theta_d") + signals("tau_ff"),
                        name=name, feedthrough=True)


@dataclasses.dataclass(frozen=True)
class JointPIDParams(BlockParams):
    """Gains of the joint PID on the motor angles (keys ``pid_*``)."""

    prefix: ClassVar[str] = "pid_"
    layout: ClassVar[Layout] = Layout(("kp", 3), ("ki", 3), ("kd", 3))
    kp: object = 3000.0
    ki: object = 2000.0
    kd: object = 60.0

    def __post_init__(self):
        for name in ("kp", "ki", "kd"):
            object.__setattr__(self, name, as_vector(
                self.key(name), getattr(self, name), 3))


@njit(cache=True)
def pid_output(t, x, u, p):
    """tau = tau_ff + kp e + ki z - kd dtheta, e = theta_d - theta."""
    error = u[0:3] - u[6:9]
    return u[3:6] + p[0:3] * error + p[3:6] * x - p[6:9] * u[9:12]


@njit(cache=True)
def pid_update(t, x, u, p):
    return u[0:3] - u[6:9]


def joint_pid(name="pid", **overrides):
    return KernelSystem(
        JointPIDParams(**overrides), update=pid_update, output=pid_output,
        inputs=(signals("theta_d") + signals("tau_ff") + signals("theta")
                + signals("dtheta")),
        outputs=signals("tau"), states=signals("z"), name=name,
        feedthrough=True)


@dataclasses.dataclass(frozen=True)
class EncoderParams(BlockParams):
    """Quantising, noisy motor-angle sensor (keys ``enc_*``).

    A resolution of 0 skips the quantisation; with no noise either, the
    encoder passes the angles through.
    """

    prefix: ClassVar[str] = "enc_"
    layout: ClassVar[Layout] = Layout(("resolution", 1), ("noise", 1),
                                      ("seed", 1), ("period", 1))
    resolution: float = 0.0
    noise: float = 0.0
    seed: int = 1
    period: float = 1e-3


@njit(cache=True)
def encoder_output(t, x, u, p):
    """Quantised angle plus seeded Gaussian noise, per sample instant."""
    step = round(t / p[3])
    y = np.empty(3)
    for i in range(3):
        y[i] = p[0] * round(u[i] / p[0]) if p[0] > 0.0 else u[i]
        y[i] += p[1] * gaussian_noise(p[2], step, i)
    return y


def encoder(name="encoder"):
    return KernelSystem(EncoderParams(), update=None, output=encoder_output,
                        inputs=signals("theta"), outputs=signals("theta_m"),
                        name=name, feedthrough=True)


@dataclasses.dataclass(frozen=True)
class OscillatorParams(BlockParams):
    """x' = A x + B u, y = x, A = [[0, 1], [-w^2, -2 z w]] (keys ``osc_*``)."""

    prefix: ClassVar[str] = "osc_"
    layout: ClassVar[Layout] = Layout(("frequency", 1), ("damping", 1))
    frequency: float = 3.0
    damping: float = 0.2


@njit(cache=True)
def oscillator_update(t, x, u, p):
    dx = np.empty(2)
    dx[0] = x[1]
    dx[1] = -p[0] ** 2 * x[0] - 2.0 * p[1] * p[0] * x[1] + u[0]
    return dx


@njit(cache=True)
def oscillator_output(t, x, u, p):
    return x.copy()


@dataclasses.dataclass(frozen=True)
class GainParams(BlockParams):
    prefix: ClassVar[str] = "gain_"
    layout: ClassVar[Layout] = Layout(("k", 1))
    k: float = 4.0


@dataclasses.dataclass(frozen=True)
class ScaleParams(BlockParams):
    prefix: ClassVar[str] = "scale_"
    layout: ClassVar[Layout] = Layout(("k", 1))
    k: float = 0.5


@njit(cache=True)
def gain_output(t, x, u, p):
    return p[0] * u


@njit(cache=True)
def truncating_output(t, x, u, p):
    y = np.zeros(1, dtype=np.int64)
    y[0] = p[0] * u[0]
    return y


@dataclasses.dataclass(frozen=True)
class NoParams(BlockParams):
    prefix: ClassVar[str] = "none_"


@njit(cache=True)
def split_output(t, x, u, p):
    """s = 2 r at once, and tau = s + 3 g: a block-level cycle through g."""
    y = np.empty(2)
    y[0] = 2.0 * u[0]
    y[1] = y[0] + 3.0 * u[1]
    return y


def gain(params, name):
    return KernelSystem(params, update=None, output=gain_output,
                        inputs=["u"], outputs=["y"], name=name,
                        feedthrough=True)


# --------------------------------------------------------------------------
# Diagrams
# --------------------------------------------------------------------------

WALL_REST = (0.49, 0.0, 0.0)   # the circle runs 1 cm behind the surface


def pid_wall_blocks():
    return [circle(ramp_time=0.05), setpoint(), joint_pid(),
            flexible_joint_plant(payload_time=100.0),
            wall(rest_position=WALL_REST), encoder()]


def pid_wall_diagram():
    """Reference -> set point -> PID -> plant <-> wall, pressing the wall.

    The feedthrough chains reference -> setpoint -> pid -> plant and
    plant -> encoder -> pid, and the wall's feedthrough from the plant's
    p, v to its f, mirror the paper diagram's structure. A constant
    external torque ``tau_dist`` adds to the PID's.
    """
    connections = [["setpoint.p_d", "reference.p_d"],
                   ["pid.theta_d", "setpoint.theta_d"],
                   ["pid.tau_ff", "setpoint.tau_ff"],
                   ["encoder.theta", "plant.theta"],
                   ["pid.theta", "encoder.theta_m"],
                   ["pid.dtheta", "plant.dtheta"],
                   ["plant.tau", "pid.tau"],
                   ["plant.f", "wall.f"],
                   ["wall.p", "plant.p"], ["wall.v", "plant.v"]]
    return ct.interconnect(
        pid_wall_blocks(), connections=connections, inplist=["plant.tau"],
        inputs=signals("tau_dist"),
        outlist=["plant.q", "plant.theta", "wall.F", "pid.tau", "plant.p"],
        outputs=(signals("q") + signals("theta") + ["F"] + signals("tau")
                 + signals("p")),
        name="pid_wall", check_unused=False)


def pid_wall_start(diagram):
    """At rest at the circle's first point, 1 cm into the wall."""
    start = np.array([0.50, -0.05, 0.65])
    q0 = inverse_kinematics(start)
    force = 1e4 * (start[0] - WALL_REST[0])
    theta0 = static_motor_angles(q0, force=(force, 0.0, 0.0))
    x0 = np.zeros(diagram.nstates)
    labels = list(diagram.state_labels)
    for i in range(3):
        x0[labels.index(f"plant_q[{i}]")] = q0[i]
        x0[labels.index(f"plant_theta[{i}]")] = theta0[i]
    return x0


def linear_diagram():
    """Oscillator in a loop through two gains, listed out of order.

    u_osc = scale_k * gain_k * (r - x0); the gains are feedthrough blocks
    listed before the oscillator that feeds them.
    """
    oscillator = KernelSystem(
        OscillatorParams(), update=oscillator_update,
        output=oscillator_output, inputs=["u"], outputs=["x[0]", "x[1]"],
        states=["x[0]", "x[1]"], name="osc", feedthrough=False)
    return ct.interconnect(
        [gain(ScaleParams(), "scale"), oscillator,
         gain(GainParams(), "gain")],
        connections=[["gain.u", "-osc.x[0]"], ["scale.u", "gain.y"],
                     ["osc.u", "scale.y"]],
        inplist=["gain.u"], inputs=["r"],
        outlist=["osc.x[0]", "osc.x[1]", ("scale", "y", 2.0)],
        outputs=["x0", "x1", "twice_drive"], name="linear")


def linear_exact(times, x0, r, frequency=3.0, damping=0.2, k=4.0 * 0.5):
    """Closed-form response of linear_diagram by the matrix exponential."""
    a = np.array([[0.0, 1.0, 0.0],
                  [-frequency ** 2 - k, -2 * damping * frequency, k * r],
                  [0.0, 0.0, 0.0]])
    start = np.array([x0[0], x0[1], 1.0])
    return np.array([scipy.linalg.expm(a * t) @ start for t in times])[:, :2]


@pytest.fixture(scope="module")
def pid_wall():
    diagram = pid_wall_diagram()
    return diagram, compile_diagram(diagram), pid_wall_start(diagram)


@pytest.fixture(scope="module")
def linear():
    diagram = linear_diagram()
    return diagram, compile_diagram(diagram)


# --------------------------------------------------------------------------
# Structure
# --------------------------------------------------------------------------

def test_evaluation_order_puts_feedthrough_chains_in_order(pid_wall,
                                                           linear):
    _, compiled, _ = pid_wall
    order = compiled.order
    assert set(order[:2]) == {"reference", "plant"}
    assert order.index("setpoint") < order.index("pid")
    assert "wall" in order[2:]
    assert linear[1].order == ["osc", "gain", "scale"]


def test_block_cycle_without_signal_loop_settles():
    """Like the paper's controller and sign: tau needs g, g needs only s."""
    split = KernelSystem(NoParams(), update=None, output=split_output,
                         inputs=["r", "g"], outputs=["s", "tau"],
                         name="split", feedthrough=True)
    oscillator = KernelSystem(
        OscillatorParams(frequency=0.0, damping=0.0),
        update=oscillator_update, output=oscillator_output, inputs=["u"],
        outputs=["x[0]", "x[1]"], states=["x[0]", "x[1]"], name="osc",
        feedthrough=False)
    diagram = ct.interconnect(
        [split, gain(ScaleParams(), "scale"), oscillator],
        connections=[["scale.u", "split.s"], ["split.g", "scale.y"],
                     ["osc.u", "split.tau"]],
        inplist=["split.r"], inputs=["r"], outlist=["osc.x[0]", "split.tau"],
        outputs=["x", "tau"], name="cycle", check_unused=False)
    compiled = compile_diagram(diagram)
    assert compiled.cycles == [["split", "scale"]]
    r, times = 0.8, np.linspace(0.0, 1.0, 11)
    result = compiled.simulate(1.0, dt=1e-2, x0=[0.1, -0.2], inputs=[r],
                               log_every=10)
    assert result.status == ["finished"]
    # tau = 2 r + 3 (0.5 * 2 r) = 5 r, so x = x0 + v0 t + 5 r t^2 / 2.
    np.testing.assert_allclose(result.output("tau"), 5 * r, rtol=1e-14)
    np.testing.assert_allclose(result.output("x"),
                               0.1 - 0.2 * times + 2.5 * r * times ** 2,
                               atol=1e-12)
    reference = ct.input_output_response(diagram, times, r, X0=[0.1, -0.2])
    np.testing.assert_allclose(result.outputs[0].T, reference.outputs,
                               atol=1e-8)


def test_genuine_algebraic_loop_stops_naming_the_blocks():
    """gain.y = 4 (r + scale.y), scale.y = 0.5 gain.y: no block breaks it."""
    diagram = ct.interconnect(
        [gain(GainParams(), "gain"), gain(ScaleParams(), "scale")],
        connections=[["gain.u", "scale.y"], ["scale.u", "gain.y"]],
        inplist=["gain.u"], inputs=["r"], outlist=["gain.y"], outputs=["y"])
    compiled = compile_diagram(diagram)
    result = compiled.simulate(0.01, dt=1e-3, inputs=[1.0])
    assert result.status == ["stopped"] and result.stop_time[0] == 0.0
    assert "algebraic loop" in result.reasons[0]
    assert "'gain', 'scale'" in result.reasons[0]
    with pytest.raises(RuntimeError, match="algebraic loop"):
        ct.input_output_response(diagram, [0.0, 0.01], 1.0)


def test_a_plain_nonlinear_block_is_refused_with_the_way_out():
    plain = ct.nlsys(None, lambda t, x, u, p: u, inputs=["u"],
                     outputs=["y"], name="plain")
    diagram = ct.interconnect([plain], inplist=["plain.u"],
                              outlist=["plain.y"], inputs=["u"],
                              outputs=["y"])
    with pytest.raises(TypeError, match="block 'plain' is a "
                       "NonlinearIOSystem.*engine=\"python-control\""):
        compile_diagram(diagram)


def single_block_diagram(block):
    """`block` alone: its input ``u`` and output ``y`` are the diagram's."""
    return ct.interconnect([block], inplist=[f"{block.name}.u"],
                           inputs=["u"], outlist=[f"{block.name}.y"],
                           outputs=["y"])


def test_undeclared_feedthrough_is_caught():
    lying = KernelSystem(GainParams(), update=None, output=gain_output,
                         inputs=["u"], outputs=["y"], name="liar",
                         feedthrough=False)
    diagram = single_block_diagram(lying)
    with pytest.raises(ValueError, match="'liar'.*feedthrough=True"):
        compile_diagram(diagram)


def test_a_plain_python_kernel_is_named_before_its_source_is_read():
    plain = KernelSystem(GainParams(), update=None,
                         output=lambda t, x, u, p: p[0] * u, inputs=["u"],
                         outputs=["y"], name="plain", feedthrough=True)
    diagram = single_block_diagram(plain)
    with pytest.raises(TypeError, match=r"block 'plain': its output kernel "
                                        r".* is not a numba-compiled "
                                        r"function"):
        compile_diagram(diagram)


def test_a_kernel_returning_integers_is_refused():
    block = KernelSystem(GainParams(), update=None, output=truncating_output,
                         inputs=["u"], outputs=["y"], name="ints",
                         feedthrough=True)
    diagram = single_block_diagram(block)
    with pytest.raises(ValueError, match=r"block 'ints': its output kernel "
                                         r"returns dtype int64; kernels "
                                         r"return float64 arrays"):
        compile_diagram(diagram)


def test_a_kernel_without_a_source_file_is_refused(monkeypatch):
    # As python -c, exec() or a notebook cell define it: importable, but
    # with no file whose digest would tell a changed kernel from the old.
    module = types.ModuleType("kernels_from_exec")
    monkeypatch.setitem(sys.modules, module.__name__, module)
    exec(compile("from numba import njit\n"
                 "@njit\n"
                 "def output(t, x, u, p):\n"
                 "    return p[0] * u\n", "<string>", "exec"),
         module.__dict__)
    block = KernelSystem(GainParams(), update=None, output=module.output,
                         inputs=["u"], outputs=["y"], name="cell",
                         feedthrough=True)
    diagram = single_block_diagram(block)
    with pytest.raises(TypeError, match=r"block 'cell': its output kernel "
                                        r"output is defined in '<string>', "
                                        r"not in a source file"):
        compile_diagram(diagram)


def test_bad_sample_period_and_unknown_params_are_errors(linear):
    _, compiled = linear
    with pytest.raises(ValueError, match="multiple of dt"):
        compiled.simulate(0.01, dt=1e-3, sample_periods={"gain": 2.5e-3})
    with pytest.raises(ValueError, match="no block named 'nothing'"):
        compiled.simulate(0.01, dt=1e-3, sample_periods={"nothing": 1e-3})
    for bad in ("1e-3", True):
        with pytest.raises(ValueError, match=r"sample_periods\['gain'\]: "
                                             r"must be a number of seconds"):
            compiled.simulate(0.01, dt=1e-3, sample_periods={"gain": bad})
    with pytest.raises(ValueError, match="unknown key 'gain_kk'; did you "
                                         "mean \\['gain_k'"):
        compiled.simulate(0.01, dt=1e-3, params={"gain_kk": 1.0})
    with pytest.raises(ValueError, match=r"params\[1\]: "):
        compiled.simulate(0.01, dt=1e-3, params=[{}, {"gain_k": "x"}])
    with pytest.raises(ValueError, match=r"params: keys must be strings, "
                                         r"flat params names such as "
                                         r"'stc_alpha', got 1"):
        compiled.simulate(0.01, dt=1e-3, params={1: 2.0})
    with pytest.raises(ValueError, match=r"params\[1\]: keys must be "
                                         r"strings.*got \('gain_k',\)"):
        compiled.simulate(0.01, dt=1e-3, params=[{}, {("gain_k",): 2.0}])
    with pytest.raises(ValueError, match=r"params\[0\]: must be a dict of "
                                         r"flat params, got int 1"):
        compiled.simulate(0.01, dt=1e-3, params=[1, {}])


# --------------------------------------------------------------------------
# Continuous mode against references
# --------------------------------------------------------------------------

def test_linear_diagram_matches_matrix_exponential(linear):
    _, compiled = linear
    x0, r = np.array([0.3, -1.0]), 0.7
    result = compiled.simulate(2.0, dt=1e-3, x0=x0, inputs={"r": r},
                               log_every=10)
    exact = linear_exact(result.time, x0, r)
    assert result.status == ["finished"]
    np.testing.assert_allclose(result.states[0], exact, atol=1e-10)
    drive = 2.0 * 4.0 * 0.5 * (r - exact[:, 0])
    np.testing.assert_allclose(result.output("twice_drive"), drive,
                               atol=1e-9)
    assert result.rhs_evaluations[0] == 4 * 2000 + 1


def test_params_override_matches_python_control(linear):
    diagram, compiled = linear
    x0, r = np.array([0.3, -1.0]), 0.7
    params = {"gain_k": 9.0, "osc_damping": 0.05}
    times = np.linspace(0.0, 1.0, 11)
    reference = ct.input_output_response(
        diagram, times, r, X0=x0, params=params,
        solve_ivp_kwargs=dict(rtol=1e-11, atol=1e-12))
    result = compiled.simulate(1.0, dt=1e-3, x0=x0, inputs=[r],
                               params=params, log_every=100)
    np.testing.assert_allclose(result.outputs[0].T, reference.outputs,
                               atol=1e-8)
    exact = linear_exact(times, x0, r, damping=0.05, k=9.0 * 0.5)
    np.testing.assert_allclose(result.states[0], exact, atol=1e-10)
    default = compiled.simulate(1.0, dt=1e-3, x0=x0, inputs=[r],
                                log_every=100)
    assert np.abs(default.states[0] - result.states[0]).max() > 0.1


def test_pid_wall_matches_python_control(pid_wall):
    """q to 1e-6 rad and F to 1e-3 N over 0.1 s pressing the wall; RK4's
    error falls 16-fold when the step halves."""
    diagram, compiled, x0 = pid_wall
    disturbance = np.array([5.0, -3.0, 2.0])
    runs = [compiled.simulate(0.1, dt=dt, x0=x0, inputs=disturbance,
                              log_every=round(1e-3 / dt))
            for dt in (1e-4, 5e-5)]
    held_input = np.repeat(disturbance[:, None], runs[0].time.size, axis=1)
    reference = ct.input_output_response(
        diagram, runs[0].time, held_input, X0=x0,
        solve_ivp_method="DOP853",
        solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    q = reference.outputs[0:3]
    force = reference.outputs[6]
    assert force.min() > 20.0                   # in contact throughout
    assert np.ptp(q, axis=1).max() > 1e-3       # and moving
    errors = []
    for result in runs:
        np.testing.assert_allclose(result.outputs[0][:, 0:3].T, q,
                                   atol=1e-6)
        np.testing.assert_allclose(result.output("F"), force, atol=1e-3)
        np.testing.assert_allclose(result.states[0].T, reference.states,
                                   atol=1e-5)
        errors.append(np.abs(result.outputs[0][:, 0:3].T - q).max())
    assert 10.0 < errors[0] / errors[1] < 25.0


def test_rk4_stability_limit_of_the_pid_wall(pid_wall):
    _, compiled, x0 = pid_wall
    nominal = compiled.rk4_stability(x0, dt=1e-4)
    # The stiffest mode is a joint spring: the links (M at the start pose)
    # and the motors (B of design.md) on the springs K.
    from reference_dynamics import ReferenceArm, spring_mode_frequencies
    labels = list(pid_wall[0].state_labels)
    q0 = x0[[labels.index(f"plant_q[{i}]") for i in range(3)]]
    fastest = spring_mode_frequencies(
        ReferenceArm(PUMA560).mass_matrix(q0), JOINT_STIFFNESS,
        (0.78403, 2.32481, 0.57687))[-1]
    assert abs(nominal.eigenvalues[0]) == pytest.approx(fastest, rel=1e-2)
    assert nominal.stable and nominal.dt_limit > 5e-4
    stiff = compiled.rk4_stability(x0, dt=1e-4, params={"pid_kd": 4e4})
    assert not stiff.stable
    # kd / B of the stiffest motor is a real eigenvalue; RK4 stops at 2.785.
    assert stiff.dt_limit == pytest.approx(2.785 * 0.57687 / 4e4, rel=0.05)


# --------------------------------------------------------------------------
# Batches and divergence
# --------------------------------------------------------------------------

def test_batch_equals_runs_one_by_one(pid_wall):
    _, compiled, x0 = pid_wall
    members = [{}, {"pid_kp": 2500.0}, {"pid_kd": [50.0, 70.0, 40.0]},
               {"env_stiffness": 2e4, "plant_payload_mass": 0.0}]
    starts = np.array([x0 + 1e-4 * i for i in range(len(members))])
    batch = compiled.simulate(0.02, x0=starts, params=members, log_every=5)
    assert batch.status == ["finished"] * 4
    for m, (flat, start) in enumerate(zip(members, starts)):
        alone = compiled.simulate(0.02, x0=start, params=flat, log_every=5)
        np.testing.assert_allclose(batch.outputs[m], alone.outputs[0],
                                   rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.states[m], alone.states[0],
                                   rtol=1e-12, atol=1e-12)
    assert np.abs(batch.outputs[1] - batch.outputs[0]).max() > 1e-3


def test_state_bound_stops_a_divergence_downwards():
    # With no oscillator stiffness and the loop gain negative, x'' = 5 x:
    # from x = (-1, 0), x' = -sqrt(5) sinh(sqrt(5) t) is the first state
    # past -1e3, at asinh(1e3 / sqrt(5)) / sqrt(5) = 3.04 s.
    compiled = compile_diagram(linear_diagram())
    result = compiled.simulate(5.0, dt=1e-3, x0=[-1.0, 0.0], inputs=[0.0],
                               params={"osc_frequency": 0.0, "gain_k": -10.0},
                               state_bound=1e3)
    assert result.status == ["stopped"]
    assert "state osc_x[1] = -1" in result.reasons[0]
    crossing = np.arcsinh(1e3 / np.sqrt(5.0)) / np.sqrt(5.0)
    assert crossing <= result.stop_time[0] < crossing + 2e-3


def test_bounds_must_be_positive_numbers(linear):
    _, compiled = linear
    for bad in (float("nan"), 0.0, -1.0, "1e3", True, None):
        with pytest.raises(ValueError, match=rf"state_bound: must be a "
                                             rf"number > 0 \(inf: no "
                                             rf"bound\), got {bad!r}"):
            compiled.simulate(0.01, dt=1e-3, state_bound=bad)
        with pytest.raises(ValueError, match=rf"output_bounds\['x0'\]: must "
                                             rf"be a number > 0 \(inf: no "
                                             rf"bound\), got {bad!r}"):
            compiled.simulate(0.01, dt=1e-3, output_bounds={"x0": bad})
    # inf is no bound: the divergence of the test above runs to the end.
    diverging = dict(dt=1e-3, x0=[-1.0, 0.0], inputs=[0.0],
                     params={"osc_frequency": 0.0, "gain_k": -10.0})
    assert compiled.simulate(4.0, state_bound=np.inf, **diverging).finished
    assert compiled.simulate(4.0, state_bound=np.float64(1e3),
                             **diverging).status == ["stopped"]


def test_whole_steps_allows_a_millionth_of_slack():
    assert whole_steps(0.003, 1.0 / 30000) == 90
    assert whole_steps(1e-4 * (90 + 5e-5), 1e-4) == 90
    assert whole_steps(1e-4 * (90 + 1e-3), 1e-4) is None
    assert whole_steps(0.01234, 1e-4) is None
    assert whole_steps(0.0, 1e-4) == 0
    assert whole_steps(float("inf"), 1e-4) is None
    assert whole_steps(float("nan"), 1e-4) is None


def test_logs_beyond_their_budget_are_refused_before_running():
    # 1001 rows of 3 outputs and 2 states, 8 bytes each: 40040 bytes.
    compiled = compile_diagram(linear_diagram())
    with pytest.raises(ValueError, match=r"the logs would take 0.0 GiB "
                                         r"\(more than max_log_bytes"):
        compiled.simulate(1.0, dt=1e-3, inputs=[0.0], max_log_bytes=40000)
    assert compiled.simulate(1.0, dt=1e-3, inputs=[0.0],
                             max_log_bytes=40040).finished.all()


def test_diverging_member_is_stopped_while_the_others_finish(pid_wall):
    _, compiled, x0 = pid_wall
    members = [{}, {"pid_kd": 4e4}, {"pid_kp": 2500.0}]
    result = compiled.simulate(0.02, x0=x0, params=members,
                               output_bounds={"tau": 1e5})
    assert result.status == ["finished", "stopped", "finished"]
    assert result.finished.tolist() == [True, False, True]
    reason = result.reasons[1]
    assert "tau[" in reason and "exceeds the bound" in reason
    stop = result.stop_time[1]
    assert 0.0 < stop < 0.02
    assert np.isnan(result.stop_time[[0, 2]]).all()
    before = result.time < stop
    assert np.isfinite(result.outputs[1][before]).all()
    assert np.isnan(result.outputs[1][result.time > stop]).all()
    assert result.rhs_evaluations[1] < result.rhs_evaluations[0]
    alone = compiled.simulate(0.02, x0=x0, params=members[2])
    np.testing.assert_array_equal(result.outputs[2], alone.outputs[0])
    # Without an output bound the state bound catches it.
    unbounded = compiled.simulate(0.02, x0=x0, params=members[1])
    assert "state" in unbounded.reasons[0]


def test_log_every_must_be_a_whole_number_of_steps(linear):
    _, compiled = linear
    for bad in (2.5, 0, -2, "2", None):
        with pytest.raises(ValueError, match=rf"log_every: must be a whole "
                                             rf"number >= 1 \(of steps\), "
                                             rf"got {bad!r}"):
            compiled.simulate(0.01, dt=1e-3, log_every=bad)
    for good in (2, np.int64(2), 2.0):
        assert compiled.simulate(0.01, dt=1e-3,
                                 log_every=good).time.tolist() == \
            pytest.approx(np.arange(6) * 2e-3)


def test_threads_must_be_a_whole_number_of_at_least_one(linear):
    _, compiled = linear
    for bad in (0, -1, 1.5, "2", True):
        with pytest.raises(ValueError, match=rf"threads: must be a whole "
                                             rf"number >= 1 \(or None for "
                                             rf"all cores\), got {bad!r}"):
            compiled.simulate(1e-3, dt=1e-3, x0=np.zeros((2, 2)),
                              threads=bad)
    for good in (None, 1, 2, np.int64(3), 2.0):
        assert compiled.simulate(1e-3, dt=1e-3, x0=np.zeros((2, 2)),
                                 threads=good).finished.all()


def test_ctrl_c_stops_a_threaded_batch_after_the_running_members():
    """SIGINT during a batch on two threads raises KeyboardInterrupt once
    the two running members finish, not after the whole batch."""
    script = textwrap.dedent(f"""
        import json, math, os, signal, sys, threading, time
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_engine import linear_diagram
        from flexforce.analysis.engine import compile_diagram
        # A background job of a shell ignores SIGINT, and Python keeps
        # that: restore Ctrl-C's KeyboardInterrupt.
        signal.signal(signal.SIGINT, signal.default_int_handler)
        compiled = compile_diagram(linear_diagram(), announce=False)
        options = dict(dt=1e-5, x0=[1.0, 0.0], log_every=1000)
        compiled.simulate(0.5, **options)
        start = time.perf_counter()
        compiled.simulate(0.5, **options)
        member = time.perf_counter() - start
        # About 3 s of members on two threads.
        count = min(1000, math.ceil(6.0 / member))
        timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        start = time.perf_counter()
        try:
            compiled.simulate(0.5, params=[{{}}] * count, threads=2,
                              **options)
            outcome = "finished"
        except KeyboardInterrupt:
            outcome = "interrupted"
        elapsed = time.perf_counter() - start
        timer.join()
        print(json.dumps(dict(outcome=outcome, elapsed=elapsed,
                              member=member, batch=count * member / 2,
                              threads=threading.active_count())))
    """)
    report = json.loads(subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True,
        check=True, timeout=60).stdout)
    assert report["outcome"] == "interrupted"
    # The signal at 0.3 s, then at most the two running members.
    assert report["elapsed"] < 0.8 + 2 * report["member"], report
    assert report["elapsed"] < report["batch"] / 2, report
    assert report["threads"] == 1, "the worker threads were joined"


# --------------------------------------------------------------------------
# Multirate and sensors
# --------------------------------------------------------------------------

def _held_pid_reference(diagram, x0, dt, period, duration):
    """The documented multirate scheme, built from python-control's pieces.

    The PID is cut out of `diagram`: python-control's interconnection of
    the other blocks gives the PID's inputs and is integrated by a textbook
    RK4 under the held torque; the PID's output and Euler step come from
    the block's own python-control functions at the sample instants.
    Returns the logged q, F, tau and the PID's state at every step.
    """
    blocks = {system.name: system for system in diagram.syslist}
    pid = blocks.pop("pid")
    open_loop = ct.interconnect(
        list(blocks.values()),
        connections=[["setpoint.p_d", "reference.p_d"],
                     ["encoder.theta", "plant.theta"],
                     ["plant.f", "wall.f"],
                     ["wall.p", "plant.p"], ["wall.v", "plant.v"]],
        inplist=["plant.tau"], inputs=signals("tau"),
        outlist=["setpoint.theta_d", "setpoint.tau_ff", "encoder.theta_m",
                 "plant.dtheta", "plant.q", "wall.F"],
        outputs=(signals("theta_d") + signals("tau_ff") + signals("theta")
                 + signals("dtheta") + signals("q") + ["F"]),
        check_unused=False)
    pid_states = slice(diagram.state_offset[2], diagram.state_offset[2] + 3)
    z = x0[pid_states].copy()
    x = np.delete(x0, np.arange(pid_states.start, pid_states.stop))
    every, steps = round(period / dt), round(duration / dt)
    z_next = z
    logged = []
    for step in range(steps + 1):
        t = step * dt
        if step % every == 0:
            z = z_next
            u_pid = open_loop.output(t, x, np.zeros(3))[:12]
            tau = pid.output(t, z, u_pid)
            z_next = z + period * pid.dynamics(t, z, u_pid)
        logged.append(np.concatenate([open_loop.output(t, x, tau)[12:16],
                                      tau, z]))
        if step == steps:
            break
        derivative = functools.partial(open_loop.dynamics, u=tau)
        k1 = derivative(t, x)
        k2 = derivative(t + dt / 2, x + dt / 2 * k1)
        k3 = derivative(t + dt / 2, x + dt / 2 * k2)
        k4 = derivative(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(logged)


def test_sampled_pid_matches_an_independent_multirate_loop(pid_wall):
    diagram, compiled, x0 = pid_wall
    assert [s.name for s in diagram.syslist][2] == "pid"
    x0 = x0.copy()
    x0[diagram.state_offset[2]:diagram.state_offset[2] + 3] = [1e-4, -2e-4,
                                                               3e-4]
    dt, period, duration = 1e-4, 5e-4, 0.01
    result = compiled.simulate(
        duration, dt=dt, x0=x0, sample_periods={"pid": period},
        log_outputs=["q", "F", "tau"], log_states=signals("pid_z"))
    expected = _held_pid_reference(diagram, x0, dt, period, duration)
    np.testing.assert_allclose(result.outputs[0], expected[:, :7],
                               rtol=1e-10, atol=1e-9)
    np.testing.assert_allclose(result.states[0], expected[:, 7:],
                               rtol=1e-10, atol=1e-14)
    # The torque is piecewise constant on the sample grid.
    tau = result.output("tau[0]")
    assert np.all(tau[1:5] == tau[0]) and tau[5] != tau[4]


def test_sampling_at_dt_converges_to_continuous_at_first_order(pid_wall):
    """T_s = dt is a zero-order hold of one step: an O(dt) difference."""
    _, compiled, x0 = pid_wall
    continuous = compiled.simulate(0.02, dt=2.5e-5, x0=x0, log_every=80)
    differences = []
    for dt in (2e-4, 1e-4):
        sampled = compiled.simulate(0.02, dt=dt, x0=x0,
                                    sample_periods={"pid": dt},
                                    log_every=round(2e-3 / dt))
        differences.append(np.abs(sampled.outputs[0]
                                  - continuous.outputs[0])[:, 0:3].max())
    motion = np.ptp(continuous.outputs[0][:, 0:3], axis=0).max()
    assert differences[1] < 0.02 * motion
    assert 1.6 < differences[0] / differences[1] < 2.5


def test_euler_matches_a_textbook_euler_of_python_control(pid_wall):
    """Forward Euler on python-control's own right-hand side of the diagram."""
    diagram, compiled, x0 = pid_wall
    disturbance = np.array([5.0, -3.0, 2.0])
    dt, steps = 1e-4, 100
    result = compiled.simulate(steps * dt, dt=dt, x0=x0, inputs=disturbance,
                               method="euler")
    assert result.method == "euler"
    assert result.rhs_evaluations[0] == steps + 1
    x = x0.copy()
    states, outputs = [], []
    for step in range(steps + 1):
        t = step * dt
        states.append(x)
        outputs.append(diagram.output(t, x, disturbance))
        x = x + dt * diagram.dynamics(t, x, disturbance)
    states, outputs = np.array(states), np.array(outputs)
    assert np.ptp(states[:, 0:3], axis=0).max() > 1e-7   # the arm moves
    np.testing.assert_allclose(result.states[0], states, rtol=1e-9,
                               atol=1e-12)
    np.testing.assert_allclose(result.outputs[0], outputs, rtol=1e-9,
                               atol=1e-9)
    rk4 = compiled.simulate(steps * dt, dt=dt, x0=x0, inputs=disturbance)
    assert rk4.method == "rk4"
    assert np.abs(rk4.states[0] - result.states[0]).max() > 1e-9


def test_sampling_at_dt_equals_continuous_with_euler(pid_wall):
    """With one evaluation per step, T_s = dt is the continuous scheme."""
    _, compiled, x0 = pid_wall
    x0 = x0.copy()
    x0[compiled.state_labels.index("pid_z[0]")] = 1e-4
    dt = 1e-4
    continuous = compiled.simulate(0.02, dt=dt, x0=x0, method="euler")
    sampled = compiled.simulate(0.02, dt=dt, x0=x0, method="euler",
                                sample_periods={"pid": dt})
    assert sampled.sample_periods == {"pid": dt}
    assert continuous.finished.all() and sampled.finished.all()
    np.testing.assert_array_equal(sampled.outputs, continuous.outputs)
    np.testing.assert_array_equal(sampled.states, continuous.states)
    # A longer period holds the torque and changes the result.
    held = compiled.simulate(0.02, dt=dt, x0=x0, method="euler",
                             sample_periods={"pid": 2 * dt})
    assert np.abs(held.outputs - continuous.outputs).max() > 1e-9


def test_unknown_method_is_an_error(linear):
    _, compiled = linear
    with pytest.raises(ValueError, match="method: 'rk45' is not one of "
                                         "'rk4', 'euler'"):
        compiled.simulate(0.01, dt=1e-3, method="rk45")


def test_sample_period_attribute_is_the_default(pid_wall):
    diagram, compiled, x0 = pid_wall
    pid = diagram.syslist[2]
    explicit = compiled.simulate(0.005, x0=x0, sample_periods={"pid": 1e-3})
    pid.sample_period = 1e-3
    try:
        implicit = compiled.simulate(0.005, x0=x0)
        overridden = compiled.simulate(0.005, x0=x0,
                                       sample_periods={"pid": None})
    finally:
        del pid.sample_period
    continuous = compiled.simulate(0.005, x0=x0)
    np.testing.assert_array_equal(implicit.outputs, explicit.outputs)
    np.testing.assert_array_equal(overridden.outputs, continuous.outputs)
    assert np.abs(explicit.outputs - continuous.outputs).max() > 0.0
    # A bad period names where it came from.
    pid.sample_period = 2.5e-4
    try:
        with pytest.raises(ValueError, match=r"^the sample_period of block "
                                             r"'pid': the period 0.00025 s"):
            compiled.simulate(0.005, x0=x0, dt=1e-3)
        with pytest.raises(ValueError, match=r"^sample_periods\['pid'\]: "):
            compiled.simulate(0.005, x0=x0, dt=1e-3,
                              sample_periods={"pid": 2.5e-3})
    finally:
        del pid.sample_period


def test_seeded_encoder_is_reproducible_and_batch_independent(pid_wall):
    _, compiled, x0 = pid_wall
    noisy = {"enc_resolution": 1e-5, "enc_noise": 2e-5}
    options = dict(x0=x0, sample_periods={"encoder": 1e-3}, log_every=10)
    batch = compiled.simulate(0.01, params=[dict(noisy, enc_seed=3),
                                            dict(noisy, enc_seed=4),
                                            dict(noisy, enc_seed=3)],
                              **options)
    alone = compiled.simulate(0.01, params=dict(noisy, enc_seed=3),
                              **options)
    np.testing.assert_array_equal(batch.outputs[0], alone.outputs[0])
    np.testing.assert_array_equal(batch.outputs[2], alone.outputs[0])
    assert np.abs(batch.outputs[1] - batch.outputs[0]).max() > 0.0
    clean = compiled.simulate(0.01, **options)
    assert np.abs(clean.outputs[0] - alone.outputs[0]).max() > 0.0


def test_gaussian_noise_is_standard_normal_and_uncorrelated():
    steps = np.arange(20000)
    first = np.array([gaussian_noise(7, s, 0) for s in steps])
    second = np.array([gaussian_noise(7, s, 1) for s in steps])
    other_seed = np.array([gaussian_noise(8, s, 0) for s in steps])
    for sample in (first, second, other_seed):
        assert scipy.stats.kstest(sample, "norm").pvalue > 1e-3
    for a, b in ((first, second), (first, other_seed),
                 (first[1:], first[:-1])):
        assert abs(np.corrcoef(a, b)[0, 1]) < 0.03
    assert gaussian_noise(7, 5, 0) == first[5]


# --------------------------------------------------------------------------
# Results and caching
# --------------------------------------------------------------------------

def test_result_views(linear):
    _, compiled = linear
    result = compiled.simulate(0.1, dt=1e-3, x0=[1.0, 0.0], log_every=10,
                               log_outputs=["x0"], log_states=False)
    assert result.output_labels == ["x0"] and result.states.shape[2] == 0
    response = result.response()
    np.testing.assert_array_equal(response.outputs["x0"], result.output("x0"))
    np.testing.assert_array_equal(response.time, result.time)
    assert result.time[-1] == pytest.approx(0.1)
    with pytest.raises(KeyError, match="was not logged"):
        result.output("x1")


def _reads_through_a_module():
    # `lazy` is a global of the copy made in the test below.
    return lazy.rnea_pose  # noqa: F821


def test_kernel_sources_are_followed_without_a_modules_getattr():
    """A kernel's callees reached through a module are looked up in the
    module's namespace: numpy 1.25 and 1.26 warn from their __getattr__
    when np.math is read, which a kernel naming np and math triggered."""
    lazy = types.ModuleType("lazy")

    def warning_getattr(name):
        warnings.warn(f"lazy.{name} is deprecated", DeprecationWarning)
        raise AttributeError(name)

    lazy.__getattr__ = warning_getattr
    lazy.rnea_pose = rnea_pose
    function = types.FunctionType(_reads_through_a_module.__code__,
                                  {"lazy": lazy})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        digests = source_digests([types.SimpleNamespace(py_func=function)])
    assert set(digests) == {
        str(Path(__file__).resolve()),
        str(Path(flexforce.blocks.robot.__file__).resolve())}


def test_logged_signals_are_a_list_not_a_bare_name(linear):
    _, compiled = linear
    for bad in ("x0", 3):
        with pytest.raises(ValueError, match=rf"log_outputs: must be a list "
                                             rf"of signal names, got {bad!r}"):
            compiled.simulate(0.01, dt=1e-3, log_outputs=bad)
    for bad in ("osc_x", True):
        with pytest.raises(ValueError, match=rf"log_states: must be a list "
                                             rf"of state names \(or False\), "
                                             rf"got {bad!r}"):
            compiled.simulate(0.01, dt=1e-3, log_states=bad)
    result = compiled.simulate(0.01, dt=1e-3, log_outputs=("x0",),
                               log_states=["osc_x"])
    assert result.output_labels == ["x0"]
    assert result.state_labels == ["osc_x[0]", "osc_x[1]"]


def test_compilation_is_cached_between_processes(linear):
    """A new process loads the machine code that this one compiled."""
    _, compiled = linear
    here = compiled.simulate(0.01, dt=1e-3, x0=[1.0, 0.0])
    script = textwrap.dedent(f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_engine import linear_diagram
        from flexforce.analysis.engine import compile_diagram
        compiled = compile_diagram(linear_diagram(), announce=False)
        result = compiled.simulate(0.01, dt=1e-3, x0=[1.0, 0.0])
        print(compiled.from_cache, repr(float(result.outputs[0, -1, 0])))
    """)
    cached, value = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True,
        check=True).stdout.split()
    assert cached == "True"
    assert float(value) == here.outputs[0, -1, 0]


def test_cached_loop_loads_its_kernels_first(linear):
    """A process that loads the loop from the cache has loaded every
    block's own kernels before it, so that python-control can still call
    them: numba shares environments by name, and the loop's cache carries
    its compiling process's copies of the kernels' ones."""
    diagram, _ = linear
    reference = ct.input_output_response(diagram, [0.0, 0.01], 0.0,
                                         X0=[1.0, 0.0])
    script = textwrap.dedent(f"""
        import sys
        import control as ct
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_engine import linear_diagram
        from flexforce.analysis.engine import compile_diagram
        from flexforce.analysis.engine.parallel import SIGNATURE
        diagram = linear_diagram()
        compiled = compile_diagram(diagram, announce=False)
        kernels = [k for b in diagram.syslist for k in
                   [b.output_kernel] + [b.update_kernel] * (b.nstates > 0)]
        loaded = all(SIGNATURE in k.overloads for k in kernels)
        response = ct.input_output_response(diagram, [0.0, 0.01], 0.0,
                                            X0=[1.0, 0.0])
        print(compiled.from_cache, loaded,
              repr(float(response.outputs[0, -1])))
    """)
    cached, loaded, value = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True,
        check=True).stdout.split()
    assert (cached, loaded) == ("True", "True")
    assert float(value) == reference.outputs[0, -1]


def test_a_cached_diagram_stops_the_helpers_started_ahead(linear):
    from flexforce.analysis.engine import helpers
    diagram, _ = linear
    helpers.start_helpers(helpers=1)
    [started] = helpers._WAITING
    process = started.process
    assert compile_diagram(diagram, announce=False).from_cache
    assert helpers._WAITING == [] and process.wait(timeout=60) != 0


def test_simulate_compiled_returns_the_analysis_result(pid_wall):
    """The adapter behind analysis.simulate.simulate(engine="compiled")."""
    from types import SimpleNamespace

    from flexforce.analysis.engine import simulate_compiled
    from flexforce.analysis.errors import SimulationDiverged
    diagram, compiled, x0 = pid_wall
    scenario = SimpleNamespace(solver=SimpleNamespace(dt=1e-4,
                                                      log_rate=2000.0))
    result = simulate_compiled(diagram, scenario, horizon=0.01, initial=x0)
    direct = compiled.simulate(0.01, x0=x0, log_every=5)
    np.testing.assert_array_equal(result.time, direct.time)
    np.testing.assert_array_equal(result.signals["tau"],
                                  direct.outputs[0][:, 7:10])
    assert result.ok and result.meta["engine"] == "compiled"
    assert result.meta["rhs_evaluations"] == 401
    with pytest.raises(SimulationDiverged, match="state") as stopped:
        simulate_compiled(diagram, scenario, horizon=0.01, initial=x0,
                          params={"pid_kd": 4e4})
    partial = stopped.value.result
    assert not partial.ok and partial.time[-1] < 0.01
    assert np.isfinite(partial.signals["q"]).all()


def test_simulate_compiled_takes_one_initial_state_only(pid_wall):
    """A batch of initial states would run and return its first member."""
    from types import SimpleNamespace

    from flexforce.analysis.engine import run_compiled, simulate_compiled
    diagram, compiled, x0 = pid_wall
    scenario = SimpleNamespace(solver=SimpleNamespace(dt=1e-4,
                                                      log_rate=2000.0))
    starts = np.array([x0, x0])
    message = (rf"initial: must have shape \({diagram.nstates},\), the "
               rf"diagram's states, got \(2, {diagram.nstates}\)")
    with pytest.raises(ValueError, match=message):
        simulate_compiled(diagram, scenario, horizon=1e-3, initial=starts)
    with pytest.raises(ValueError, match=message):
        run_compiled(compiled, scenario, horizon=1e-3, initial=starts)


@pytest.mark.slow
def test_paper_diagram_matches_python_control():
    """The full hybrid force/position diagram, unchanged, over 10 ms."""
    hybrid = pytest.importorskip("flexforce.diagrams.hybrid")
    from flexforce.analysis.simulate import initial_state
    from flexforce.diagrams.scenario import default_scenario
    scenario = default_scenario()
    diagram = hybrid.hybrid_force_position(scenario)
    x0 = initial_state(diagram, scenario)
    compiled = compile_diagram(diagram)
    assert compiled.cycles == [["controller", "sign"]]
    result = compiled.simulate(0.01, x0=x0, log_every=10)
    reference = ct.input_output_response(
        diagram, result.time, 0.0, X0=x0, solve_ivp_method="DOP853",
        solve_ivp_kwargs=dict(rtol=1e-10, atol=1e-12))
    labels = diagram.output_labels
    q = [labels.index(f"q[{i}]") for i in range(3)]
    np.testing.assert_allclose(result.outputs[0][:, q].T, reference.outputs[q],
                               atol=1e-6)
    np.testing.assert_allclose(result.output("F"),
                               reference.outputs[labels.index("F")],
                               atol=1e-3)


# --------------------------------------------------------------------------
# Numerics of the fixed-step integrators
# --------------------------------------------------------------------------

def passive_plant():
    """The plant alone, its torque and contact force external inputs (0),
    disturbed from rest at the circle's centre pose; no payload, damping
    or friction. Returns the compiled diagram, the start and the joint
    modes (rad/s) with their energies (J) by the independent arm model."""
    from reference_dynamics import ReferenceArm
    from flexforce.blocks.plant import MOTOR_INERTIA, PlantParams
    from flexforce.blocks.reference import CircleParams
    params = PlantParams(payload_mass=0.0)
    diagram = ct.interconnect(
        [flexible_joint_plant(params)], inplist=["plant.tau", "plant.f"],
        inputs=signals("tau") + signals("f"), outlist=["plant.q"],
        outputs=signals("q"), name="passive_plant", check_unused=False)
    q0 = inverse_kinematics(CircleParams().centre)
    offset = np.array([1e-3, -1e-3, 2e-3])
    x0 = np.concatenate([q0, np.zeros(3),
                         static_motor_angles(q0, params=params) + offset,
                         np.zeros(3)])
    # Small oscillations of links and motors on the springs: [K -K; -K K]
    # z = w^2 diag(M, B) z, started from z = (0, offset) at rest.
    stiffness = np.diag(JOINT_STIFFNESS)
    inertia = scipy.linalg.block_diag(ReferenceArm(PUMA560).mass_matrix(q0),
                                      np.diag(MOTOR_INERTIA))
    squared, shapes = scipy.linalg.eigh(
        np.block([[stiffness, -stiffness], [-stiffness, stiffness]]), inertia)
    amplitudes = shapes.T @ inertia @ np.concatenate([np.zeros(3), offset])
    frequencies = np.sqrt(squared.clip(min=0.0))
    return (compile_diagram(diagram), params, x0, frequencies,
            0.5 * squared.clip(min=0.0) * amplitudes ** 2)


@pytest.mark.parametrize("method, dt, duration", [
    ("rk4", 1e-4, 0.2), ("rk4", 5e-5, 0.2), ("euler", 1e-5, 0.05)])
def test_passive_plant_energy_drifts_as_the_method_damps_each_mode(
        method, dt, duration):
    """RK4 multiplies a mode of frequency w by |R(i w dt)| < 1 a step
    (an energy loss of O(dt^5) per unit time), forward Euler by
    |1 + i w dt| > 1: the engine's energy drift is the sum over the joint
    modes of E_k (|R|^(2 N) - 1)."""
    from flexforce.blocks.plant import plant_energy
    compiled, params, x0, frequencies, energies = passive_plant()
    steps = round(duration / dt)
    result = compiled.simulate(duration, dt=dt, x0=x0, method=method,
                               log_every=steps)
    assert result.finished.all()
    energy = plant_energy(0.0, result.states[0], params)
    z = 1j * frequencies * dt
    factor = (1 + z + z ** 2 / 2 + z ** 3 / 6 + z ** 4 / 24
              if method == "rk4" else 1 + z)
    predicted = np.sum(energies * (np.abs(factor) ** (2 * steps) - 1.0))
    assert abs(predicted) > 1e-6 * energies.sum()
    assert energy[1] - energy[0] == pytest.approx(predicted, rel=0.05)


def test_passive_plant_diverges_beyond_rk4s_limit_of_its_fastest_mode():
    """RK4's region meets the imaginary axis at |w dt| = 2 sqrt(2)."""
    compiled, params, x0, frequencies, _ = passive_plant()
    limit = 2.0 * np.sqrt(2.0) / frequencies.max()
    assert compiled.rk4_stability(x0).dt_limit == pytest.approx(limit,
                                                                rel=1e-2)
    from flexforce.blocks.plant import plant_energy
    steps = 80
    inside = compiled.simulate(steps * 0.9 * limit, dt=0.9 * limit, x0=x0,
                               log_every=steps)
    assert inside.finished.all()
    energy = plant_energy(0.0, inside.states[0], params)
    assert energy[1] < energy[0]
    outside = compiled.simulate(steps * 1.2 * limit, dt=1.2 * limit, x0=x0,
                                log_every=steps)
    assert outside.status == ["stopped"]
    assert "exceeds the bound 1e+06" in outside.reasons[0]


def test_sampled_linear_loop_is_control_c2d_euler(linear):
    """With the oscillator sampled, the loop through the (continuous,
    feedthrough) gains is python-control's forward-Euler discretisation
    of the closed loop, its output held between samples."""
    _, compiled = linear
    x0, r, dt, every = np.array([0.3, -1.0]), 0.7, 1e-3, 5
    period, samples = every * dt, 60
    result = compiled.simulate(samples * period, dt=dt, x0=x0,
                               inputs={"r": r},
                               sample_periods={"osc": period})
    k = 4.0 * 0.5
    loop = ct.ss([[0.0, 1.0], [-3.0 ** 2 - k, -2 * 0.2 * 3.0]],
                 [[0.0], [k]], [[1.0, 0.0], [0.0, 1.0], [-2.0 * k, 0.0]],
                 [[0.0], [0.0], [2.0 * k]])
    discrete = ct.c2d(loop, period, method="euler")
    expected = ct.forced_response(discrete, np.arange(samples + 1) * period,
                                  r, X0=x0).outputs.T
    held = np.repeat(expected, every, axis=0)[:samples * every + 1]
    np.testing.assert_allclose(result.outputs[0], held, rtol=1e-12,
                               atol=1e-12)


def test_t0_is_the_time_the_blocks_see(pid_wall):
    """A run from t0 = 10 ms, started from the state at 10 ms of a run
    from 0, continues it (the reference ramps up over 50 ms)."""
    _, compiled, x0 = pid_wall
    whole = compiled.simulate(0.02, x0=x0, log_every=10)
    middle = whole.states[0][10]
    rest = compiled.simulate(0.01, x0=middle, t0=0.01, log_every=10)
    np.testing.assert_allclose(rest.time, whole.time[10:], rtol=1e-12)
    np.testing.assert_allclose(rest.outputs[0], whole.outputs[0][10:],
                               rtol=1e-9, atol=1e-9)
    from_zero = compiled.simulate(0.01, x0=middle, log_every=10)
    assert np.abs(from_zero.outputs[0] - whole.outputs[0][10:]).max() > 1e-6


def test_both_engines_log_up_to_the_last_log_instant_of_the_horizon(linear):
    """107 steps logged every 10: the log ends at step 100, and the grid
    of the python-control path ends there too."""
    from flexforce.analysis.simulate import time_grid
    _, compiled = linear
    for horizon in (0.0107, 0.011, 0.0105):
        result = compiled.simulate(horizon, dt=1e-4, log_every=10)
        grid = time_grid(horizon, 1e3)
        np.testing.assert_allclose(result.time, grid, rtol=1e-12)
        assert grid[-1] <= horizon * (1 + 1e-9)
    assert time_grid(0.0107, 1e3)[-1] == pytest.approx(0.010)
    assert time_grid(0.011, 1e3)[-1] == pytest.approx(0.011)
