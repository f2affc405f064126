"""The seeded interruption campaign, a few runs (bench/interruptions.py runs 50 per case by hand): the real CLI
in a subprocess, stopped by real signals in the middle of its write, against the C emulator, the MotionCal fake
and the ArduPilot vehicle fake. Each board must end with exactly its old or its new calibration, or be repaired
by the next run from the journal; every backup named exists; every exit code is in the README's table."""

import pytest

from tests.magcal.interruption_campaign import Campaign

# (board, signals): the vehicle, the one board that is written value by value, gets the most
CASES = [("ardupilot", ("SIGTERM", "SIGKILL")), ("emulator", ("SIGKILL",)), ("motioncal", ("SIGHUP",))]
WINDOW_S = {"ardupilot": 1.0, "emulator": 0.3, "motioncal": 1.5}   # the first part of each board's write


@pytest.mark.slow
@pytest.mark.parametrize("device, signals", CASES, ids=[c[0] for c in CASES])
def test_a_signal_in_the_write_leaves_old_or_new_or_a_repairable_journal(device, signals, tmp_path, request):
    if device == "emulator":
        binary = request.getfixturevalue("emulator")
    else:
        binary = None
        if device == "ardupilot":
            pytest.importorskip("pymavlink")
    campaign = Campaign(work=tmp_path, emulator_binary=binary)
    try:
        outcomes = campaign.run(device, signals=signals, runs=1, seed=7, window=WINDOW_S[device])
    finally:
        campaign.close()
    for o in outcomes:
        assert o.ok, (o.signal, o.delay_s, o.exit_code, o.state, o.problems)
        assert o.state in ("old", "new", "repaired")
