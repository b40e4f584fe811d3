"""The hybrid force/position diagram of the paper's Figures 1, 3 and 4.

::

    reference --p_d..ddddp_d--> ikm --q_d..--> idm --theta_d..--> controller --tau--> plant
        |  F_d                   ^ dx..          ^ F_d              ^  ^   |S          | p, v
        v                        |               |                  |  |   v           v
      force <-------F--------- wall <---------- plant        q_hat  | sgn sign       wall
                                                                    |
                                      observer <--theta, dtheta, tau, f

Outer loop: the wall's force F and the task's F_d feed the force PI, whose
correction dx shifts the desired path along the wall normal. Inner loop:
the IKM gives q_d and its derivatives, the IDM the desired motor angles,
the super-twisting controller drives the motors with the switching
function of the ``sign`` block and the high-gain observer's link estimate.

Blocks are wired by signal name (python-control's implicit interconnection),
so any block can be swapped for another NonlinearIOSystem with the same
signal names; the builder checks that every input has exactly one source.
"""

from __future__ import annotations

import control as ct

from flexforce.blocks.environment import wall
from flexforce.blocks.force_pi import force_pi
from flexforce.blocks.fuzzy import switching
from flexforce.blocks.idm import idm
from flexforce.blocks.ikm import ikm
from flexforce.blocks.observer import high_gain_observer
from flexforce.blocks.params import whole_steps
from flexforce.blocks.plant import flexible_joint_plant
from flexforce.blocks.reference import circle, circle_points
from flexforce.blocks.sensors import (encoder, encoder_resolution,
                                      force_sensor, rate_sensor,
                                      torque_limiter)
from flexforce.blocks.super_twisting import super_twisting

from .scenario import default_scenario

__all__ = ["paper_blocks", "hybrid_force_position", "diagram_params",
           "check_wiring", "realism_blocks", "WiringError", "OUTER_LOOP",
           "INNER_LOOP"]

OUTER_LOOP = ("reference", "wall", "force")
"""Blocks of the outer (force) loop, Figures 1 and 3."""

INNER_LOOP = ("ikm", "idm", "observer", "sign", "controller", "plant")
"""Blocks of the inner (position) loop, Figure 4."""


class WiringError(ValueError):
    """A diagram whose signals do not connect one to one."""


def paper_blocks(scenario=None):
    """Create the blocks of the paper's diagram from a scenario.

    Parameters
    ----------
    scenario : Scenario, optional
        The paper's task by default.

    Returns
    -------
    dict
        Block name to NonlinearIOSystem, in the order of the loops.

    Raises
    ------
    ValueError
        If the desired path leaves the workspace or passes too near a
        singularity (checked here, never during a simulation).
    """
    scenario = scenario or default_scenario()
    params = scenario.block_params()
    ikm_params = params["ikm"]
    idm_block = idm(params["idm"])
    # The IDM's force feed-forward is wired by name: F_d or the measured F.
    feedforward = "F_d" if scenario.task.feedforward == "desired" else "F"
    idm_block.update_names(inputs=[feedforward if name == "F_ff" else name
                                   for name in idm_block.input_labels])
    return {
        "reference": circle(params["reference"]),
        "wall": wall(params["wall"]),
        "force": force_pi(params["force"]),
        "ikm": ikm(ikm_params, path=circle_points(params["reference"])),
        "idm": idm_block,
        "observer": high_gain_observer(params["observer"]),
        "sign": switching(params["sign"]),
        "controller": super_twisting(params["controller"]),
        "plant": flexible_joint_plant(params["plant"]),
    }


def check_wiring(blocks):
    """Check that every input of every block has exactly one source.

    And that no two blocks take the same params key: the diagram's params
    are one flat dict, so one value would silently serve both.

    Parameters
    ----------
    blocks : iterable of NonlinearIOSystem

    Raises
    ------
    WiringError
        Naming each input that matches no output, or more than one, and
        each params key that several blocks take.
    """
    blocks = list(blocks)
    names = [b.name for b in blocks]
    duplicated = sorted({n for n in names if names.count(n) > 1})
    if duplicated:
        raise WiringError(f"several blocks are named {', '.join(duplicated)};"
                          f" block names must be unique")
    sources = {}
    for block in blocks:
        for label in block.output_labels:
            sources.setdefault(label, []).append(block.name)
    problems = []
    for block in blocks:
        for label in block.input_labels:
            found = [s for s in sources.get(label, []) if s != block.name]
            if not found:
                problems.append(f"input '{block.name}.{label}' matches no "
                                f"output of any block")
            elif len(found) > 1:
                problems.append(f"input '{block.name}.{label}' has several "
                                f"sources: {', '.join(found)}")
    owners = {}
    for block in blocks:
        for key in getattr(block, "params", None) or {}:
            owners.setdefault(key, []).append(block.name)
    problems += [f"params key {key!r} is taken by several blocks: "
                 f"{', '.join(names)} (give one of them another prefix)"
                 for key, names in owners.items() if len(names) > 1]
    if problems:
        raise WiringError("; ".join(problems))


def _rename(block, kind, old, new):
    labels = block.input_labels if kind == "inputs" else block.output_labels
    block.update_names(**{kind: [
        new + label[len(old):] if label.split("[")[0] == old else label
        for label in labels]})


def realism_blocks(blocks, scenario):
    """Wire in the sensors and actuators of ``scenario.realism``.

    Each model takes over a signal's name: the producer's output is renamed
    ``<name>_true`` (``<name>_cmd`` for the controller's torque) and the
    model publishes the original name, so its consumers read the
    measurement. Diagram outputs ``theta_true``, ``dtheta_true``,
    ``F_true``, ``f_true`` and ``tau_cmd`` keep the true values. For a
    digital controller the ``controller`` and ``sign`` blocks get the
    attribute ``sample_period`` (T_s, s), by which the compiled engine
    samples them with a zero-order hold; the sign's S' filter then steps
    as ``xi <- xi + (w_c T_s) (S - xi)``, stable for ``w_c T_s < 2``.

    Parameters
    ----------
    blocks : dict
        Block name to system, as :func:`paper_blocks` returns them; the
        plant, wall and controller are renamed in place.
    scenario : Scenario

    Returns
    -------
    list of KernelSystem
        The blocks to add to the diagram.

    Raises
    ------
    ValueError
        If the controller's sample period is not a whole number of the
        engine's steps ``solver.dt``, or a sampled block refuses the period
        (:meth:`~flexforce.blocks.params.BlockParams.check_sampled`: the
        S' filter with ``fuzzy_derivative_bandwidth / controller_rate >=
        2``).
    """
    realism = scenario.realism
    extra = []
    if realism.encoder_counts > 0:
        _rename(blocks["plant"], "outputs", "theta", "theta_true")
        extra.append(encoder(resolution=encoder_resolution(
            realism.encoder_counts, realism.gear_ratio)))
    noise = dict(period=realism.noise_period, seed=realism.seed)
    if realism.rate_noise.any():
        _rename(blocks["plant"], "outputs", "dtheta", "dtheta_true")
        extra.append(rate_sensor(std=realism.rate_noise, **noise))
    if realism.force_noise.any():
        for kind, owner, name in (("outputs", "wall", "F"),
                                  ("outputs", "wall", "f"),
                                  ("inputs", "plant", "f")):
            _rename(blocks[owner], kind, name, name + "_true")
        extra.append(force_sensor(std=realism.force_noise,
                                  normal=scenario.wall.normal, **noise))
    if realism.torque_limit.any():
        _rename(blocks["controller"], "outputs", "tau", "tau_cmd")
        extra.append(torque_limiter(torque_limit=realism.torque_limit))
    if realism.digital:
        period = 1.0 / realism.controller_rate
        if not whole_steps(period, scenario.solver.dt):
            raise ValueError(
                f"realism.controller_rate: {realism.controller_rate:g} Hz "
                f"holds the controller for {period:.6g} s, which is not a "
                f"whole number of steps solver.dt = {scenario.solver.dt:g} s")
        for name in ("controller", "sign"):
            block_params = getattr(blocks[name], "block_params", None)
            if block_params is not None:
                try:
                    block_params.check_sampled(period)
                except ValueError as error:
                    raise ValueError(
                        f"controller.{name}.{error} (realism.controller_rate "
                        f"= {realism.controller_rate:g} Hz)") from None
            blocks[name].sample_period = period
    return extra


def diagram_params(scenario, replace=None, add=()):
    """The diagram's params: the scenario's, but a replacement block's own.

    Parameters
    ----------
    scenario : Scenario
    replace : dict, optional
        Block name to the system that takes its place.
    add : iterable of NonlinearIOSystem, optional
        Extra blocks.

    Returns
    -------
    dict
        :meth:`~flexforce.diagrams.scenario.Scenario.flat_params`, updated
        with the ``params`` of the replacement and extra blocks: every key
        a block of the diagram takes, each at the value the block runs
        with (python-control lets a diagram's params override its
        blocks').
    """
    params = scenario.flat_params()
    for block in [*(replace or {}).values(), *add]:
        params.update(getattr(block, "params", {}))
    return params


def hybrid_force_position(scenario=None, replace=None, add=(),
                          name="hybrid_force_position"):
    """Build the paper's outer/inner loop diagram.

    Parameters
    ----------
    scenario : Scenario, optional
        Parameters of every block; the paper's task by default.
    replace : dict, optional
        Block name (``"controller"``, ``"observer"``, ``"sign"``, ...) to a
        NonlinearIOSystem with the same signal names that takes its place.
        A copy of it does, named as the replaced block (and, with the
        scenario's realism settings, with signals renamed and a sample
        period set), so the block passed in can serve several diagrams.
        Its own params keep their values: they take the place of the
        scenario's values of the same keys in the diagram's params, so
        ``super_twisting(alpha=300)`` runs with alpha = 300.
    add : iterable of NonlinearIOSystem, optional
        Extra blocks (e.g. a sensor model of your own; the scenario's
        ``[realism]`` table adds its encoders, noisy sensors and torque
        limits itself, see :func:`realism_blocks`). Their outputs must not
        clash with existing ones: rename the producer's output with
        ``block.update_names(outputs=...)`` and let the sensor publish the
        original name.
    name : str, optional
        The diagram's name.

    Returns
    -------
    control.InterconnectedSystem
        No external inputs; the outputs are every block's outputs (q,
        theta, q_d, theta_d, q_hat, p, p_d, F, F_d, tau, S, dx, ...).
        ``diagram.connection_table(show_names=True)`` prints the wiring.

    Raises
    ------
    WiringError
        If a block's input matches no output or more than one, or a name
        in `replace` is not a block of the diagram.
    """
    scenario = scenario or default_scenario()
    blocks = paper_blocks(scenario)
    add = list(add)
    for block_name, block in (replace or {}).items():
        if block_name not in blocks:
            raise WiringError(f"replace: no block named {block_name!r}; "
                              f"blocks are {', '.join(blocks)}")
        if not isinstance(block, ct.InputOutputSystem):
            raise WiringError(f"replace[{block_name!r}]: must be a "
                              f"NonlinearIOSystem, got {block!r}")
        blocks[block_name] = block.copy(name=block_name)
    systems = list(blocks.values()) + realism_blocks(blocks, scenario) + add
    check_wiring(systems)
    outputs = []
    for system in systems:
        outputs += [label for label in system.output_labels
                    if label not in outputs]
    diagram = ct.interconnect(systems, inplist=[], outlist=outputs,
                              outputs=outputs, name=name,
                              params=diagram_params(scenario, replace, add))
    return diagram
