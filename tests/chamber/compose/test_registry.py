"""The type tables agree: every controller and driver type the config accepts is built by
exactly one entry of the composition layer, and nothing else is."""

from __future__ import annotations

from chamber.compose import control, drivers
from chamber.config import controllers as controller_sections
from chamber.config import drivers as driver_sections


def test_every_controller_type_of_the_config_has_one_builder() -> None:
    assert set(control.CONTROLLERS) == set(controller_sections.CONTROLLER_TYPES)


def test_every_driver_type_of_the_config_has_one_builder() -> None:
    assert set(drivers.DRIVERS) == set(driver_sections.DRIVER_TYPES)


def test_each_controller_entry_has_a_factory_and_a_size_estimate() -> None:
    for name, kind in control.CONTROLLERS.items():
        assert callable(kind.make), name
        assert callable(kind.size), name
