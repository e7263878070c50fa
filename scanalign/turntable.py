"""The turntable prior: consecutive views of a turntable are related by one and the same step.

A fixed camera looking at an object turned by equal angles about a fixed axis sees every
pair (k, k + 1) related by the same rigid transform T_step = C Rot(theta) C^-1. When most
pairs of a sequence agree on one step, that step is detected here and used to re-register
the pairs that disagree with it: a wrong pose that passed its verdict (a symmetric flip,
a 180-degree loop edge) is replaced by the pose ICP finds from the step, and a pair that
failed gets the step as a start. A step of 360 / n degrees in a sequence of n views has
one more vote, the full turn it completes. A hand-held sweep has no common step, so
nothing happens.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from scanalign.geometry.transforms import rotation_angle_deg


@dataclass(frozen=True)
class TurntableOptions:
    """When steps agree, and which pairs are registered again from the common step.

    agree_deg, agree_shift (fraction of the object size): two steps agree when their
    rotations differ by less than agree_deg and their translations by less than
    agree_shift; min_support: votes needed at the least (the agreeing steps, itself
    included, and the full turn's), and at least as many as half of the pairs; also the
    agreeing pairs a step needs to overrule a pair that passed its verdict; trust_deg:
    the least width of the window about the common step (see `CommonStep.window_deg`).
    """

    agree_deg: float = 5.0
    agree_shift: float = 0.05
    min_support: int = 2
    trust_deg: float = 1.0


def step_difference(T_a: np.ndarray, T_b: np.ndarray, size: float) -> tuple[float, float]:
    """(rotation difference in degrees, translation difference as a fraction of `size`)
    of two (4, 4) step poses."""
    angle = rotation_angle_deg(T_a[:3, :3] @ T_b[:3, :3].T)
    shift = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])) / size
    return angle, shift


@dataclass(frozen=True)
class CommonStep:
    """The step of a turntable: T (4, 4) T_next_from_prev, agreed by `support` pairs
    whose rotations differ from it by `spread_deg` (the median); full_turn: the full
    turn it completes voted for it too."""

    T: np.ndarray
    support: int
    spread_deg: float
    full_turn: bool = False

    def describe(self) -> str:
        """Who backs the step, for messages."""
        pairs = f"{self.support} pair{'s' if self.support != 1 else ''}"
        return f"the turntable step of {pairs}" + (" and the full turn" if self.full_turn else "")

    def overrules(self, options: TurntableOptions) -> bool:
        """Whether the step may replace poses that passed their verdict: only when
        `min_support` pairs back it; the full turn's vote alone repairs failed pairs."""
        return self.support >= options.min_support

    def window_deg(self, options: TurntableOptions) -> float:
        """Poses within this of T are the step (as far as the supporting pairs vary)."""
        return max(options.trust_deg, 3.0 * self.spread_deg)

    def contains(self, T: np.ndarray, size: float, options: TurntableOptions) -> bool:
        angle, shift = step_difference(T, self.T, size)
        return angle <= self.window_deg(options) and shift < options.agree_shift

    def angle_deg(self) -> float:
        return rotation_angle_deg(self.T[:3, :3])

    def turn_deg(self, T: np.ndarray) -> float:
        """The twist (degrees, in [-180, 180)) of the (4, 4) pose T's rotation about the
        step's axis (its swing-twist decomposition), positive the way the step turns:
        -45 for a 45-degree step taken backwards, whatever T turns about other axes."""
        axis = Rotation.from_matrix(self.T[:3, :3]).as_rotvec()
        axis /= max(float(np.linalg.norm(axis)), 1e-12)
        x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
        twist = 2.0 * np.degrees(np.arctan2(np.dot([x, y, z], axis), w))
        return float((twist + 180.0) % 360.0 - 180.0)  # the quaternion's sign: +-360 apart

    def is_one_step(self, T: np.ndarray) -> bool:
        """Whether the (4, 4) pose T turns about the axis by about one step forward
        (between half a step and one and a half)."""
        return 0.5 < self.turn_deg(T) / self.angle_deg() < 1.5

    def whole_steps_off_deg(self, T: np.ndarray) -> float:
        """How far (degrees) the (4, 4) pose T's rotation is from the nearest whole
        number of steps, backwards or forwards: what any two views of one turntable
        are apart, in whatever order they come. For a step with an axis (`has_axis`):
        a step of a few degrees would make hundreds of whole numbers to try."""
        if self.angle_deg() < 1.0:
            raise ValueError(f"a step of {self.angle_deg():.2g} degrees has no whole numbers to measure by")
        steps = int(np.ceil(180.0 / self.angle_deg()))
        R_step = self.T[:3, :3]
        return min(rotation_angle_deg(T[:3, :3] @ np.linalg.matrix_power(R_step, m).T)
                   for m in range(-steps, steps + 1))

    def has_axis(self, options: TurntableOptions) -> bool:
        """Whether the step's rotation axis is well defined: not for a step of a few
        degrees (noise sets the axis) nor one near 180 degrees (either sense of the
        axis turns by about as much)."""
        return options.agree_deg < self.angle_deg() < 180.0 - options.agree_deg


def common_step(steps: Sequence[np.ndarray], size: float,
                options: TurntableOptions | None = None,
                turn_votes: Sequence[bool] | None = None,
                out_of: int | None = None) -> CommonStep | None:
    """The step most of `steps` agree on, or None when there is none.

    steps: the (4, 4) T_next_from_prev of the pairs (right or wrong); the answer is the
    one that agrees with the most others (the medoid), if at least `min_support` and at
    least half of all steps agree with it. Wrong poses rarely agree with each other, so
    the majority is the turntable's step. turn_votes[i]: step i turns as one step of a
    full turn (see `turns_once`; a wrong pose rarely turns by just that much), which
    gives the group of steps agreeing with it one more vote. out_of: the pairs the
    majority is counted over, when only some of them may vote (default: the steps).
    """
    options = options or TurntableOptions()
    if len(steps) < 2:
        return None
    turn_votes = turn_votes if turn_votes is not None else [False] * len(steps)
    # agree[i]: (index, rotation difference) of the steps that agree with step i
    agree = [[(j, angle) for j, (angle, shift) in
              enumerate(step_difference(T, other, size) for other in steps)
              if angle < options.agree_deg and shift < options.agree_shift] for T in steps]
    full_turn = [any(turn_votes[j] for j, _ in group) for group in agree]
    votes = [len(group) + turn for group, turn in zip(agree, full_turn, strict=True)]
    # Most votes, then most pairs (the full turn's vote breaks no tie against a pair);
    # among equals the one closest to its supporters (the medoid).
    best = min(range(len(steps)),
               key=lambda i: (-votes[i], -len(agree[i]), sum(a for _, a in agree[i])))
    if votes[best] < max(options.min_support, math.ceil((out_of or len(steps)) / 2)):
        return None
    # The median, so that one supporter a few degrees off does not widen the window.
    spread = float(np.median([a for _, a in agree[best]]))
    return CommonStep(np.asarray(steps[best], dtype=np.float64), len(agree[best]), spread,
                      full_turn[best])


def turns_once(T: np.ndarray, n_views: int, options: TurntableOptions) -> bool:
    """Whether the (4, 4) step turns by 360 / n_views degrees (within agree_deg): the
    step of a turntable that comes round once in n_views views."""
    return abs(rotation_angle_deg(T[:3, :3]) - 360.0 / n_views) < options.agree_deg


def is_full_turn(step: CommonStep, n_views: int, options: TurntableOptions) -> bool:
    """Whether n_views repetitions of the step come back to the start (within the
    agreement tolerance, growing with the square root of the count), so that
    last -> first is one more step."""
    turned = np.linalg.matrix_power(step.T[:3, :3], n_views)
    return rotation_angle_deg(turned) < options.agree_deg * n_views ** 0.5
