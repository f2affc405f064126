"""The guided calibration (`magcal calibrate DEVICE`): a UI-independent state machine and the session around it.

    from magcal.session import GuidedSession, SessionOptions, virtual_hand_for
    session = GuidedSession(board, SessionOptions(out_dir="runs", yes=True), listener=view.show,
                            hand=virtual_hand_for(board))
    result = session.run()

- events:     the dataclasses a session emits (Identified, Prompt, Progress, Warning, StepDone, Retry, FitDone, Failed)
- stillness:  is the board still; gyro bias, gravity and noise of a still spell
- coverage:   the ring of 36 ten-degree sectors a turn fills in
- follower:   the live attitude (the incremental EKF, turn rate, tilt), for the turn and the verify step
- turn_watch: one circle's ring and its too-fast and too-tilted counts
- capture:    the attempt's samples, in increasing time and in chunks, and as a Recording
- fit_step:   the attempt fitted once by every method (magcal.fit.session_fit), and the table of methods
- machine:    CalibrationMachine, steps hold still -> turn -> hold still -> fit, with quality gates and retries
- runner:     GuidedSession: identify, the machine, confirm, write-back, verify, and the files it keeps
- hand:       the virtual-hand hook that acts the prompts out on a sim:// board
"""

from magcal.session.events import (STEPS, Failed, FitDone, Identified, Progress, Prompt, Retry, StepDone, Warning,
                                   step_number)
from magcal.session.hand import SimulatedHand, virtual_hand_for
from magcal.session.machine import CalibrationMachine, SessionSettings
from magcal.session.runner import GuidedSession, SessionOptions, SessionResult

__all__ = ["STEPS", "CalibrationMachine", "Failed", "FitDone", "GuidedSession", "Identified", "Progress", "Prompt",
           "Retry", "SessionOptions", "SessionResult", "SessionSettings", "SimulatedHand", "StepDone", "Warning",
           "step_number", "virtual_hand_for"]
