"""The virtual-hand hook: acts out the session's prompts on a `sim://` board, so a guided calibration runs unattended.

    hand = virtual_hand_for(board)       # None for a real board
    hand(Prompt("turn", "turn", "...", attempt=1))  -> board.hand.prompt("turn", degrees=360, rate_dps=24)

`turns` scripts the user's turn per attempt, to exercise the retries: e.g. [{"rate_dps": 120}, {}] turns far too
fast first and well the second time; {"roll": 25} tilts the board before turning; {"degrees": 200} stops short.
"""

from __future__ import annotations

from magcal.session.machine import TILTED_TURN_DEG

GOOD_TURN = {"degrees": 360.0, "rate_dps": 24.0}   # a full circle in 15 s: what the prompt asks for
VERIFY_TURN = {"degrees": 90.0, "rate_dps": 20.0}  # point the board at a few headings while the new one is checked


class SimulatedHand:
    """Calls `board.hand.prompt(...)` for each Prompt event (a devices.simulated VirtualHand)."""

    def __init__(self, virtual_hand, turns=None, verify_turn=VERIFY_TURN):
        self.virtual_hand = virtual_hand
        self.turns = list(turns or [])
        self.verify_turn = dict(verify_turn) if verify_turn else None
        self._tilted = False
        self.acted = []   # (action, params) of every prompt given to the virtual hand

    def __call__(self, prompt) -> None:
        if prompt.action == "hold_still":
            self._do("hold_still")
            if self._tilted and prompt.step == "hold_still_end":  # the tilted circle is done: level, then still
                self._do("level", seconds=1.0)
                self._tilted = False
        elif prompt.action == "turn":
            plan = {**GOOD_TURN, **(self.turns[prompt.attempt - 1] if prompt.attempt <= len(self.turns) else {})}
            roll, pitch = plan.pop("roll", 0.0), plan.pop("pitch", 0.0)
            if roll or pitch:
                self._do("tilt", roll=roll, pitch=pitch, seconds=1.0)
                self._tilted = True
            elif self._tilted:
                self._do("level", seconds=1.0)
                self._tilted = False
            self._do("turn", **plan)
        elif prompt.action == "tilted_turn":  # tip up on one edge and turn again
            self._do("tilt", roll=TILTED_TURN_DEG, pitch=0.0, seconds=1.5)
            self._tilted = True
            self._do("turn", **GOOD_TURN)
        elif prompt.action == "verify" and self.verify_turn:
            self._do("turn", **self.verify_turn)

    def _do(self, action, **params):
        self.acted.append((action, params))
        self.virtual_hand.prompt(action, **params)


def virtual_hand_for(board, turns=None) -> SimulatedHand | None:
    """A SimulatedHand for a board with a virtual hand (`sim://`), else None."""
    hand = board.hand
    if hand is None:
        return None
    return SimulatedHand(hand, turns)
