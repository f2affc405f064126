"""Where magcal keeps files of its own when the user names no place: the platform's per-user data folder."""

from pathlib import Path

import platformdirs

APP_NAME = "magcal"


def default_backup_dir() -> Path:
    """The folder for backups of a board's calibration: platformdirs' user data path (on Linux
    $XDG_DATA_HOME/magcal/backups, else ~/.local/share/magcal/backups; the platform's own place elsewhere)."""
    return platformdirs.user_data_path(APP_NAME, appauthor=False) / "backups"
