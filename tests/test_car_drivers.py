"""The drivers of the fleet (tinydrive.car.drivers): the registry, DAgger's beta per collection, and which
cars the expert drives on a given generator."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tinydrive.car.drive import ExpertDrive, FleetDrive, drive_for
from tinydrive.car.drivers import (DRIVERS, DaggerDriver, ExpertDriver, StudentDriver, driver, who_drove)
from tinydrive.errors import ConfigError
from tinydrive.loop.imitation import LoopConfig
from tinydrive.sim.world import VectorWorld
from tinydrive.states import STATES


def _straight(lines):
    logits = np.zeros((len(lines), len(STATES)), dtype=np.int8)
    logits[:, STATES.index("Straight")] = 100
    return logits


def test_the_registry_names_every_driver_and_an_unknown_name_or_setting_is_refused_with_the_choices():
    assert list(DRIVERS) == ["expert", "student", "dagger"]
    for name, cls in DRIVERS.items():
        made = driver(name)
        assert isinstance(made, cls) and made.name == name
    with pytest.raises(ConfigError, match="driver 'robot': expected one of expert, student, dagger"):
        driver("robot")
    with pytest.raises(ConfigError, match="driver 'dagger': unknown setting 'betta': expected one of beta"):
        driver("dagger", betta=0.5)
    with pytest.raises(ConfigError, match=r"DaggerDriver\.beta = 1\.5: expected a probability from 0 to 1"):
        driver("dagger", beta=1.5)
    # a setting of another driver is not the expert's: one configuration names them all
    assert driver("expert", beta=0.3) == ExpertDriver()
    assert driver("dagger", beta=0.3) == DaggerDriver(0.3)


@pytest.mark.parametrize("beta", [0.0, 0.3, 0.5, 0.9, 1.0])
def test_daggers_share_at_the_kth_collection_is_beta_to_the_k_as_the_loop_always_computed_it(beta):
    dagger = DaggerDriver(beta)
    for k in range(1, 8):
        assert dagger.beta_at(k) == beta ** k  # bit for bit: what loop.json recorded before the driver objects
    assert all(ExpertDriver().beta_at(k) == 1.0 and StudentDriver().beta_at(k) == 0.0 for k in range(1, 8))


def test_the_loop_config_resolves_its_driver_once_and_records_the_same_names():
    config = LoopConfig(driver="dagger", dagger_beta=0.4)
    assert config.driver_policy == DaggerDriver(0.4)
    assert config.to_json()["driver"] == "dagger" and "driver_policy" not in config.to_json()
    assert replace(config, driver="student").driver_policy == StudentDriver()
    assert LoopConfig().driver_policy == ExpertDriver() and not LoopConfig().driver_policy.needs_student
    with pytest.raises(ConfigError, match="dagger_beta = -0.1: expected a probability from 0 to 1"):
        LoopConfig(driver="student", dagger_beta=-0.1)


def test_the_expert_drives_the_cars_whose_draw_falls_below_the_collections_share():
    draws = np.random.default_rng(7).random(12)
    for collection in (1, 2, 3):
        mask = DaggerDriver(0.6).expert_cars(np.random.default_rng(7), 12, collection)
        assert np.array_equal(mask, draws < 0.6 ** collection)
    assert ExpertDriver().expert_cars(np.random.default_rng(7), 12, 1).all()
    assert not StudentDriver().expert_cars(np.random.default_rng(7), 12, 1).any()
    # every driver draws one number per car: the generator stands at the same place whoever drove
    for made in (ExpertDriver(), StudentDriver(), DaggerDriver(0.5)):
        rng = np.random.default_rng(7)
        made.expert_cars(rng, 12, 2)
        assert rng.random() == np.random.default_rng(7).random(13)[-1]


def test_a_fleet_takes_the_expert_cars_from_its_driver_on_its_own_seeded_generator():
    drive = FleetDrive(VectorWorld(6, seed=1), _straight, DaggerDriver(0.5), collection=2, seed=11)
    rng = np.random.default_rng(11)
    step = drive.reset()
    for _ in range(5):
        assert np.array_equal(step.expert_drives, rng.random(6) < 0.25)
        step = drive.step()
    assert drive.beta == 0.25
    with pytest.raises(ConfigError, match="collection = 0: expected an integer from 1"):
        FleetDrive(VectorWorld(1, seed=1), _straight, DaggerDriver(0.5), collection=0)


def test_the_drive_a_driver_needs_is_the_expert_alone_unless_the_student_drives():
    world = VectorWorld(2, seed=0)
    assert type(drive_for(ExpertDriver(), world, _straight)) is ExpertDrive
    for made in (StudentDriver(), DaggerDriver(0.5)):
        assert isinstance(drive_for(made, world, _straight), FleetDrive)


def test_who_drove_names_the_expert_where_it_drove_and_everywhere_when_no_mask_was_drawn():
    assert who_drove(np.array([True, False, True]), 3).tolist() == ["expert", "student", "expert"]
    assert who_drove(None, 2).tolist() == ["expert", "expert"]
