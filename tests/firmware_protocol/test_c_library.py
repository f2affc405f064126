"""Builds the C reference library with its strict flags and runs its host unit tests on the shared vectors."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
C_DIR = ROOT / "firmware_protocol" / "c"
VECTORS = ROOT / "firmware_protocol" / "vectors"
CC = shutil.which("cc") or shutil.which("gcc")
MAKE = shutil.which("make")

pytestmark = pytest.mark.skipif(
    CC is None or MAKE is None, reason="no C compiler (cc or gcc) or no make on PATH: the C library cannot be built"
)

CLOSING = re.compile(r"^(\d+) passed, (\d+) failed$", re.MULTILINE)


def make(build, *targets, **variables):
    args = [MAKE, "--no-print-directory", "-C", str(C_DIR), f"BUILD={build}", f"CC={CC}"]
    args += [f"{key}={value}" for key, value in variables.items()]
    return subprocess.run(args + list(targets), capture_output=True, text=True, timeout=240)


@pytest.fixture(scope="module")
def test_binary(tmp_path_factory):
    build = tmp_path_factory.mktemp("c-build")
    result = make(build, "lib", "test_bin")
    assert result.returncode == 0, f"C build failed:\n{result.stdout}\n{result.stderr}"
    return build / "test_magcal"


def run_tests(binary, frames, records):
    return subprocess.run([str(binary), str(frames), str(records)], capture_output=True, text=True, timeout=120)


@pytest.mark.slow
def test_c_unit_tests_pass_on_shared_vectors(test_binary):
    result = run_tests(test_binary, VECTORS / "frames.txt", VECTORS / "records.txt")
    closing = CLOSING.findall(result.stdout)
    assert result.returncode == 0, result.stdout + result.stderr
    assert closing, f"no closing 'N passed, N failed' line:\n{result.stdout}"
    passed, failed = map(int, closing[-1])
    assert failed == 0
    # One case per frame vector plus the fixed CRC/COBS/record/storage/board cases.
    vectors = sum(1 for line in (VECTORS / "frames.txt").read_text().splitlines() if line.startswith("vector "))
    assert passed >= vectors + 60


@pytest.mark.slow
def test_c_unit_tests_pass_under_sanitizers(tmp_path):
    """The same tests built with AddressSanitizer and UBSan: out-of-bounds and undefined behaviour abort."""
    probe = subprocess.run([CC, "-fsanitize=address,undefined", "-x", "c", "-", "-o", str(tmp_path / "probe")],
                           input="int main(void){return 0;}", capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"{CC} cannot build with -fsanitize=address,undefined here")
    flags = "-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer"
    result = make(tmp_path / "asan", "test", OPT="-O1 -g", EXTRA_CFLAGS=flags, VECTORS=VECTORS)
    assert result.returncode == 0, result.stdout + result.stderr
    assert CLOSING.findall(result.stdout)[-1][1] == "0"


def test_c_tests_fail_when_a_vector_expectation_is_wrong(test_binary, tmp_path):
    """The C test really reads the vectors: a falsified expected counter must fail."""
    lines = (VECTORS / "frames.txt").read_text().splitlines()
    index = next(i for i, line in enumerate(lines) if line.startswith("counts "))
    name = next(line.split()[1] for line in reversed(lines[:index]) if line.startswith("vector "))
    crc, framing, oversize = map(int, lines[index].split()[1:])
    lines[index] = f"counts {crc + 1} {framing} {oversize}"
    frames = tmp_path / "frames.txt"
    frames.write_text("\n".join(lines) + "\n")
    result = run_tests(test_binary, frames, VECTORS / "records.txt")
    assert result.returncode == 1
    assert f"FAIL frame vector {name}" in result.stdout
    assert CLOSING.findall(result.stdout)[-1][1] == "1"


def test_c_tests_refuse_a_missing_vector_file(test_binary, tmp_path):
    result = run_tests(test_binary, tmp_path / "absent.txt", VECTORS / "records.txt")
    assert result.returncode == 1
    assert "cannot read the file" in result.stderr


def test_library_size_report_builds_at_os(tmp_path):
    """`make size` compiles the library freestanding at -Os and prints text/data/bss per object."""
    if shutil.which("size") is None:
        pytest.skip("binutils 'size' is not installed")
    result = make(tmp_path / "b", "size")
    assert result.returncode == 0, result.stdout + result.stderr
    totals = re.findall(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\(TOTALS\)", result.stdout, re.MULTILINE)
    assert totals, result.stdout
    text, data, bss = map(int, totals[0])
    assert 1000 < text < 20000  # the whole library: a few kB of code
    assert data == 0 and bss == 0  # no mutable globals: all state lives in caller-owned structs
