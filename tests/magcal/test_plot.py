"""`magcal plot` and magcal.plot: the PNG is written and readable, its numbers are the fits' numbers, and bad input
(no matplotlib, a broken recording or calibration, an unknown method) gives one sentence and exit code 2."""

import json
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from magcal.angles import wrap_180
from magcal.errors import UsageError
from magcal.fit import fit
from magcal.plot import DPI, FIGURE_SIZE_IN, PlotUnavailableError, plot_recording, save_session_plot
from magcal.recording import Recording, write_recording
from magcal.simulation import simulated_recording

matplotlib_image = pytest.importorskip("matplotlib.image")
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def place_b():
    return simulated_recording(place="B", seed=2)


@pytest.fixture(scope="module")
def place_b_file(tmp_path_factory, place_b):
    path = tmp_path_factory.mktemp("plot") / "place_b.csv"
    write_recording(path, place_b)
    return path


@pytest.fixture
def run_plot():
    """Run `magcal plot ARGS` through magcal's own group (which turns errors into exit codes)."""
    from magcal.cli import cli

    def run(*args):
        return CliRunner().invoke(cli, ["plot", *map(str, args)], prog_name="magcal")

    return run


def without_truth(rec: Recording) -> Recording:
    return Recording(rec.t, rec.accel, rec.gyro, rec.mag, {}, dict(rec.metadata), rec.source)


def rms(x):
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


def assert_figure_png(path):
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    image = matplotlib_image.imread(path)
    width, height = (round(v * DPI) for v in FIGURE_SIZE_IN)
    assert image.shape[:2] == (height, width)
    # Something was drawn: far from a blank page, and the corrected field's red and joint's blue are there.
    rgb = image[..., :3]
    assert np.mean(rgb.min(axis=2) < 0.9) > 0.05
    red = (rgb[..., 0] > 0.7) & (rgb[..., 1] < 0.3) & (rgb[..., 2] < 0.3)
    assert red[:, : width // 3].sum() > 500  # panel (a)'s corrected circle
    return image


def test_figure_is_written_with_the_fits_numbers(place_b, tmp_path):
    path = tmp_path / "b.png"
    report = plot_recording(place_b, path)
    assert_figure_png(path)
    assert report.path == path
    assert report.methods == ["conventional", "linear", "sinusoidal", "ellipsoid", "joint"]
    assert report.gated == ["ellipsoid"]  # a flat turn leaves the ellipsoid fit under-determined: forced, labelled
    assert report.reference == "heading_true"
    rows = place_b.has_mag
    truth = place_b.extra["heading_true"][rows]
    raw = np.degrees(np.arctan2(-place_b.mag[rows, 1], place_b.mag[rows, 0]))
    assert report.rms_deg["raw"] == pytest.approx(rms(wrap_180(raw - truth)), rel=1e-9)
    for method in ("linear", "joint"):
        expected = rms(wrap_180(fit(place_b, method).heading - truth))
        assert report.rms_deg[method] == pytest.approx(expected, rel=1e-9)
        assert report.rms_deg[method] < report.rms_deg["raw"]


def test_without_truth_errors_are_against_the_gyro_line(place_b, tmp_path):
    rec = without_truth(place_b)
    report = plot_recording(rec, tmp_path / "gyro.png", methods=["joint", "conventional"])
    assert report.reference == "gyro"
    joint = fit(rec, "joint")
    assert report.rms_deg["joint"] == pytest.approx(rms(wrap_180(joint.heading - joint.gyro_heading)), rel=1e-9)
    # conventional has no gyro line of its own: its heading is lined up with the gyro by the best start heading,
    # so its error has (circular) mean zero and is below the raw azimuth's.
    assert 0 < report.rms_deg["conventional"] < report.rms_deg["raw"]


def test_given_calibration_is_drawn_and_scored(place_b, tmp_path):
    cal = fit(place_b, "sinusoidal").calibration
    report = plot_recording(place_b, tmp_path / "cal.png", calibration=cal, methods=["linear"])
    truth = place_b.extra["heading_true"][place_b.has_mag]
    expected = rms(wrap_180(cal.heading(place_b.mag[place_b.has_mag]) - truth))
    assert report.rms_deg["calibration"] == pytest.approx(expected, rel=1e-9)
    assert set(report.rms_deg) == {"raw", "linear", "calibration"}


def test_session_plot_takes_fitted_results(place_b, tmp_path):
    results = {"joint": fit(place_b, "joint"), "linear": fit(place_b, "linear")}
    path = tmp_path / "session.png"
    report = save_session_plot(place_b, results, path)
    assert_figure_png(path)
    assert report.methods == ["joint", "linear"] and report.gated == []
    other = simulated_recording(place="B", seed=3, still_s=1.0)  # a different number of readings
    with pytest.raises(UsageError, match="magnetometer readings"):
        save_session_plot(other, results, tmp_path / "wrong.png")
    with pytest.raises(UsageError, match="at least one"):
        save_session_plot(place_b, {}, tmp_path / "empty.png")


def test_cli_writes_the_figure_and_reports(run_plot, place_b_file, tmp_path):
    path = tmp_path / "cli.png"
    result = run_plot(place_b_file, "-o", path, "--methods", "linear,joint", "--methods", "auto", "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.output)
    assert summary["methods"] == ["linear", "joint", "auto"]
    assert summary["error_reference"] == "heading_true"
    assert summary["rms_error_deg"]["joint"] < summary["rms_error_deg"]["raw"]
    assert_figure_png(path)


def test_cli_with_a_calibration_file(run_plot, place_b_file, place_b, tmp_path):
    cal_path = tmp_path / "cal.json"
    fit(place_b, "conventional").calibration.save(cal_path)
    result = run_plot(place_b_file, "--calibration", cal_path, "-o", tmp_path / "c.png", "--methods", "linear")
    assert result.exit_code == 0, result.output
    assert "calibration" in result.output and (tmp_path / "c.png").exists()


def test_missing_matplotlib_is_a_usage_error(monkeypatch, place_b, place_b_file, run_plot, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(PlotUnavailableError, match=r"pip install 'magcal-board\[plot\]'"):
        plot_recording(place_b, tmp_path / "x.png")
    result = run_plot(place_b_file, "-o", tmp_path / "x.png")
    assert result.exit_code == 2
    assert "pip install 'magcal-board[plot]'" in result.stderr
    assert not (tmp_path / "x.png").exists()


def test_bad_recording_is_exit_2(run_plot, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,ax,ay,az,gx,gy,gz,mx,my\n0,0,0,-9.81,0,0,0,20,0\n")
    result = run_plot(bad, "-o", tmp_path / "bad.png")
    assert result.exit_code == 2
    assert "missing required column(s) mz" in result.stderr
    result = run_plot(tmp_path / "absent.csv", "-o", tmp_path / "absent.png")
    assert result.exit_code == 2 and "no such file" in result.stderr
    assert not (tmp_path / "bad.png").exists()


def test_bad_calibration_or_method_is_exit_2(run_plot, place_b_file, tmp_path):
    broken = tmp_path / "broken.json"
    broken.write_text('{"format_version": 1, "method": ')
    result = run_plot(place_b_file, "-c", broken, "-o", tmp_path / "x.png")
    assert result.exit_code == 2 and "broken or truncated" in result.stderr
    result = run_plot(place_b_file, "-o", tmp_path / "x.png", "--methods", "linear,magic")
    assert result.exit_code == 2 and "magic" in result.stderr


def test_unwritable_output_is_a_usage_error(place_b, tmp_path):
    with pytest.raises(UsageError, match="Cannot write .*x.png: the folder .* does not exist"):
        plot_recording(place_b, tmp_path / "no" / "such" / "dir" / "x.png", methods=["linear"])
