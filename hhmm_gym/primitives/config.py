"""Settings of the primitive library."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import ClassVar

import numpy as np

from ..hmm import PRIMITIVE_MODELS
from ..hmm.factorial import MAX_JOINT_STATES
from ..saving import Saved
from ..validation import check_choice, check_fields, check_numbers


@dataclass(frozen=True)
class LibraryConfig:
    """Settings of :class:`~hhmm_gym.primitives.PrimitiveLibrary`.

    Attributes
    ----------
    segment_states : int
        States of the small left-right HMM that encodes one segment.
    primitive_states : int
        Most states of a primitive's left-right HMM, trained on its exemplars.
    state_duration : float
        Seconds of movement per primitive state: a primitive gets
        round(median exemplar length / state_duration) states, at least 2 and
        at most ``primitive_states``.
    direction_scale : float
        The primitive HMMs observe each frame's pose features and beside
        them the direction of movement: the velocity divided by its norm
        plus ``direction_speed`` x sqrt(K) (a unit vector while the body
        moves, fading out when it is still), times this many radians, so
        the pose's variance floor serves both. Posture offsets that differ
        between repetitions add to the distance between pose-only models of
        small movements, and a twist to the left and the twist back visit
        the same poses: their directions are opposite. Being a direction,
        not a speed, it does not tell fast repetitions from slow ones.
        0 = poses only (the paper's observation); at most 100 (radians, the
        limit of a pose feature).
    direction_speed : float
        rad/s per feature (RMS): the speed below which the direction fades.
    extremity_weight : float
        In (0, 1]: the primitive HMMs see the angles of the hands, wrists,
        fingers, thumbs, toes, neck and head (23 of the 59 pose columns)
        scaled by this, where the frames are the humanoid's pose features
        (:func:`~hhmm_gym.motion.features.feature_names`, with or without
        velocities; other frames are left as they are). Their share of a
        distance falls with it, and the variance floor ``min_covar`` hides
        their small offsets: these angles carry how a person holds their
        hands and head more than which movement they make (the paper's
        kinematic model had 34 joint DoFs, not 56). Generated trajectories
        come back in the original units. 1 (the default) = every angle
        counts alike; ``docs/primitives.md`` measures 0.5 and 0.25 on CMU.
    velocity_window : float
        Seconds over which the velocity is a central difference (at least
        one frame each side; one-sided at a segment's ends); at most an hour.
    min_covar : float
        Variance floor of every Gaussian, in squared feature units:
        0.06^2 (about 3.5 degrees, or 6 cm of root height), the scale at
        which a person's repetitions of one movement differ. It keeps a
        one-segment model from claiming more precision than human motion has.
        At least 1e-12 (a micro-radian squared: below it a model's log-likelihoods overflow).
    n_iter : int
        Baum-Welch iterations.
    min_exemplars : int
        Fewest similar segments that form a new primitive. A primitive also
        keeps at least this many of its own when a child forms inside it
        (fewer would be trimming outliers, not finding a new movement), so
        every primitive stays one that recognises.
    max_exemplars : int
        Segments a primitive keeps (the oldest go first): bounded memory.
    max_unknown : int
        Unknown segments the root keeps while they wait to form primitives
        (more than a primitive keeps: several unknown movements interleave there).
    tightness : float
        A cluster becomes a primitive when its average-linkage height (the
        mean distance between the two groups it joins) is below
        ``tightness`` x its members' mean distance to everything else at the
        node (the other exemplars, or an existing child if that is nearer).
    split_ratio : float
        ...and it is not made of two groups (two or more segments each) far
        apart for their size: anywhere in its dendrogram, a merge whose two
        sides are both tighter than ``split_ratio`` x the merge height marks
        two movements, not one (a bow and a twist, or a twist and its
        return). Nor is a cluster whose last merge took in one far outlier.
        Both are scale-free rules: they compare the data with itself, not
        with a constant.
    radius_scale : float
        A segment descends into a child node when its distance to the child,
        or to a primitive below it, is at most ``radius_scale`` x the largest
        distance of that primitive's own exemplars to it.
    accept_sigmas : float
        A primitive accepts a segment whose per-frame log-likelihood is at
        least the mean over its training exemplars minus ``accept_sigmas``
        standard deviations (the spread floored at ``accept_floor``).
    accept_floor : float
        Smallest spread used, in nats per frame.
    held_out_folds : int
        The mean and spread are those of held-out scores: each exemplar
        scored by a model trained without it (this many folds of
        cross-validation, from 3 exemplars on). 0 or 1: in-sample scores.
    held_out : {"refit", "downdate"}
        How a fold's model is made: ``"refit"`` trains one per fold
        (``held_out_folds`` Baum-Welch runs per retraining, from the even
        split); ``"downdate"`` re-estimates the primitive's model without the
        fold in one M-step (one E-step in all; Gaussian primitives, the others
        refit): about 4x less training, but its held-out scores sit nearer the
        in-sample ones, so acceptance is stricter and more primitives form
        (measured over the 36-setting CMU grid in ``docs/benchmarks.md``).
    retrain_every : int
        Retrain a primitive after this many new exemplars.
    min_frames : int
        Shortest segment that is encoded (shorter ones are skipped).
    still_range : float
        A segment whose every feature moves less than this (peak to peak) is
        skipped as still.
    recognition : {"distance", "likelihood"}
        Among the primitives that accept a segment, the one it is
        recognised as: the nearest by the symmetrised distance between the
        segment's own model and the primitive (``"distance"``), or the one
        with the highest likelihood (``"likelihood"``, the paper's rule). A
        primitive of a large movement (a jumping jack moves every limb)
        is broad, so it gives many segments a high likelihood; the
        distance also asks how well the segment's model explains the
        primitive's own segments.
    merge : bool
        A cluster that forms a primitive joins an existing primitive instead
        when they are the same movement, found twice
        (:meth:`PrimitiveLibrary._merge_new`).
    merge_accept : float
        In (0, 1]: the share of both primitives' segments the other accepts
        (and half of it from each side) for a merge.
    merge_existing : bool
        Also check a primitive each time it is retrained against the
        existing ones (its parent and children included), by the same rule,
        and merge the younger of a pair into the older
        (:meth:`PrimitiveLibrary.merge`; ids above it shift down, and the
        learner's upper HMM merges the two states). Off by default: on the
        synthetic scripts it removes the one duplicate primitive left (Markov
        seed 1), but over the CMU settings grid it lowered in-turn strict
        accuracy (online 0.626 to 0.559, final 0.756 to 0.691, means over 18
        settings), merging across exercises as primitives broaden.
    rerecognise : bool
        Once a primitive forms (or grows by a merge), the root's unknown
        segments it now recognises become its exemplars.
    model : {"hmm", "gmm-hmm", "fhmm"}
        The primitives' model (each segment's own small model stays a
        Gaussian HMM): a left-right HMM with one Gaussian per state
        (``"hmm"``), with a mixture of ``n_mix`` Gaussians per state
        (``"gmm-hmm"``, the paper's eq. 1-2), or a factorial HMM of
        ``n_chains`` left-right chains whose contributions add
        (``"fhmm"``, as Kulic et al. used to tell similar motions apart).
        ``scripts/eval_models.py`` measures the three.
    n_mix : int
        Gaussians per state of a ``"gmm-hmm"`` primitive.
    n_chains : int
        Chains of an ``"fhmm"`` primitive (each with the state count a
        ``"hmm"`` primitive would have; exact inference over their joint states).
    """

    _saved: ClassVar[Saved] = Saved(
        dropped={"seed"},  # a field of older files, never used
        # fields added since files were first written: the values that keep an older file's rules
        legacy={
            "recognition": "likelihood",
            "merge": False,
            "rerecognise": False,
            "merge_existing": False,
            "extremity_weight": 1.0,
        },
    )

    segment_states: int = 5
    primitive_states: int = 8
    state_duration: float = 0.3
    direction_scale: float = 0.2
    direction_speed: float = 0.05
    extremity_weight: float = 1.0
    velocity_window: float = 0.13
    min_covar: float = 0.06**2
    n_iter: int = 10
    min_exemplars: int = 3
    max_exemplars: int = 30
    max_unknown: int = 60
    tightness: float = 0.9
    split_ratio: float = 0.5
    radius_scale: float = 2.0
    accept_sigmas: float = 3.0
    accept_floor: float = 2.0
    held_out_folds: int = 5
    held_out: str = "refit"
    retrain_every: int = 5
    min_frames: int = 10
    still_range: float = 0.02
    recognition: str = "distance"
    merge: bool = True
    merge_accept: float = 0.5
    rerecognise: bool = True
    merge_existing: bool = False
    model: str = "hmm"
    n_mix: int = 2
    n_chains: int = 2

    def __post_init__(self) -> None:
        check_fields(
            self, flags=("merge", "rerecognise", "merge_existing"), texts=("recognition", "model", "held_out")
        )
        check_numbers(self, ("held_out_folds", "min_frames"), 0, integer=True)
        if self.still_range < 0:
            raise ValueError(f"LibraryConfig.still_range must be >= 0, got {self.still_range}")
        if not self.min_covar >= 1e-12:
            raise ValueError(f"LibraryConfig.min_covar must be >= 1e-12, got {self.min_covar}")
        check_numbers(
            self,
            (
                "segment_states",
                "primitive_states",
                "n_iter",
                "retrain_every",
                "max_exemplars",
                "max_unknown",
                "n_mix",
                "n_chains",
            ),
            1,
            integer=True,
        )
        if not isinstance(self.min_exemplars, (int, np.integer)) or self.min_exemplars < 2:
            raise ValueError(
                f"LibraryConfig.min_exemplars must be an integer >= 2 (a primitive is what several "
                f"segments have in common), got {self.min_exemplars!r}"
            )
        if min(self.max_exemplars, self.max_unknown) < self.min_exemplars:
            raise ValueError("LibraryConfig.max_exemplars and max_unknown must be >= min_exemplars")
        if not 0 < self.merge_accept <= 1:
            raise ValueError(f"LibraryConfig.merge_accept must be in (0, 1], got {self.merge_accept}")
        check_choice(self.recognition, "LibraryConfig.recognition", ("distance", "likelihood"))
        check_choice(self.held_out, "LibraryConfig.held_out", ("downdate", "refit"))
        check_choice(self.model, "LibraryConfig.model", sorted(PRIMITIVE_MODELS))
        if self.model == "fhmm" and self.primitive_states ** min(self.n_chains, 13) > MAX_JOINT_STATES:
            raise ValueError(
                f"LibraryConfig: {self.n_chains} chains of up to {self.primitive_states} states is more "
                f"than {MAX_JOINT_STATES} joint states, too many for exact inference; "
                "use fewer chains or primitive_states"
            )
        if not 0 < self.extremity_weight <= 1:
            raise ValueError(f"LibraryConfig.extremity_weight must be in (0, 1], got {self.extremity_weight}")
        if not 0 <= self.direction_scale <= 100:
            raise ValueError(f"LibraryConfig.direction_scale must be in [0, 100], got {self.direction_scale}")
        if not 0 < self.velocity_window <= 3600:
            v = self.velocity_window
            raise ValueError(f"LibraryConfig.velocity_window must be in (0, 3600], got {v}")
        if self.min_frames < max(self.segment_states, self.primitive_states):
            raise ValueError("LibraryConfig.min_frames must be >= the number of HMM states")
        for name in (
            "min_covar",
            "state_duration",
            "direction_speed",
            "tightness",
            "split_ratio",
            "radius_scale",
            "accept_sigmas",
            "accept_floor",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"LibraryConfig.{name} must be > 0, got {getattr(self, name)}")

    def to_dict(self) -> dict:
        return asdict(self)
