"""The hand: a board held in front of a user who stands on the spot, holds still, turns and tilts.

A `HandScript` is a list of segments (`Still`, `Turn`, `Tilt`) that can be extended while running. Every
quantity is an analytic function of time (angles, their rates, position and its second derivative), so the
gyro can be computed exactly from the Euler rates and any chunk of time can be sampled on its own: sampling
[0, 10) then [10, 20) gives exactly what sampling [0, 20) gives.
"""

from dataclasses import dataclass, field

import numpy as np

from .errors import SimulationError
from .profiles import Harmonics, ramp, wiggle


@dataclass(frozen=True)
class Hand:
    """How unsteady the hand is. RMS values; all wobble is smooth (a sum of sinusoids inside a band)."""

    arm_radius_m: float = 0.3  # the board moves on a circle of this radius around the user while turning
    tilt_wobble_deg: float = 1.2  # RMS of roll and of pitch wobble (peaks reach about 3 degrees)
    yaw_wobble_deg: float = 0.4
    wobble_band_hz: tuple = (0.05, 0.8)
    sway_m: float = 0.002  # RMS hand position jitter per axis; gives the accelerometer small accelerations
    sway_band_hz: tuple = (0.3, 2.0)
    rate_variation: float = 0.25  # RMS of the turn rate's variation, relative to its mean
    rate_band_hz: tuple = (0.03, 0.2)
    ramp_s: float = 1.5  # time the user takes to speed up (and to slow down) at the ends of a turn

    def __post_init__(self):
        sizes = (self.arm_radius_m, self.tilt_wobble_deg, self.yaw_wobble_deg, self.sway_m, self.rate_variation)
        if not all(np.isfinite(v) and v >= 0 for v in sizes):
            raise SimulationError("hand radius, wobble, sway and rate variation must be non-negative numbers.")
        if not self.rate_variation < 1:
            raise SimulationError(f"rate_variation (relative to the mean rate) must be below 1, got "
                                  f"{self.rate_variation}.")
        if not (np.isfinite(self.ramp_s) and self.ramp_s > 0):
            raise SimulationError(f"ramp_s must be a positive number of seconds, got {self.ramp_s!r}.")

    @classmethod
    def steady(cls, arm_radius_m: float = 0.3) -> "Hand":
        """A perfectly steady hand: no wobble, no sway, a uniform turn rate between the ramps."""
        return cls(arm_radius_m=arm_radius_m, tilt_wobble_deg=0.0, yaw_wobble_deg=0.0, sway_m=0.0, rate_variation=0.0)


@dataclass(frozen=True)
class Still:
    """Hold the board still (apart from the hand's wobble) for a while."""

    duration_s: float

    name = "still"


@dataclass(frozen=True)
class Turn:
    """Turn on the spot by `degrees` (positive clockwise seen from above, i.e. heading increases).

    The duration is |degrees| / mean_rate_dps unless `duration_s` is given, which then wins.
    """

    degrees: float = 360.0
    mean_rate_dps: float = 20.0
    duration_s: float | None = None

    name = "turn"

    def __post_init__(self):
        if not np.isfinite(self.degrees) or self.degrees == 0:
            raise SimulationError(f"a turn needs a non-zero finite angle, got {self.degrees!r} degrees.")
        if self.duration_s is None:
            if not np.isfinite(self.mean_rate_dps) or self.mean_rate_dps <= 0:
                raise SimulationError(f"a turn's mean rate must be positive, got {self.mean_rate_dps!r} deg/s.")
            object.__setattr__(self, "duration_s", abs(self.degrees) / self.mean_rate_dps)


@dataclass(frozen=True)
class Tilt:
    """Tilt smoothly to the given roll and pitch (degrees) over `duration_s`, then stay there."""

    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    duration_s: float = 2.0

    name = "tilt"


@dataclass
class Motion:
    """The board's true motion at sample times t: ZYX Euler angles (rad, yaw unwrapped), their rates (rad/s),
    position (NED m) and acceleration (NED m/s^2)."""

    t: np.ndarray
    yaw: np.ndarray
    pitch: np.ndarray
    roll: np.ndarray
    yaw_rate: np.ndarray
    pitch_rate: np.ndarray
    roll_rate: np.ndarray
    position: np.ndarray
    acceleration: np.ndarray


@dataclass
class _Pose:
    yaw: float  # nominal yaw (without wobble), rad, unwrapped
    roll: float
    pitch: float


Segment = Still | Turn | Tilt


@dataclass
class _Placed:
    """A segment placed in time, with the nominal pose it starts from and (for a turn) its rate variation."""

    segment: Segment
    t0: float
    t1: float
    start: _Pose
    end: _Pose
    ramp_s: float = 1.5  # speed-up / slow-down time at the ends of a turn
    variation: tuple = field(default=())  # (amplitudes, omegas, phases) of the turn's rate variation, tau units

    def nominal(self, t: np.ndarray):
        """Nominal yaw, roll, pitch and their first two time derivatives at t (inside this segment)."""
        n = t.size
        zeros = np.zeros(n)
        dur = self.t1 - self.t0
        tau = (t - self.t0) / dur
        s = self.start
        if isinstance(self.segment, Turn):
            yaw, yaw_d, yaw_dd = self._turn_progress(tau, dur)
            delta = np.radians(self.segment.degrees)
            return (
                (
                    np.where(yaw >= 1.0, self.end.yaw, s.yaw + delta * yaw),  # exact end pose, as for a tilt
                    delta * yaw_d / dur,
                    delta * yaw_dd / dur**2,
                ),
                (np.full(n, s.roll), zeros, zeros),
                (np.full(n, s.pitch), zeros, zeros),
            )
        if isinstance(self.segment, Tilt):
            u, u_d, u_dd, *_ = ramp(tau, 0.5)
            done = u >= 1.0  # exactly the end pose there, so a later chunk starts from the same numbers
            roll, pitch = (
                (
                    np.where(done, end, start + (end - start) * u),
                    (end - start) * u_d / dur,
                    (end - start) * u_dd / dur**2,
                )
                for start, end in ((s.roll, self.end.roll), (s.pitch, self.end.pitch))
            )
            return (np.full(n, s.yaw), zeros, zeros), roll, pitch
        held = ((np.full(n, s.yaw), zeros, zeros), (np.full(n, s.roll), zeros, zeros),
                (np.full(n, s.pitch), zeros, zeros))
        return held

    def _turn_progress(self, tau, dur):
        """Turn progress u(tau) = ramp + e(tau) * h(tau): h is a random wiggle that makes the rate non-uniform;
        multiplying by the ramp's envelope keeps the start and end at rest."""
        u, u_d, u_dd, env, env_d, env_dd = ramp(tau, min(0.5, self.ramp_s / dur))
        h, h_d, h_dd = wiggle(tau, *self.variation)
        return u + env * h, u_d + env_d * h + env * h_d, u_dd + env_dd * h + 2 * env_d * h_d + env * h_dd


class HandScript:
    """A growing list of segments and the board motion they produce, sampled at any times within them."""

    def __init__(
        self,
        segments=(),
        *,
        seed: int = 0,
        hand: Hand = Hand(),
        start_heading_deg: float = 0.0,
        start_roll_deg: float = 0.0,
        start_pitch_deg: float = 0.0,
        user_position_m=(0.0, 0.0, 0.0),
    ):
        self.seed = int(seed)
        self.hand = hand
        self.user_position_m = np.asarray(user_position_m, dtype=float)
        hand_rng = np.random.default_rng([self.seed, 1])
        self._tilt = Harmonics(hand_rng, 2, np.radians(hand.tilt_wobble_deg), hand.wobble_band_hz)
        self._yaw = Harmonics(hand_rng, 1, np.radians(hand.yaw_wobble_deg), hand.wobble_band_hz)
        self._sway = Harmonics(hand_rng, 3, hand.sway_m, hand.sway_band_hz)
        self._pose = _Pose(np.radians(start_heading_deg), np.radians(start_roll_deg), np.radians(start_pitch_deg))
        self._placed: list[_Placed] = []
        self.extend(segments)

    @property
    def duration_s(self) -> float:
        return self._placed[-1].t1 if self._placed else 0.0

    @property
    def segments(self) -> list:
        """(name, t_start, t_end) for each segment so far."""
        return [(p.segment.name, p.t0, p.t1) for p in self._placed]

    def extend(self, segments) -> None:
        for segment in segments:
            self.append(segment)

    def append(self, segment) -> tuple:
        """Add a segment at the end of the script; returns its (name, t_start, t_end)."""
        if not isinstance(segment, (Still, Turn, Tilt)):
            raise SimulationError(f"a hand script takes Still, Turn or Tilt segments, not {type(segment).__name__}.")
        dur = float(segment.duration_s or 0.0)  # a Turn's is set in __post_init__
        if not np.isfinite(dur) or dur <= 0:
            raise SimulationError(f"a {segment.name} segment needs a positive finite duration, got {dur!r} s.")
        t0 = self.duration_s
        start = self._pose
        end = _Pose(start.yaw, start.roll, start.pitch)
        variation = ()
        if isinstance(segment, Turn):
            end.yaw = start.yaw + np.radians(segment.degrees)
            variation = self._rate_variation(len(self._placed), dur)
        elif isinstance(segment, Tilt):
            roll, pitch = np.radians(segment.roll_deg), np.radians(segment.pitch_deg)
            if abs(pitch) >= np.pi / 2 - 1e-3:
                raise SimulationError(f"pitch must stay within +-89.9 degrees, got {segment.pitch_deg!r}.")
            end.roll, end.pitch = roll, pitch
        placed = _Placed(segment, t0, t0 + dur, start, end, self.hand.ramp_s, variation)
        if variation:
            self._keep_monotonic(placed, dur)
        self._placed.append(placed)
        self._pose = end
        return placed.segment.name, placed.t0, placed.t1

    def _rate_variation(self, index: int, dur: float) -> tuple:
        """Random rate variation for the index-th segment: its own RNG, so it does not depend on chunking."""
        if self.hand.rate_variation <= 0:
            return ()
        rng = np.random.default_rng([self.seed, 2, index])
        n_terms = 6
        low, high = self.hand.rate_band_hz
        omega = 2 * np.pi * rng.uniform(low, high, n_terms) * dur  # rad per unit tau
        phase = rng.uniform(0, 2 * np.pi, n_terms)
        weights = rng.uniform(0.5, 1.0, n_terms)
        weights /= np.sqrt((weights**2).sum() / 2)
        plateau_rate = 1.0 / (1.0 - min(0.5, self.hand.ramp_s / dur))
        # The wiggle's derivative is the rate variation, in units of the plateau rate.
        amplitude = self.hand.rate_variation * plateau_rate * weights / omega
        return amplitude, omega, phase

    @staticmethod
    def _keep_monotonic(placed: _Placed, dur: float) -> None:
        """A user turning never turns backwards: shrink the rate variation until the rate stays positive."""
        tau = np.linspace(0.0, 1.0, 4001)[1:-1]
        for _ in range(30):
            _, rate, _ = placed._turn_progress(tau, dur)
            if np.all(rate > 0):
                return
            amplitude, omega, phase = placed.variation
            placed.variation = (amplitude * 0.7, omega, phase)
        placed.variation = ()

    def sample(self, t) -> Motion:
        """The true motion at times t (s), which must lie within [0, duration_s]."""
        t = np.asarray(t, dtype=float).reshape(-1)
        if t.size and (t.min() < 0 or t.max() > self.duration_s + 1e-9):
            raise SimulationError(
                f"time {t.max():.3f} s is outside the hand script (0 to {self.duration_s:.3f} s); append a segment "
                "first."
            )
        n = t.size
        nominal = [np.zeros((3, n)) for _ in range(3)]  # yaw, roll, pitch -> (value, d, dd)
        if self._placed:
            starts = np.array([p.t0 for p in self._placed])
            which = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(self._placed) - 1)
            for k in np.unique(which):
                mask = which == k
                for angle, parts in zip(nominal, self._placed[k].nominal(t[mask])):
                    for order in range(3):
                        angle[order, mask] = parts[order]
        else:
            nominal[0][0] += self._pose.yaw
            nominal[1][0] += self._pose.roll
            nominal[2][0] += self._pose.pitch
        (yaw_n, yaw_nd, yaw_ndd), roll_n, pitch_n = nominal

        tilt, tilt_d, _ = self._tilt(t)
        yaw_w, yaw_wd, _ = self._yaw(t)
        sway, _, sway_dd = self._sway(t)

        # The board sits at arm's length in front of the user; its distance follows the nominal heading.
        r = self.hand.arm_radius_m
        cos_y, sin_y = np.cos(yaw_n), np.sin(yaw_n)
        radial = np.stack([cos_y, sin_y, np.zeros(n)], axis=1)
        tangent = np.stack([-sin_y, cos_y, np.zeros(n)], axis=1)
        position = self.user_position_m + r * radial + sway
        acceleration = r * (yaw_ndd[:, None] * tangent - (yaw_nd**2)[:, None] * radial) + sway_dd
        return Motion(
            t=t,
            yaw=yaw_n + yaw_w[:, 0],
            pitch=pitch_n[0] + tilt[:, 1],
            roll=roll_n[0] + tilt[:, 0],
            yaw_rate=yaw_nd + yaw_wd[:, 0],
            pitch_rate=pitch_n[1] + tilt_d[:, 1],
            roll_rate=roll_n[1] + tilt_d[:, 0],
            position=position,
            acceleration=acceleration,
        )
