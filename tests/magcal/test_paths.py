"""Where magcal keeps its own files by default: the platform's per-user data folder."""

import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import magcal
from magcal.paths import default_backup_dir

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the XDG variables are Linux's")


@linux_only
def test_backups_go_under_xdg_data_home(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_backup_dir() == tmp_path / "magcal" / "backups"


@linux_only
def test_without_xdg_data_home_backups_go_under_the_home_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("XDG_DATA_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert default_backup_dir() == Path(tmp_path) / ".local" / "share" / "magcal" / "backups"


def test_the_version_is_the_installed_distribution_s():
    assert magcal.__version__ == version(magcal.DISTRIBUTION) != "0+unknown"


@linux_only
def test_flash_without_a_backup_dir_backs_up_into_the_user_data_folder(monkeypatch, tmp_path):
    from click.testing import CliRunner

    from magcal.cli import cli
    from tests.magcal.test_writeback import cal_a

    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    cal_a().save(tmp_path / "a.json")
    result = CliRunner().invoke(cli, ["flash", str(tmp_path / "a.json"), "sim://", "--yes"], prog_name="magcal")
    assert result.exit_code == 0, result.output
    backups = list((tmp_path / "data" / "magcal" / "backups").glob("backup-*.json"))
    assert len(backups) == 1
