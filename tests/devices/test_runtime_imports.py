"""The installed packages never import the test doubles: every runtime module loads without `tests` on the path."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Run in a fresh interpreter: this one has tests.doubles loaded already. Optional extras that are not installed
# (matplotlib, pymavlink) only skip their own modules; `__main__` modules would run the CLI.
PROBE = """
import importlib, json, pkgutil, sys
loaded, missing = [], []
for package in ("firmware_protocol", "devices", "magcal"):
    root = importlib.import_module(package)
    for info in pkgutil.walk_packages(root.__path__, package + "."):
        if info.name.endswith("__main__"):
            continue
        try:
            importlib.import_module(info.name)
        except ImportError as exc:
            missing.append(f"{info.name}: {exc}")
        else:
            loaded.append(info.name)
doubles = sorted(name for name in sys.modules if name == "tests" or name.startswith("tests."))
print(json.dumps({"loaded": loaded, "missing": missing, "doubles": doubles}))
"""


def test_no_runtime_module_imports_a_test_double():
    # The repository root is the working directory, as for a user of an editable install; tests/ is importable
    # from there, so an import of a double would succeed and show up in sys.modules.
    done = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, capture_output=True, text=True, timeout=300,
                          check=True)
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["doubles"] == [], report["doubles"]
    assert "devices.i2c.board" in report["loaded"] and "devices.simulated.board" in report["loaded"]
    assert len(report["loaded"]) > 40, report["missing"]


def test_the_doubles_are_not_in_the_runtime_packages():
    assert not (REPO / "devices" / "fakes").exists()
    assert not (REPO / "devices" / "i2c" / "fakes.py").exists()
