"""The driver factory: every driver name a command accepts builds the driver it names, with one-line errors."""

from __future__ import annotations

import math

import pytest

from stage_sumo.checkpoints import BUNDLED_MODEL, load_policy_or_fail
from stage_sumo.drivers.factory import (EXPERTS, HUMAN_DRIVERS, LANE_KEEPING_DRIVER, POLICY_DRIVER, SCRIPTED_AT,
                                        SCRIPTED_DRIVERS, DriverSpec, check_driver_name, make_driver)
from stage_sumo.drivers.lane_keeping import LaneKeepingDriver
from stage_sumo.drivers.policy import PolicyDriver
from stage_sumo.drivers.recovery import ActionNoiseConfig, NoisyDriver, ShadowExpertDriver
from stage_sumo.drivers.scripted import ScriptedDriver
from stage_sumo.drivers.style import PRESET_AGGRESSIVENESS
from stage_sumo.errors import UserError


def test_scripted_names_build_scripted_drivers_at_their_aggressiveness():
    for name, aggressiveness in PRESET_AGGRESSIVENESS.items():
        driver = make_driver(DriverSpec(name))
        assert isinstance(driver, ScriptedDriver) and driver.name == name
        assert driver.aggressiveness == aggressiveness
    assert make_driver(DriverSpec("normal", aggressiveness=0.3)).aggressiveness == 0.3
    mixed = make_driver(DriverSpec("mixed"))
    assert isinstance(mixed, ScriptedDriver) and math.isnan(mixed.aggressiveness)  # drawn at reset
    at = make_driver(DriverSpec(SCRIPTED_AT, aggressiveness=0.7))
    assert isinstance(at, ScriptedDriver) and at.aggressiveness == 0.7
    assert isinstance(make_driver(DriverSpec(LANE_KEEPING_DRIVER)), LaneKeepingDriver)


def test_noise_wraps_the_scripted_driver_only_when_it_is_on():
    noisy = make_driver(DriverSpec("aggressive", noise=ActionNoiseConfig(steer_sigma=0.1)))
    assert isinstance(noisy, NoisyDriver) and isinstance(noisy.driver, ScriptedDriver)
    assert noisy.aggressiveness == PRESET_AGGRESSIVENESS["aggressive"]
    assert isinstance(make_driver(DriverSpec("aggressive", noise=ActionNoiseConfig())), ScriptedDriver)


def test_bad_names_are_one_line_user_errors():
    with pytest.raises(UserError, match=r"^unknown driver 'reckless' \(choose one of: .*lane_keeping.*policy\)$"):
        make_driver(DriverSpec("reckless"))
    with pytest.raises(UserError, match="needs an aggressiveness"):
        make_driver(DriverSpec(SCRIPTED_AT))
    with pytest.raises(UserError, match=r"^unknown driver 'wheel' \(choose one of: normal, mixed\)$"):
        check_driver_name("wheel", ("normal", "mixed"))
    assert check_driver_name("mixed", SCRIPTED_DRIVERS) == "mixed"


def test_fixed_aggressiveness_is_the_override_the_preset_or_none():
    assert DriverSpec("conservative").fixed_aggressiveness == PRESET_AGGRESSIVENESS["conservative"]
    assert DriverSpec("conservative", aggressiveness=0.4).fixed_aggressiveness == 0.4
    assert DriverSpec("mixed").fixed_aggressiveness is None
    assert DriverSpec(SCRIPTED_AT, aggressiveness=0.2).fixed_aggressiveness == 0.2
    for name in (*HUMAN_DRIVERS, LANE_KEEPING_DRIVER, POLICY_DRIVER):
        assert DriverSpec(name).fixed_aggressiveness is None, name
    assert DriverSpec(POLICY_DRIVER, expert="mixed").fixed_aggressiveness is None
    assert DriverSpec(POLICY_DRIVER, expert="aggressive").fixed_aggressiveness == PRESET_AGGRESSIVENESS["aggressive"]
    assert DriverSpec(POLICY_DRIVER, expert="aggressive", aggressiveness=0.6).fixed_aggressiveness == 0.6
    assert set(EXPERTS) == {"mixed", *PRESET_AGGRESSIVENESS}


def test_policy_drives_alone_or_with_a_shadow_expert_calibrated_by_the_policy():
    alone = make_driver(DriverSpec(POLICY_DRIVER, checkpoint=BUNDLED_MODEL, style=0.5, execute="trajectory"))
    assert isinstance(alone, PolicyDriver) and alone.style == 0.5 and alone.execute == "trajectory"
    policy = load_policy_or_fail(None)
    dagger = make_driver(DriverSpec(POLICY_DRIVER, expert="conservative"), policy=policy)
    assert isinstance(dagger, ShadowExpertDriver) and dagger.policy_driver.policy is policy
    assert dagger.fixed_aggressiveness == PRESET_AGGRESSIVENESS["conservative"]
    expected = tuple(policy.style_calibration.get("percentiles", (5.0, 95.0)))
    assert dagger.calibration_percentiles == expected
    with pytest.raises(UserError, match="unknown driver 'reckless'"):
        make_driver(DriverSpec(POLICY_DRIVER, expert="reckless"), policy=policy)


def test_a_missing_checkpoint_is_one_line(tmp_path):
    with pytest.raises(UserError) as err:
        make_driver(DriverSpec(POLICY_DRIVER, checkpoint=tmp_path / "none.pt"))
    assert "\n" not in str(err.value) and "none.pt" in str(err.value)
