"""Address schemes come from the `magcal.devices` entry-point group; each backend lists what it can open."""

import ast
import importlib.metadata
import sys
from pathlib import Path

import pytest

from devices import registry
from devices.board import Backend, Board, BoardInfo, Capability, Detected, Found
from devices.discovery import discover
from devices.errors import AddressError, DeviceError
from devices.registry import BUILT_IN, GROUP, available_schemes, backend, open_board

REPO = Path(__file__).resolve().parents[2]


class EchoBoard(Board):
    """The smallest third-party board: it only says who it is and hands out no samples."""

    def __init__(self, target, **options):
        self.info = BoardInfo(name=f"echo board {target}", kind="echo", capabilities=(Capability.NO_STAGING,))
        self.options = options
        self.closed_count = 0

    def identify(self):
        return self.info

    def _start_stream(self, rate_hz):
        pass

    def _stop_stream(self):
        pass

    def _read_samples(self, timeout):
        return []

    def _get_calibration(self, which):
        return None

    def set_calibration(self, record):
        raise DeviceError("The echo board keeps no calibration.")

    def commit(self):
        pass

    def revert(self):
        pass

    def _close(self):
        self.closed_count += 1


class EchoBackend(Backend):
    scheme = "echo"
    form = "echo://NAME[?loud=1]"
    options = {"loud": int}

    @classmethod
    def open(cls, target, **options):
        return EchoBoard(target, **options)

    @classmethod
    def detect_available(cls):
        return Detected([Found(kind="echo", address="echo://one", description="an echo board")], "")


sys.modules[__name__].EchoBackend = EchoBackend  # loadable by the fake entry point's "module:attribute"


@pytest.fixture
def third_party(monkeypatch):
    """An installed package declaring echo = "<this module>:EchoBackend" in the magcal.devices group."""
    entry = importlib.metadata.EntryPoint("echo", f"{__name__}:EchoBackend", GROUP)
    real = importlib.metadata.entry_points

    def entry_points(**select):
        if select.get("group") == GROUP:
            return importlib.metadata.EntryPoints([*real(group=GROUP), entry])
        return real(**select)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)


def test_a_package_adds_a_scheme_through_the_entry_point_group(third_party):
    board = open_board("echo://kitchen?loud=3")
    assert isinstance(board, EchoBoard) and board.info.name == "echo board kitchen" and board.options == {"loud": 3}
    board.close()
    board.close()
    assert board.closed_count == 1  # the base class closes once


def test_a_third_party_scheme_gets_the_option_checks_and_the_listing(third_party):
    with pytest.raises(AddressError, match=r"echo:// has no option 'quiet'; the form is echo://NAME\[\?loud=1\]"):
        open_board("echo://x?quiet=1")
    found = discover(list_ports=lambda: [], hid_module=None, i2c_paths=[])
    assert [f.address for f in found["echo"]] == ["echo://one"]


def test_an_unknown_scheme_lists_the_known_forms(third_party):
    with pytest.raises(AddressError) as info:
        open_board("nope://x")
    message = str(info.value)
    assert message.startswith("Unknown device address scheme nope:// in 'nope://x'; use one of serial://, hid://")
    assert "echo://" in message and message.endswith("or a serial port path.")


def test_without_the_third_party_package_its_scheme_is_unknown():
    assert "echo" not in available_schemes()
    with pytest.raises(AddressError, match="Unknown device address scheme echo://"):
        open_board("echo://kitchen")


def test_an_entry_point_that_does_not_load_is_a_device_error(monkeypatch):
    broken = importlib.metadata.EntryPoint("ghost", "no_such_package.board:Backend", GROUP)
    monkeypatch.setattr(importlib.metadata, "entry_points",
                        lambda **select: importlib.metadata.EntryPoints([broken]))
    with pytest.raises(DeviceError, match=r"ghost:// boards cannot be used here: no_such_package.board:Backend "
                                          r"does not load"):
        open_board("ghost://x")


def test_pyproject_declares_the_built_in_backends():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    declared = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["entry-points"][GROUP]
    assert declared == BUILT_IN
    for scheme in BUILT_IN:
        chosen = backend(scheme)
        assert issubclass(chosen, Backend) and chosen.scheme == scheme and chosen.form


def test_registry_and_replay_do_not_import_each_other():
    def imports(path):
        tree = ast.parse(path.read_text())
        return {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) and node.module} | \
            {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import) for alias in node.names}

    assert "devices.replay" not in imports(REPO / "devices" / "registry.py")
    assert "devices.registry" not in imports(REPO / "devices" / "replay.py")
    assert registry.backend("replay").__module__ == "devices.replay"
