"""``midspan inspect`` on what a user may hand it: the same file twice, two boxes' files whose
sample times coincide."""
import json
import shutil

import numpy as np
import pytest

from firmware_host.cli import main
from firmware_host.cli.inspect import gaps
from tests.firmware_host.sim_recording import simulated_recording

pytestmark = pytest.mark.xdist_group("cli-inspect")

NS = 1_000_000_000


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    return simulated_recording(tmp_path_factory.mktemp("rec"), "paper", 20)


def test_gaps_of_times_that_repeat_are_counted_on_the_steps_between_them():
    # two boxes' samples on one grid: every other step is 0, and the median step was 0
    # (a division by zero, then an OverflowError out of the command)
    t = np.repeat(np.arange(100) * 10_000_000, 2)
    t = np.delete(t, [100, 101, 102, 103])  # a gap of 3 periods at 0.5 s
    g = gaps(t)
    assert g["count"] == 1 and g["missing_samples"] == 2 and g["nominal_period_s"] == pytest.approx(0.01)
    assert g["duplicated"] == 98
    assert gaps(np.zeros(5, np.int64))["count"] == 0


def test_two_boxes_recordings_of_the_same_time_are_inspected_not_a_traceback(recording, tmp_path, capsys):
    folder = tmp_path / "two boxes"
    folder.mkdir()
    shutil.copy(recording, folder / "box-a.mcap")
    shutil.copy(recording, folder / "box-b.mcap")
    assert main(["inspect", str(recording), "--json"]) == 0
    one = json.loads(capsys.readouterr().out)
    assert main(["inspect", str(folder), "--json"]) == 0, capsys.readouterr().err
    r = json.loads(capsys.readouterr().out)
    assert one["accel_gaps"]["duplicated"] == 0
    assert r["accel_gaps"]["duplicated"] == one["topics"]["/imu/accel"]["samples"]
    assert {k: r["accel_gaps"][k] for k in ("count", "missing_samples")} == \
        {k: one["accel_gaps"][k] for k in ("count", "missing_samples")}
    assert r["frequencies_hz"] == one["frequencies_hz"]  # each time once: the one file's spectra
    assert main(["inspect", str(folder)]) == 0
    assert "duplicated sample times" in capsys.readouterr().out


@pytest.mark.parametrize("cutoff", ["1e-12", "1e-4", "50"])
def test_a_cutoff_outside_the_mode_bands_range_is_refused_as_an_argument(recording, cutoff, capsys):
    # '--cutoff-hz 1e-12' ended in numpy's LinAlgError (Singular matrix) from the high-pass
    # of the mode identification: the option took any positive number
    assert main(["inspect", str(recording), "--cutoff-hz", cutoff]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--cutoff-hz" in err and "0.001..10 Hz" in err, err


def test_a_damping_below_what_the_record_resolves_is_shown_as_that_bound():
    from firmware_host.cli.inspect import _mode_text

    line = {"freq_hz": 1.72, "damping_ratio": 3e-6, "damping_floor": 0.00194}
    assert _mode_text(line) == "1.720 (< 0.19 %)"
    assert _mode_text({**line, "damping_ratio": 0.0123}) == "1.720 (1.2 %)"
    assert _mode_text({"freq_hz": 1.72, "damping_ratio": None, "damping_floor": 0.00194}) == "1.720"
