"""What the block factories say about parameters they cannot take."""

import dataclasses

import numpy as np
import pytest

from flexforce.analysis import linear_blocks
from flexforce.blocks import (baselines, environment, force_pi, fuzzy, idm,
                              ikm, observer, plant, reference, sensors,
                              super_twisting)

# Each factory, the params class it takes, and one of that class's fields.
FACTORIES = [
    (baselines.sliding_mode, baselines.SlidingModeParams),
    (baselines.motor_pd, baselines.MotorPDParams),
    (environment.wall, environment.WallParams),
    (force_pi.force_pi, force_pi.ForcePIParams),
    (fuzzy.switching, fuzzy.SwitchingParams),
    (idm.idm, idm.IDMParams),
    (ikm.ikm, ikm.IKMParams),
    (observer.high_gain_observer, observer.ObserverParams),
    (plant.flexible_joint_plant, plant.PlantParams),
    (reference.circle, reference.CircleParams),
    (sensors.encoder, sensors.EncoderParams),
    (sensors.rate_sensor, sensors.RateNoiseParams),
    (sensors.force_sensor, sensors.ForceSensorParams),
    (sensors.torque_limiter, sensors.TorqueLimitParams),
    (super_twisting.super_twisting, super_twisting.SuperTwistingParams),
    (linear_blocks.static_reference, linear_blocks.StaticReferenceParams),
    (linear_blocks.linear_controller, linear_blocks.LinearControllerParams),
    (linear_blocks.linear_switching, linear_blocks.LinearSwitchingParams),
    (linear_blocks.open_force_filter, linear_blocks.OpenFilterParams),
]


def ids(case):
    return case[0].__name__


@pytest.mark.parametrize("case", FACTORIES, ids=ids)
def test_an_unknown_override_is_named_with_the_fields(case):
    factory, params_class = case
    field = dataclasses.fields(params_class)[0].name
    typo = field + "_"
    with pytest.raises(ValueError) as raised:
        factory(**{typo: 1.0})
    message = str(raised.value)
    assert message.startswith(f"{typo}: not a field of "
                              f"{params_class.__name__}")
    assert f"did you mean ['{field}'" in message
    for name in (f.name for f in dataclasses.fields(params_class)):
        assert name in message.split("its fields are ")[1]


@pytest.mark.parametrize("case", FACTORIES, ids=ids)
def test_params_of_another_type_are_refused(case):
    factory, params_class = case
    with pytest.raises(ValueError, match=f"^params: must be a "
                                         f"{params_class.__name__}, got 3$"):
        factory(params=3)


def test_overrides_change_only_the_fields_they_name():
    default = plant.PlantParams()
    changed = plant.PlantParams.replaced(default, payload_mass=0.0)
    assert changed.payload_mass == 0.0
    assert changed.payload_time == default.payload_time
    assert (changed.joint_stiffness == default.joint_stiffness).all()
    assert plant.PlantParams.replaced().payload_time == default.payload_time


@pytest.mark.parametrize("params_class, field, key", [
    (ikm.IKMParams, "right", "ikm_right"),
    (ikm.IKMParams, "elbow_up", "ikm_elbow_up"),
    (observer.ObserverParams, "saturate", "obs_saturate"),
])
@pytest.mark.parametrize("value", [1, 0, 1.0, "yes", None])
def test_a_flag_takes_true_or_false_only(params_class, field, key, value):
    with pytest.raises(ValueError, match=rf"^{key}: must be True or False, "
                                         rf"got {value!r}$"):
        params_class(**{field: value})
    assert getattr(params_class(**{field: np.bool_(False)}), field) is False


@pytest.mark.parametrize("value", [True, [True, False, True], np.bool_(1)])
def test_a_flag_is_not_a_number(value):
    with pytest.raises(ValueError, match=r"^plant_joint_damping: must be a "
                                         r"number or a list of 3 numbers"):
        plant.PlantParams(joint_damping=value)


def test_params_compare_field_by_field():
    # dataclass's own __eq__ would compare the array fields with ==, and
    # numpy refuses the truth value of the result.
    assert plant.PlantParams() == plant.PlantParams()
    assert plant.PlantParams() != plant.PlantParams(
        joint_stiffness=(7.61e5, 7.16e5, 2.0e5))
    assert plant.PlantParams() != plant.PlantParams(payload_mass=1.0)
    assert super_twisting.SuperTwistingParams() != \
        linear_blocks.LinearControllerParams()
    assert plant.PlantParams() != "plant"


def test_scenarios_with_equal_blocks_are_equal():
    from flexforce.diagrams.scenario import default_scenario
    base = default_scenario()
    same = base.replace(stc=super_twisting.SuperTwistingParams())
    other = base.replace(stc=super_twisting.SuperTwistingParams(alpha=500.0))
    assert base.stc is not same.stc
    assert base == same
    assert base != other
