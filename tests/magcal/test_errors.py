"""magcal's error family: one translation of the lower layers' failures, and maths that raise no CLI error."""

import errno

import pytest
import serial

from devices import errors as dev
from firmware_protocol.errors import BadLengthError
from magcal.calibration import CalibrationError
from magcal.ekf import AttitudeInputError
from magcal.errors import (BoardError, InputDataError, MagcalError, RecordingError, UsageError, device_errors,
                           device_failure_message)
from magcal.exit_codes import ExitCode
from magcal.fit.common import FitInputError


def translated(exc: BaseException) -> MagcalError:
    with pytest.raises(MagcalError) as info, device_errors():
        raise exc
    assert info.value.__cause__ is exc  # --debug still shows where it came from
    return info.value


def test_the_devices_layer_and_magcal_do_not_share_an_error_name():
    assert BoardError.__name__ != dev.DeviceError.__name__
    assert not issubclass(BoardError, dev.DeviceError) and not issubclass(dev.DeviceError, MagcalError)


@pytest.mark.parametrize("raised", [dev.DeviceError("No answer from the board."), dev.DeviceTimeout("late."),
                                    dev.DeviceDisconnected("gone."), dev.BoardRejected("refused.", code=7)])
def test_a_devices_error_becomes_a_board_error_with_its_message(raised):
    error = translated(raised)
    assert type(error) is BoardError and error.exit_code == ExitCode.DEVICE and str(error) == str(raised)


def test_a_malformed_address_is_the_users_to_fix():
    error = translated(dev.AddressError("Unknown scheme 'foo://'."))
    assert type(error) is UsageError and error.exit_code == ExitCode.USAGE and str(error) == "Unknown scheme 'foo://'."


def test_protocol_and_transport_failures_become_board_errors_saying_what_failed():
    protocol = translated(BadLengthError("a record must be 92 bytes"))
    assert type(protocol) is BoardError and str(protocol) == (
        "The board sent a message magcal cannot decode (a record must be 92 bytes).")
    pulled = translated(OSError(errno.EIO, "Input/output error"))
    assert type(pulled) is BoardError and "connection to the board failed (Input/output error)" in str(pulled)
    pyserial = translated(serial.SerialException("device reports readiness to read but returned no data"))
    assert type(pyserial) is BoardError and "returned no data" in str(pyserial)
    assert device_failure_message(dev.DeviceTimeout("No answer.")) == "No answer."


def test_other_exceptions_pass_through_untouched():
    with pytest.raises(KeyError), device_errors():
        raise KeyError("a bug stays a bug")
    with pytest.raises(KeyboardInterrupt), device_errors():
        raise KeyboardInterrupt


@pytest.mark.parametrize("error", [AttitudeInputError, FitInputError, CalibrationError, RecordingError])
def test_bad_input_data_is_a_value_error_with_the_usage_code_not_a_cli_error(error):
    assert issubclass(error, InputDataError) and issubclass(error, ValueError)
    assert not issubclass(error, UsageError) and error.exit_code == ExitCode.USAGE
