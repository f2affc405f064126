"""The one list of methods: every name has its fit function, and every list the code shows is read from it."""

import click
import pytest

from magcal import methods
from magcal.fit import DATA_FITS, METHODS, UnknownMethodError, check_method


def test_every_method_has_its_fit_function_in_the_registry_order():
    assert list(DATA_FITS) == list(methods.FITTED_NAMES)   # most general first: auto's order
    assert list(METHODS) == list(methods.METHOD_NAMES)
    assert methods.METHOD_NAMES[0] == "auto" and set(methods.PAPER_ORDER) == set(methods.FITTED_NAMES)
    for name in methods.FITTED_NAMES:
        assert DATA_FITS[name].__module__ == f"magcal.fit.{name}"


def test_the_commands_offer_the_registry_s_names():
    from magcal.cli_calibrate import COMMAND as calibrate
    from magcal.cli_offline import fit

    for command in (fit, calibrate):
        option = next(p for p in command.params if p.name == "method")
        assert isinstance(option.type, click.Choice) and tuple(option.type.choices) == methods.METHOD_NAMES


def test_an_unknown_name_is_refused_with_the_names_to_choose_from():
    with pytest.raises(UnknownMethodError, match="choose one of auto, conventional, linear"):
        check_method("magic")


def test_the_assumptions_table_has_a_row_per_method():
    table = methods.assumptions_table().splitlines()
    assert len(table) == 2 + len(methods.METHOD_NAMES)
    assert all(any(row.startswith(f"| {name} |") for row in table) for name in methods.METHOD_NAMES)


def test_plain_iron_methods_are_what_a_board_without_deviation_terms_can_hold():
    assert methods.PLAIN_IRON_NAMES == ("joint", "ellipsoid", "conventional")
    assert methods.PLANAR_NAMES == ("sinusoidal", "linear", "conventional")
