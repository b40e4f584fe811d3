"""Scenarios: every parameter of a run, from a TOML file or in Python.

A :class:`Scenario` gathers the parameters dataclasses of all blocks, the
robot, the controller's model of it, the task's horizon and the solver.
Values that several blocks share are stated once: the wall's normal and
stiffness feed the force PI, the IKM and the IDM; the controller's model
(the plant's robot and joints, scaled by ``[model]`` errors) feeds the IKM,
the IDM, the observer and the super-twisting controller.

The paper's task (design.md sections 4 and 12) is :func:`default_scenario`.
``flexforce scenario show`` prints it as TOML.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import ClassVar

from flexforce.blocks.force_pi import ForcePIParams
from flexforce.blocks.fuzzy import SwitchingParams
from flexforce.blocks.idm import IDMParams
from flexforce.blocks.ikm import IKMParams
from flexforce.blocks.observer import ObserverParams
from flexforce.blocks.params import as_vector, check_choice
from flexforce.blocks.plant import PlantParams
from flexforce.blocks.reference import CircleParams
from flexforce.blocks.robot import (PUMA560, RobotModel,
                                    check_inverse_kinematics_structure)
from flexforce.blocks.sensors import PUMA560_GEAR_RATIOS
from flexforce.blocks.super_twisting import SuperTwistingParams
from flexforce.blocks.environment import WallParams

from .toml_io import (ScenarioError, dataclass_to_table, dumps,
                      table_to_dataclass, tomllib)

__all__ = ["Scenario", "TaskSettings", "ModelSettings", "SolverSettings",
           "RealismSettings",
           "default_scenario", "load_scenario", "scenario_from_dict",
           "ScenarioError"]


@dataclasses.dataclass(frozen=True)
class TaskSettings:
    """The run as a whole.

    Parameters
    ----------
    horizon : float
        Simulated time, s, > 0.
    settling_time : float
        Start t_s of the metrics' steady windows, s (design.md sec. 11).
    feedforward : str
        Force in the IDM's feed-forward: ``"desired"`` (F_d, smooth, the
        default) or ``"measured"`` (F; theta_d' and theta_d'' then leave
        out the force's rate terms, see :mod:`flexforce.blocks.idm`).
    """

    horizon: float = 6.0
    settling_time: float = 1.0
    feedforward: str = "desired"

    def __post_init__(self):
        as_vector("horizon", self.horizon, 1, positive=True)
        as_vector("settling_time", self.settling_time, 1,
                  nonnegative=True)
        check_choice("feedforward", self.feedforward,
                     ("desired", "measured"))


@dataclasses.dataclass(frozen=True)
class ModelSettings:
    """How the controller's model differs from the true plant.

    Parameters
    ----------
    mass_error : float
        Relative error of every link mass and inertia in the model of the
        IKM, IDM, observer (e.g. 0.1: the model is 10% heavy), >= -0.99.
    stiffness_error : float
        Relative error of the modelled joint stiffness, >= -0.99.
    inertia_error : float
        Relative error of the modelled motor inertia, >= -0.99.
    """

    mass_error: float = 0.0
    stiffness_error: float = 0.0
    inertia_error: float = 0.0

    def __post_init__(self):
        for name in ("mass_error", "stiffness_error", "inertia_error"):
            as_vector(name, getattr(self, name), 1,
                      minimum=-0.99)


@dataclasses.dataclass(frozen=True)
class RealismSettings:
    """Departures from the ideal loop: digital control, sensors, actuators.

    Everything is off by default (a continuous, noise-free controller with
    unlimited torque). Model errors are in :class:`ModelSettings`, joint
    damping and friction in the plant's table.

    Parameters
    ----------
    controller_rate : float
        Sample rate of a digital controller, Hz, >= 0; 0 for a continuous
        one. The controller and the switching block are evaluated at ``t_k
        = k / rate`` and held (zero-order hold); their S' filter then
        takes forward-Euler steps ``xi <- xi + (w_c / rate) (S - xi)``: a
        backward difference when ``w_c / rate = 1``, unstable from ``w_c /
        rate = 2`` on (refused when the diagram is built). The observer
        stays continuous: a forward-Euler step of 1 ms would not hold its
        error poles (at the default G out to -1945 rad/s, and -528 +-
        1212j, outside Euler's disc). Needs the compiled
        engine, with ``solver.dt`` dividing ``1 / rate``.
    encoder_counts : float
        Counts per motor revolution of the motor encoders, >= 0 (e.g.
        65536); 0 for exact motor angles.
    gear_ratio : array_like of 3
        Gear ratios that turn counts per motor turn into link-side
        resolution ``2 pi / (counts G)``; the PUMA 560's by default.
    rate_noise : float or array_like of 3
        Standard deviation of the noise on the measured motor speeds,
        rad/s, >= 0; 0 for none.
    force_noise : float or array_like of 3
        Standard deviation of the noise on each component of the measured
        contact force, N, >= 0; 0 for none.
    noise_period : float
        The noise takes a new value every this many seconds, > 0.
    seed : int
        Seed of the noise; a run is reproduced exactly by it.
    torque_limit : float or array_like of 3
        Motor torque limit per joint, N m: all 0 (no limit, the default)
        or all > 0.
    """

    controller_rate: float = 0.0
    encoder_counts: float = 0.0
    gear_ratio: object = PUMA560_GEAR_RATIOS
    rate_noise: object = 0.0
    force_noise: object = 0.0
    noise_period: float = 1e-4
    seed: int = 0
    torque_limit: object = 0.0

    def __post_init__(self):
        for name in ("controller_rate", "encoder_counts"):
            as_vector(name, getattr(self, name), 1, nonnegative=True)
        as_vector("noise_period", self.noise_period, 1, positive=True)
        for name, bounds in (("gear_ratio", dict(positive=True)),
                             ("rate_noise", dict(nonnegative=True)),
                             ("force_noise", dict(nonnegative=True)),
                             ("torque_limit", dict(nonnegative=True))):
            object.__setattr__(self, name, as_vector(
                name, getattr(self, name), 3, **bounds))
        if self.torque_limit.any() and not self.torque_limit.all():
            raise ValueError(f"torque_limit: must be all 0 (no limit) or "
                             f"all > 0, got {self.torque_limit.tolist()}")
        seed = self.seed
        if isinstance(seed, bool) or not float(seed).is_integer() or \
                not 0 <= seed < 2 ** 53:
            raise ValueError(f"seed: must be a whole number in [0, 2**53), "
                             f"got {seed!r}")
        object.__setattr__(self, "seed", int(seed))

    @property
    def digital(self):
        """True when the controller is sampled."""
        return self.controller_rate > 0


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """How the diagram is simulated.

    Parameters
    ----------
    engine : str
        ``"compiled"`` (flexforce's fixed-step compiled engine, default) or
        ``"python-control"`` (``control.input_output_response``).
    method : str
        solve_ivp method for the python-control engine. RK45 by default:
        over the first 0.05 s of the paper's task it needed 84k evaluations
        per simulated second against LSODA's and BDF's more, and ran 1.2 to
        3.5 times faster than LSODA, BDF and Radau (the switching terms
        defeat the implicit methods' Jacobian reuse).
    rtol, atol : float
        Its tolerances.
    max_step : float
        Its largest step, s; the switching terms need a bound.
    dt : float
        Step of the compiled engine, s.
    log_rate : float
        Samples per second of the logged signals (10 kHz resolves the
        torque above 500 Hz, design.md sec. 11).
    """

    engine: str = "compiled"
    method: str = "RK45"
    rtol: float = 1e-6
    atol: float = 1e-8
    max_step: float = 1e-3
    dt: float = 1e-4
    log_rate: float = 10000.0

    def __post_init__(self):
        check_choice("engine", self.engine,
                     ("compiled", "python-control"))
        check_choice("method", self.method,
                     ("RK45", "RK23", "DOP853", "LSODA", "Radau", "BDF"))
        for name in ("rtol", "atol", "max_step", "dt", "log_rate"):
            as_vector(name, getattr(self, name), 1, positive=True)


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Every parameter of one run.

    Each field is a validated dataclass; :meth:`block_params` derives the
    parameters each block receives, with the shared values filled in.
    """

    name: str = "paper"
    task: TaskSettings = TaskSettings()
    circle: CircleParams = CircleParams()
    wall: WallParams = WallParams()
    robot: RobotModel = PUMA560
    plant: PlantParams = PlantParams()
    model: ModelSettings = ModelSettings()
    force: ForcePIParams = ForcePIParams()
    ikm: IKMParams = IKMParams()
    idm: IDMParams = IDMParams()
    observer: ObserverParams = ObserverParams()
    stc: SuperTwistingParams = SuperTwistingParams()
    sign: SwitchingParams = SwitchingParams()
    realism: RealismSettings = RealismSettings()
    solver: SolverSettings = SolverSettings()

    # Where each field lives in a TOML file, and the fields that the
    # scenario fills from shared values instead.
    TABLES: ClassVar[dict] = {
        "task": ("task", ()), "circle": ("task.circle", ()),
        "wall": ("task.wall", ()), "robot": ("robot", ()),
        "plant": ("plant", ("robot",)), "model": ("model", ()),
        "force": ("controller.force", ("env_stiffness",)),
        "ikm": ("controller.ikm", ("robot", "normal")),
        "idm": ("controller.idm", ("robot", "normal", "joint_stiffness",
                                   "gravity")),
        "observer": ("controller.observer", ("robot", "joint_stiffness",
                                             "motor_inertia", "gravity")),
        "stc": ("controller.stc", ("motor_inertia", "joint_stiffness")),
        "sign": ("controller.sign", ()),
        "realism": ("realism", ()),
        "solver": ("solver", ()),
    }

    def __post_init__(self):
        # The task starts from, and the IKM follows, the closed-form
        # inverse kinematics: say so when the file is read, naming the
        # table, rather than when the diagram is built.
        check_inverse_kinematics_structure("robot", self.robot)

    @property
    def disturbance_time(self):
        """When the payload arrives, s, or None without one."""
        if self.plant.payload_mass == 0.0:
            return None
        return self.plant.payload_time

    def model_robot(self):
        """The controller's robot model: the true one with the mass error."""
        if self.model.mass_error == 0.0:
            return self.robot
        return self.robot.scaled(1.0 + self.model.mass_error)

    def block_params(self):
        """Parameters of each block, shared values filled in.

        Returns
        -------
        dict
            Block name (``"plant"``, ``"wall"``, ``"reference"``,
            ``"force"``, ``"ikm"``, ``"idm"``, ``"observer"``,
            ``"controller"``, ``"sign"``) to its parameters dataclass.
        """
        robot = self.model_robot()
        stiffness = self.plant.joint_stiffness * (1 + self.model.stiffness_error)
        inertia = self.plant.motor_inertia * (1 + self.model.inertia_error)
        replace = dataclasses.replace
        return {
            "reference": self.circle,
            "wall": self.wall,
            "plant": replace(self.plant, robot=self.robot),
            "force": replace(self.force, env_stiffness=self.wall.stiffness),
            "ikm": replace(self.ikm, robot=robot, normal=self.wall.normal),
            "idm": replace(self.idm, robot=robot, normal=self.wall.normal,
                           joint_stiffness=stiffness,
                           gravity=self.plant.gravity),
            "observer": replace(self.observer, robot=robot,
                                joint_stiffness=stiffness,
                                motor_inertia=inertia,
                                gravity=self.plant.gravity),
            "controller": replace(self.stc, motor_inertia=inertia,
                                  joint_stiffness=stiffness),
            "sign": self.sign,
        }

    def flat_params(self):
        """All blocks' parameters as one flat python-control params dict."""
        flat = {}
        for params in self.block_params().values():
            flat.update(params.flat())
        return flat

    def to_dict(self):
        """The scenario as nested TOML tables."""
        document = {"name": self.name}
        for field, (path, skip) in self.TABLES.items():
            table = dataclass_to_table(getattr(self, field), skip)
            where = document
            parts = path.split(".")
            for part in parts[:-1]:
                where = where.setdefault(part, {})
            where.setdefault(parts[-1], {}).update(table)
        return document

    def to_toml(self):
        """The scenario as TOML text that :func:`load_scenario` reads back."""
        header = (f'# flexforce scenario "{self.name}". Units: SI (m, rad, '
                  f's, kg, N, N m).\n# Values shared by several blocks are '
                  f'set once: see Scenario.block_params.\n')
        return header + dumps(self.to_dict())

    def digest(self):
        """A short hash of the scenario's content, for caches and sweeps."""
        return hashlib.sha256(self.to_toml().encode()).hexdigest()[:16]

    def replace(self, **changes):
        """Return a copy with whole fields replaced (dataclasses.replace)."""
        return dataclasses.replace(self, **changes)

    def shortened(self, horizon):
        """Return a copy that runs for `horizon` seconds.

        The metrics' steady windows start at the task's settling time; a
        run shorter than twice it measures its second half instead, so
        that a short run (an example's smoke run) shows numbers rather
        than none.

        Parameters
        ----------
        horizon : float
            Simulated time, s.
        """
        return self.replace(task=dataclasses.replace(
            self.task, horizon=horizon,
            settling_time=min(self.task.settling_time, horizon / 2)))


def default_scenario():
    """The paper's task: design.md sections 4 and 12."""
    return Scenario()


def scenario_from_dict(document, base=None):
    """Build a scenario from nested tables (a parsed TOML file).

    Parameters
    ----------
    document : dict
    base : Scenario, optional
        Values for what `document` leaves out; the default scenario.

    Raises
    ------
    ScenarioError
        One line naming the key path: an unknown key or table, a wrong
        type, or a value out of range.
    """
    base = base or default_scenario()
    document = dict(document)
    changes = {}
    if "name" in document:
        name = document.pop("name")
        if not isinstance(name, str):
            raise ScenarioError(f"name: must be a string, got {name!r}")
        changes["name"] = name
    by_path = {path: (field, skip)
               for field, (path, skip) in Scenario.TABLES.items()}
    containers = {path.rsplit(".", 1)[0] for path in by_path if "." in path}

    def visit(table, prefix):
        for key, value in table.items():
            path = f"{prefix}.{key}" if prefix else key
            if path in by_path:
                field, skip = by_path[path]
                sub = value
                if path in containers and isinstance(value, dict):
                    sub = {k: v for k, v in value.items()
                           if f"{path}.{k}" not in by_path}
                    visit({k: v for k, v in value.items()
                           if f"{path}.{k}" in by_path}, path)
                changes[field] = table_to_dataclass(
                    getattr(base, field), sub, path, skip)
            elif path in containers and isinstance(value, dict):
                visit(value, path)
            elif path in containers:
                raise ScenarioError(f"{path}: must be a table ([{path}]), "
                                    f"got {value!r}")
            else:
                level = [p for p in set(by_path) | containers
                         if p.count(".") == path.count(".")
                         and p.startswith(prefix)]
                accepted = ", ".join(sorted(level))
                raise ScenarioError(f"{path}: unknown table or key; "
                                    f"accepted: {accepted}")

    visit(document, "")
    try:
        return dataclasses.replace(base, **changes)
    except ValueError as error:     # Scenario's own check of its tables
        raise ScenarioError(str(error)) from None


def load_scenario(path=None):
    """Read a scenario TOML file; None gives the default scenario.

    Raises
    ------
    ScenarioError
        When the file is missing, is not TOML, or does not fit.
    """
    if path is None:
        return default_scenario()
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read: {error.strerror}") from None
    except UnicodeDecodeError as error:
        raise ScenarioError(f"{path}: not a UTF-8 text file (TOML is "
                            f"UTF-8): {error.reason} at byte "
                            f"{error.start}") from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ScenarioError(f"{path}: not valid TOML: {error}") from None
    return scenario_from_dict(document)
