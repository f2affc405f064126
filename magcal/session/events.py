"""What a guided calibration tells its user interface. Plain dataclasses: the machine emits them, a view draws them.

Nothing in `magcal.session` prints; a terminal view, a test or a GUI subscribes to these events instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# The steps of a session, in the order the user meets them; a step's number (1-based) is its place here: 1 identify
# the board, 2 hold it still, 3 turn one circle, 4 hold it still again, 5 fit, 6 confirm, 7 write, 8 verify.
STEPS = ("identify", "hold_still", "turn", "hold_still_end", "fit", "confirm", "write", "verify")
PART_OF = {"tilted_turn": "turn"}  # a second circle, asked for when a level turn leaves the vertical undetermined
STEP_TITLES = {
    "identify": "connect and identify",
    "hold_still": "hold still",
    "turn": "turn slowly one full circle",
    "tilted_turn": "one more circle, the board tipped up on one edge",
    "hold_still_end": "hold still again",
    "fit": "fit",
    "confirm": "confirm",
    "write": "write to the board",
    "verify": "verify",
}


def step_number(step: str) -> int:
    return STEPS.index(PART_OF.get(step, step)) + 1


@dataclass
class Identified:
    """Step 1: who the board is and the calibration it holds now (None when it holds none or cannot say)."""

    name: str
    kind: str
    firmware: str
    uid: str
    sensors: tuple
    rates_hz: dict
    current: object | None  # magcal.calibration.Calibration
    step: str = "identify"


@dataclass
class Prompt:
    """Ask the user to do something. `action` is what a virtual hand does for it (hold_still, turn, verify)."""

    step: str
    action: str
    text: str
    attempt: int = 1


@dataclass
class Progress:
    """Live figures of the current step. Fields a step does not measure stay None."""

    step: str
    t: float                              # board time, s
    still_s: float | None = None          # how long the board has been still (hold-still steps)
    still_needed_s: float | None = None
    yaw_deg: float | None = None          # rotation since the turn began (continuous)
    coverage: tuple = ()                  # one bool per sector, True once a magnetometer reading fell in it
    rate_dps: float | None = None         # turn rate, deg/s
    tilt_deg: float | None = None         # angle between the board's z axis and the vertical
    mx: float | None = None               # latest raw horizontal magnetometer point, µT
    my: float | None = None
    heading_deg: float | None = None      # verify: corrected heading with the new calibration
    swept_deg: float | None = None        # turn: the span of yaw so far (max - min), which the ring's sectors show


@dataclass
class Warning:  # noqa: A001 - the event's natural name; never used as the builtin
    """Something the user should correct now (kind: moving, too_fast, too_tilted, drift, dropped, verify)."""

    step: str
    kind: str
    text: str


@dataclass
class StepDone:
    """A step finished; `summary` holds its figures (JSON-ready numbers and text)."""

    step: str
    summary: dict = field(default_factory=dict)


@dataclass
class Retry:
    """An attempt was refused (too fast, too tilted, circle incomplete, a fit gate); the turn starts again."""

    step: str
    attempt: int           # the attempt that failed
    reason: str            # what went wrong, one sentence
    guidance: str          # what to do differently, one sentence


@dataclass
class FitDone:
    """Step 5: the calibration to write, and every method's figures for the table."""

    calibration: object    # magcal.calibration.Calibration
    method: str
    reason: str
    quality: dict
    table: list            # one dict per method: method, est_heading_rms_deg, fit_residual, unit, refused
    attempt: int
    fit_result: object = None   # the magcal.fit FitResult behind it (for plots)
    step: str = "fit"
    verdict: object = None      # magcal.session.verdict.Verdict: good / acceptable / poor, with the thresholds


@dataclass
class Failed:
    """The session ends without a calibration on the board; exit_code from magcal.exit_codes (1 refused, 3 device)."""

    step: str
    message: str
    exit_code: int


@dataclass
class Remount:
    """The first still showed the board lying another way than its axis map says: from now on the board's samples
    should come through `matrix` (level body = matrix @ board body). The session applies it; the still restarts."""

    step: str
    matrix: object         # 3x3 signed permutation (numpy array)
    description: str       # "lies face down"
    text: str              # the sentence shown
