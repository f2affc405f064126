"""Heading of a whole recording with a saved Calibration: gyro, accelerometer and calibrated magnetometer fused.

Why not the accelerometer's tilt and the magnetometer alone: a hand that moves the board accelerates it, so the
accelerometer's tilt is off by many degrees, and with a steep field (dip ~70°) every degree of tilt error is up
to ~2.6 degrees of heading error. The gyroscope gets orientation *changes* right over seconds; the accelerometer
and magnetometer get the *absolute* orientation right on average. This module is an offline, acausal
drift-correction filter built on that split (the idea behind VQF's low-pass filtering in an almost-inertial
frame, here as a random-walk Kalman smoother):

1. Integrate the bias-corrected gyro into quaternions q_g(t): body -> "gyro frame", a frame that is fixed in
   space except for the slow drift of the gyro. Quaternions, not Euler angles: the board may point straight up
   or down (pitch ±90°), where ZYX Euler angles are singular, and nothing here needs angles until the end.
2. Rotate every accelerometer sample into the gyro frame. Gravity is a constant vector there, up to the drift;
   hand accelerations are brief and average out. A random-walk Kalman smoother (forward filter plus RTS pass)
   over the whole recording gives the up direction in the gyro frame at every sample. Samples whose |f| is far
   from gravity, or taken during fast turns (centripetal acceleration), get less weight or none.
3. Rotate every calibrated magnetometer sample (deviation curve applied) into the gyro frame and smooth it the
   same way: that is magnetic north in the gyro frame. The local field's strength and dip are learned from the
   recording (`reference_field`: the calibration's saved values only where the recording agrees with them; a
   new steady field is taken up after a few seconds of turning). A reading that differs from it is not thrown
   away but weighted by a disturbance model: the deviation seen in strength and dip stands for an equal unseen
   one that turns the heading, lasting about a second (`disturbance_margin_s`), so a disturbed stretch of
   readings counts as a few uncertain readings and the gyro carries the heading through it; only readings whose
   deviation could turn the heading by more than 30° are dropped. The calibration's residual error, which
   depends on the orientation, is a second state of the smoother that changes as the board turns
   (`smooth_with_orientation_error`): a still board's readings then pin the gyro's drift but are not averaged
   as if they were independent. Through a disturbance the smoother bridges from both sides.
4. Build north-east-down in the gyro frame from up and north (TRIAD), and the body attitude in NED at every
   sample from it and q_g(t). Heading, roll and pitch follow.

Three refinements run before step 4. The magnetometer's lag behind the gyro (BROAD: ~10 ms) is measured on the
recording and undone by turning each reading with the gyro (`estimate_mag_delay`). A body-fixed offset that the
calibration does not know (a magnet attached, a stale hard iron) is found from the turns and taken out before
step 3 (`body_offset`: runs by optimal partitioning, an offset only where a Bayes factor says the readings show
one; a still board gives none, a turn about one axis none along it, a room's disturbance none). And after a
first pass, the residual gyro bias and scale error are solved from how gravity and north drift in the gyro
frame (`gyro_correction`, a linear least-squares problem, damped and repeated), and steps 1-3 run again with the
corrected gyro: through a long disturbance the gyro carries the heading, so its errors are what is left. No
still period is needed for this; a still period only sets the starting bias. The readings' errors there last
about a second (hand accelerations, the calibration's orientation-dependent error, residual lag), so a second of
readings counts as one piece of evidence against the scale error's 2 % prior; counted reading by reading they
outweighed it a hundredfold and fast turns were read as gyro scale errors of 5-20 %.

Assumptions, in short: the gyro's residual bias and scale error are constant over the recording; the
undisturbed field is fixed in space and changes only in steps (a new place); disturbances are brief compared
with the recording or show in the field's strength or dip; a change of the board's own offset is a step that
then holds while the board turns; hand accelerations average out over seconds.

The modules: `settings` (the noise levels, gates and their reasons; the returned track), `frames` (rotations),
`body_field` (the calibrated field in the body frame), `lag`, `body_offset` (the offset the calibration does
not know), `reference_field` (learning the local field),
`smoother`, `fusion` (steps 1-3 for one gyro signal), `gyro_refinement`, `filter` (`track_heading`, step 4).
Everything is vectorised numpy except the smoothers' scalar variance recursions and the walk through candidate
fields; the sequential state recursions and the gyro integration are doubling scans (`smoother.linear_scan`).

A "2d" calibration (the paper's planar methods) is only valid while the board is near level: its magnetometer
samples are used only while the tilt is small, as a horizontal direction.
"""

from magcal.heading.filter import headings_for, track_heading
from magcal.heading.frames import integrate_gyro, rotation_matrices
from magcal.heading.lag import estimate_mag_delay
from magcal.heading.settings import HeadingSettings, HeadingTrack

__all__ = ["HeadingSettings", "HeadingTrack", "estimate_mag_delay", "headings_for", "integrate_gyro",
           "rotation_matrices", "track_heading"]
