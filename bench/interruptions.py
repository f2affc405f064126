"""The interruption campaign by hand: `magcal calibrate --yes` stopped by SIGINT, SIGTERM, SIGHUP and SIGKILL at
seeded random moments, against the C board emulator, the MotionCal sketch fake and the ArduPilot vehicle fake
(tests/magcal/interruption_campaign.py says how each run is made and judged).

    python bench/interruptions.py [--runs 50] [--cases emulator,motioncal,ardupilot] [--seed 0]
                                  [--signals SIGINT,SIGTERM,SIGHUP,SIGKILL] [--tree PATH] [--log FILE]

--tree runs another checkout of magcal in the subprocesses (e.g. an older commit, to compare); the judging is
this checkout's. Each run takes as long as a calibration does (the MotionCal fake streams in real time), so 50
runs per case take hours on a busy machine. Prints one line per run (JSON), then the tally per case and signal:
runs, signals sent before the session ended by itself, the board's final state (old, new, repaired from the
journal, mixed) and the runs that failed a check (a mixed board, a missing backup, an exit code outside the
README's table, a crash).
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.doubles.emulator import emulator_path  # noqa: E402
from tests.magcal.interruption_campaign import REPO, SIGNALS, Campaign, tally  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--cases", default="emulator,motioncal,ardupilot")
    parser.add_argument("--signals", default=",".join(SIGNALS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tree", type=Path, default=REPO)
    parser.add_argument("--log", type=Path, default=None)
    args = parser.parse_args()
    log_file = args.log.open("a") if args.log else None

    def log(text):
        print(text, flush=True)
        if log_file:
            log_file.write(text + "\n")
            log_file.flush()

    campaign = Campaign(tree=args.tree, emulator_binary=emulator_path(), log=log)
    outcomes = []
    started = time.monotonic()
    try:
        for name in args.cases.split(","):
            outcomes += campaign.run(name, signals=args.signals.split(","), runs=args.runs, seed=args.seed)
    finally:
        campaign.close()
    table = tally(outcomes)
    log(f"\ntree {args.tree}, {len(outcomes)} runs in {time.monotonic() - started:.0f} s")
    log(f"{'case':<22}{'runs':>5}{'sent':>6}{'old':>5}{'new':>5}{'repaired':>9}{'mixed':>6}{'failed':>7}")
    for key, row in table.items():
        log(f"{key:<22}{row['runs']:>5}{row['sent']:>6}{row['old']:>5}{row['new']:>5}{row['repaired']:>9}"
            f"{row['mixed']:>6}{row['failed']:>7}")
    for o in outcomes:
        if not o.ok:
            log(f"FAILED {o.device} {o.signal} #{o.seed} ({o.moment} +{o.delay_s} s, exit {o.exit_code}, "
                f"{o.state}): {'; '.join(o.problems)}")
    log(json.dumps({"tally": table}))


if __name__ == "__main__":
    main()
