"""Swap in blocks of your own: a motor PD controller and a noisy sensor.

Any NonlinearIOSystem with the right signal names can take a block's place
in the paper's diagram. This example

1. replaces the super-twisting controller by a motor PD controller with
   inertia and spring feed-forward, written as a plain
   ``control.NonlinearIOSystem`` with the controller's signal names;
2. puts a sensor-noise block on the measured motor angles: the plant's
   output ``theta`` is renamed ``theta_raw`` and the sensor publishes
   ``theta = theta_raw + noise`` to the controller and the observer;
3. draws the new diagram (a .dot file, and an SVG where Graphviz is
   installed), simulates it briefly with python-control and prints the
   metrics.

    python examples/custom_block.py --horizon 0.02 --out flexforce-out/custom

Blocks that are not flexforce KernelSystems run on python-control's
``input_output_response`` (one to two minutes per simulated second on
a 2-core machine, depending on its load).
"""

import argparse
import sys
from pathlib import Path

import control as ct
import numpy as np

from flexforce.analysis.drawing import GraphvizMissing, write_diagram
from flexforce.analysis.run import scenario_metrics
from flexforce.analysis.simulate import simulate
from flexforce.blocks.params import signals
from flexforce.blocks.plant import flexible_joint_plant
from flexforce.diagrams.hybrid import hybrid_force_position
from flexforce.diagrams.scenario import default_scenario

CONTROLLER_INPUTS = ("theta", "dtheta", "theta_d", "dtheta_d", "ddtheta_d",
                     "q_hat", "sgn")


def motor_pd_controller(motor_inertia, joint_stiffness, bandwidth=100.0,
                        name="controller"):
    """A motor PD controller with inertia and spring feed-forward.

    ``tau = B theta_d'' + K (theta - q_hat) + Kp e + Kd e'`` with ``e =
    theta_d - theta``. Gravity and the wall reach the motors only through
    the joint springs (at rest ``K (theta - q) = G(q) + J^T f``), so the
    spring feed-forward ``K (theta - q_hat)``, estimated with the
    observer's link angle, is the gravity and contact feed-forward too.
    What is left for the motor is ``B e'' + Kd e' + Kp e = K (q - q_hat)``:
    with ``Kp = B w^2`` and ``Kd = 2 B w`` each joint's error is critically
    damped at the bandwidth `w`.

    Parameters
    ----------
    motor_inertia, joint_stiffness : array_like, shape (3,)
        The controller's model of B (kg m^2) and K (N m/rad).
    bandwidth : float, optional
        w, rad/s.
    name : str, optional

    Returns
    -------
    control.NonlinearIOSystem
        Static, with the super-twisting controller's inputs and outputs:
        ``tau`` and ``S = w (theta - theta_d) + (theta - theta_d)'`` (the
        switching block still computes ``sgn`` from it; this controller
        does not use it).
    """
    motor_inertia = np.asarray(motor_inertia, dtype=float)
    joint_stiffness = np.asarray(joint_stiffness, dtype=float)
    kp = motor_inertia * bandwidth ** 2
    kd = 2.0 * motor_inertia * bandwidth

    def output(t, x, u, params):
        theta, dtheta, theta_d, dtheta_d, ddtheta_d, q_hat, _ = \
            np.reshape(u, (7, 3))
        error, error_rate = theta_d - theta, dtheta_d - dtheta
        tau = (motor_inertia * ddtheta_d + joint_stiffness * (theta - q_hat)
               + kp * error + kd * error_rate)
        sliding = -(bandwidth * error + error_rate)
        return np.concatenate([tau, sliding])

    inputs = [label for signal in CONTROLLER_INPUTS
              for label in signals(signal)]
    return ct.NonlinearIOSystem(None, output, inputs=inputs,
                                outputs=signals("tau") + signals("S"),
                                name=name)


def angle_sensor_noise(std, horizon, rate=1000.0, seed=0,
                       name="theta_sensor"):
    """Motor-angle sensor: ``theta = theta_raw + noise``.

    The noise is Gaussian, drawn once from a seeded generator at `rate`
    samples per second and held between samples, so the same instant
    always sees the same value (python-control's adaptive solver evaluates
    the diagram more than once per instant).

    Parameters
    ----------
    std : float
        Standard deviation of the noise, rad.
    horizon : float
        Length of the noise table, s.
    rate : float, optional
        Noise samples per second.
    seed : int, optional
    name : str, optional

    Returns
    -------
    control.NonlinearIOSystem
        Static; inputs ``theta_raw[0..2]``, outputs ``theta[0..2]``.
    """
    samples = np.random.default_rng(seed).normal(
        0.0, std, (int(np.ceil(horizon * rate)) + 1, 3))

    def output(t, x, u, params):
        index = min(int(t * rate), len(samples) - 1)
        return np.asarray(u) + samples[index]

    return ct.NonlinearIOSystem(None, output, inputs=signals("theta_raw"),
                                outputs=signals("theta"), name=name)


def custom_diagram(scenario, horizon, noise_std, seed):
    """The paper's diagram with the PD controller and the noisy sensor."""
    params = scenario.block_params()
    model = params["controller"]
    controller = motor_pd_controller(model.motor_inertia,
                                     model.joint_stiffness)
    plant = flexible_joint_plant(params["plant"])
    plant.update_names(outputs=[
        "theta_raw" + label[len("theta"):] if label.startswith("theta[")
        else label for label in plant.output_labels])
    sensor = angle_sensor_noise(noise_std, horizon, seed=seed)
    return hybrid_force_position(
        scenario, replace={"controller": controller, "plant": plant},
        add=[sensor], name="pd_with_noisy_sensor")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizon", type=float, default=0.05,
                        help="simulated time, s (default 0.05)")
    parser.add_argument("--noise", type=float, default=2e-5,
                        help="motor-angle noise, standard deviation, rad")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", default="flexforce-out/custom_block",
                        help="output folder")
    args = parser.parse_args(argv)
    out = Path(args.out)
    scenario = default_scenario().shortened(args.horizon)
    diagram = custom_diagram(scenario, args.horizon, args.noise, args.seed)
    try:
        drawn = write_diagram(diagram, out / "diagram.svg")
        print(f"drew the diagram: {drawn.dot}, {drawn.rendered}")
    except GraphvizMissing as missing:
        print(f"drew the diagram: {out / 'diagram.dot'} ({missing})")
    print(f"simulating {args.horizon:g} s with python-control")
    result = simulate(diagram, scenario, engine="python-control",
                      progress=True)
    metrics = scenario_metrics(result, scenario)
    result.save(out, metrics)
    tracking = result.signals["theta_raw"] - result.signals["theta_d"]
    print(f"  true motor error |theta_raw - theta_d| at the end (rad): "
          f"{np.abs(tracking[-1]).round(6).tolist()}")
    for key, value in metrics.items():
        if value is not None:
            print(f"  {key:24s} {value}")
    print(f"signals and metrics.json in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
