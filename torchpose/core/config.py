"""The structured configs: every key of every command, its default, its allowed values, in one place.

Each dataclass below is one section of the config tree; its field defaults are **the** defaults of the
package. The command line composes them through Hydra (:func:`register` stores the command configs in
Hydra's ``ConfigStore``; the YAML files of ``conf/`` hold only what differs from these values: the options of
the ``motion``, ``variant`` and ``preset`` groups), :class:`~torchpose.tracker.Tracker` reads them from
Python, and the experiments compose the same tree, so every entry point builds the same tracker from the same
values. The stages take these dataclasses (typed, checked objects) rather than mappings.

Every range is checked when a dataclass is built (``__post_init__``): one :class:`ConfigError` line that
names the full key, what is allowed and the bad value, e.g. ``detect.thresholds.torso must be > 0 (a fraction
of an empty part's cost), got -0.5``. :func:`load` and :func:`typed` turn a composed config or a partial
mapping into these objects with the same one-line errors (unknown keys and wrong types included).

Example:
    >>> cfg = load("track", ["video=clip.mp4", "output_dir=out", "detect.k=0.3"])
    >>> cfg.detect.k, cfg.motion.model, cfg.variant.name
    (0.3, 'bounded_velocity', 'mode_parent')
    >>> typed({"detect": {"k": 0}}, PipelineConfig)
    Traceback (most recent call last):
    ...
    torchpose.core.errors.ConfigError: detect.k must be > 0, got 0.0
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

import torch
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from torchpose.core.body import DEFAULT_HINGES, DEFAULT_PROPORTIONS, DEFAULT_TREES, PART_CLASS, PART_TYPES, Tree
from torchpose.core.errors import ConfigError

__all__ = [
    "MOTION_MODELS",
    "MOTION_PREDICTIONS",
    "MOTION_OVERRIDABLE",
    "VARIANTS",
    "VIDEO_LIMBS",
    "SCALE_BY",
    "COLOUR_SPACES",
    "SYNTH_MOTIONS",
    "SYNTH_DISTRACTORS",
    "BodyConfig",
    "BuildConfig",
    "DetectConfig",
    "MotionConfig",
    "VariantConfig",
    "ProcessingConfig",
    "PipelineConfig",
    "TrackConfig",
    "BuildCommandConfig",
    "DemoConfig",
    "BenchConfig",
    "EvaluateConfig",
    "ExportConfig",
    "SynthConfig",
    "SynthConfigError",
    "COMMANDS",
    "SECTIONS",
    "conf_dir",
    "register",
    "load",
    "compose",
    "typed",
    "validate",
    "check_motion",
    "check_per_part",
    "bad_number",
]

# -- allowed values of the choice options --------------------------------------------------------------------

#: ``motion.model``: the motion models of :mod:`torchpose.model.motion`.
MOTION_MODELS: tuple[str, ...] = ("none", "bounded_velocity", "gaussian_von_mises")
#: ``motion.predict``: where the previous frame's placements are compared.
MOTION_PREDICTIONS: tuple[str, ...] = ("none", "torso_velocity")
#: The keys a ``motion.per_part`` entry may override.
MOTION_OVERRIDABLE: tuple[str, ...] = ("model", "v_max", "epsilon", "sigma_x", "sigma_y", "kappa")
#: ``variant.name``: the single-frame algorithm (thesis 5.2.1), Algorithms 1 and 2 (5.2.2) and the video-level
#: torso chain (:mod:`torchpose.temporal.video`).
VARIANTS: tuple[str, ...] = ("single_frame", "mode_parent", "sample_marginal", "video")
#: ``variant.limbs`` (video): how the limbs follow the torso track (:mod:`torchpose.temporal.video`)
VIDEO_LIMBS: tuple[str, ...] = ("mode_parent", "chain")
#: ``build.scale_by``: how the (frame, person height) is chosen among the found stylised poses.
SCALE_BY: tuple[str, ...] = ("frame_score", "chamfer", "consensus", "rank_sum")
#: ``build.appearance.space``: the colour features of the appearance models.
COLOUR_SPACES: tuple[str, ...] = ("rgb", "lab", "chroma")
#: ``synth.motion``: what the synthetic person does.
SYNTH_MOTIONS: tuple[str, ...] = ("walk", "arm_swing", "jump", "turn", "fast", "mixed")
#: ``format`` of ``torchpose export``: COCO keypoint results, a DeepLabCut CSV.
EXPORT_FORMATS: tuple[str, ...] = ("coco", "dlc_csv")
#: ``truth_format``: how a truth file is read (:func:`torchpose.eval.datasets.load_references`); auto = told from
#: the file.
TRUTH_FORMATS: tuple[str, ...] = ("auto", "poses", "mediapipe", "coco", "dlc", "posetrack", "jhmdb")
#: ``synth.distractor``: what else the synthetic clip shows.
SYNTH_DISTRACTORS: tuple[str, ...] = ("none", "puppet", "torso_arms", "lookalike")
_PART_CLASSES: tuple[str, ...] = tuple(sorted(set(PART_CLASS.values()) - set(PART_TYPES)))


# -- checks: each raises one ConfigError line "KEY must be ALLOWED, got VALUE" -------------------------------


def _show(v: Any) -> str:
    """A config value as the user wrote it (YAML spelling of null and booleans, strings quoted)."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    return str(v)


def _need(ok: bool, key: str, allowed: str, value: Any) -> None:
    if not ok:
        raise ConfigError(f"{key} must be {allowed}, got {_show(value)}")


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v: Any) -> bool:
    return _is_num(v) and math.isfinite(v)


def _gt0(key: str, v: Any, unit: str = "", finite: bool = True) -> None:
    """``v > 0`` (not NaN; finite unless ``finite=False``)."""
    ok = _is_num(v) and v > 0 and (math.isfinite(v) or not finite)
    _need(ok, key, (f"a finite number > 0{unit}" if finite else f"> 0{unit}"), v)


def _ge0(key: str, v: Any, unit: str = "") -> None:
    _need(_finite(v) and v >= 0, key, f"a finite number >= 0{unit}", v)


def _in01(key: str, v: Any, lo_open: bool = False, hi_open: bool = False) -> None:
    lo, hi = ("(" if lo_open else "["), (")" if hi_open else "]")
    ok = _finite(v) and (v > 0 if lo_open else v >= 0) and (v < 1 if hi_open else v <= 1)
    _need(ok, key, f"in {lo}0, 1{hi}", v)


def people_count(value: Any) -> int | None:
    """The top-level ``people`` value as a number of people, ``None`` for ``auto``; raises :class:`ConfigError`
    for anything else."""
    v = str(value).strip().lower()
    if v == "auto":
        return None
    if isinstance(value, bool) or not re.fullmatch(r"\d+", v) or int(v) < 1:
        raise ConfigError(f"people must be auto or an integer >= 1, got {value!r}")
    return int(v)


def _int_ge(key: str, v: Any, m: int) -> None:
    _need(isinstance(v, int) and not isinstance(v, bool) and v >= m, key, f">= {m}", v)


def _choice(key: str, v: Any, options: Sequence[str]) -> None:
    _need(isinstance(v, str) and v in options, key, f"one of {', '.join(options)}", v)


def _factors(key: str, v: Any) -> None:
    ok = isinstance(v, list) and len(v) >= 1 and all(_finite(s) and s > 0 for s in v)
    _need(ok, key, "a non-empty list of positive numbers", v)


def _finite_fields(prefix: str, obj: Any, nonneg: typing.Collection[str] = ()) -> None:
    """Every field of the dataclass ``obj`` a finite number (``>= 0`` for the names in ``nonneg``)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if f.name in nonneg:
            _ge0(f"{prefix}.{f.name}", v)
        else:
            _need(_finite(v), f"{prefix}.{f.name}", "a finite number", v)


def bad_number(value: Any, ok) -> bool:
    """True when ``value`` (a number or a tensor) fails ``ok`` anywhere, or is not a number at all."""
    if isinstance(value, torch.Tensor):
        if not value.is_floating_point():
            return True
        return not bool(ok(value.detach()).all())
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return True
    return not ok(torch.tensor(float(value), dtype=torch.float64)).item()


def check_motion(
    model: Any, v_max: Any, epsilon: Any, sigma_x: Any, sigma_y: Any, kappa: Any, where: str = "motion."
) -> None:
    """Raise :class:`ConfigError` for an out-of-range motion parameter (numbers or tensors, e.g. learnable)."""
    if model not in MOTION_MODELS:
        raise ConfigError(f"{where}model must be one of {', '.join(MOTION_MODELS)}, got {model!r}")
    if bad_number(v_max, lambda t: t > 0):
        raise ConfigError(f"{where}v_max must be > 0 pixels per frame, got {v_max!r}")
    if bad_number(epsilon, lambda t: (t > 0) & (t <= 1)):
        raise ConfigError(f"{where}epsilon must be in (0, 1], got {epsilon!r}")
    for name, v in (("sigma_x", sigma_x), ("sigma_y", sigma_y)):
        if bad_number(v, lambda t: (t > 0) & torch.isfinite(t)):
            raise ConfigError(f"{where}{name} must be a finite number > 0 pixels, got {v!r}")
    if bad_number(kappa, lambda t: (t >= 0) & torch.isfinite(t)):
        raise ConfigError(f"{where}kappa must be a finite number >= 0, got {kappa!r}")


def check_per_part(per_part: Any, base: Any) -> dict[str, dict[str, Any]]:
    """``motion.per_part`` checked against the shared parameters of ``base`` (an object with the attributes of
    :data:`MOTION_OVERRIDABLE`): ``{part type or class: {key: value}}`` with plain-``str`` keys."""
    if not isinstance(per_part, Mapping):
        raise ConfigError(f"motion.per_part must be a mapping {{part_type: {{key: value}}}}, got {per_part!r}")
    clean: dict[str, dict[str, Any]] = {}
    for key, over in per_part.items():
        if key not in PART_TYPES and key not in _PART_CLASSES:
            raise ConfigError(
                f"motion.per_part names unknown part type {key!r}; use one of {', '.join(PART_TYPES + _PART_CLASSES)}"
            )
        if not isinstance(over, Mapping):
            raise ConfigError(f"motion.per_part.{key} must be a mapping of overrides, got {over!r}")
        unknown = sorted(set(over) - set(MOTION_OVERRIDABLE))
        if unknown:
            raise ConfigError(
                f"motion.per_part.{key} has unknown key(s) {', '.join(map(str, unknown))}; "
                f"allowed: {', '.join(MOTION_OVERRIDABLE)}"
            )
        merged = {k: over.get(k, getattr(base, k)) for k in MOTION_OVERRIDABLE}
        check_motion(**merged, where=f"motion.per_part.{key}.")
        clean[str(key)] = {str(k): v for k, v in over.items()}
    return clean


# -- body ----------------------------------------------------------------------------------------------------


@dataclass
class PartProportion:
    #: long axis, a fraction of ``body.person_height``
    length: float = MISSING
    #: width, a fraction of the part's length
    width: float = MISSING


def _prop(t: str):
    return field(default_factory=lambda: PartProportion(*DEFAULT_PROPORTIONS[t]))


@dataclass
class ProportionsConfig:
    """``body.proportions``: each part type's length (fraction of the person height) and width (fraction of the
    length). Defaults: :data:`torchpose.core.body.DEFAULT_PROPORTIONS` (the median MediaPipe stick lengths of the
    shared clips relative to the torso; widths from the appearance study)."""

    torso: PartProportion = _prop("torso")
    head: PartProportion = _prop("head")
    upper_arm: PartProportion = _prop("upper_arm")
    lower_arm: PartProportion = _prop("lower_arm")
    upper_leg: PartProportion = _prop("upper_leg")
    lower_leg: PartProportion = _prop("lower_leg")


def _hinge(t: str):
    return field(default=DEFAULT_HINGES[t])


@dataclass
class HingesConfig:
    """``body.hinges``: where a child's proximal end attaches along its parent's long axis (0 = the parent's
    proximal end, 1 = its distal end; torso: 0 = neck, 1 = pelvis)."""

    head: float = _hinge("head")
    upper_arm: float = _hinge("upper_arm")
    lower_arm: float = _hinge("lower_arm")
    upper_leg: float = _hinge("upper_leg")
    lower_leg: float = _hinge("lower_leg")


@dataclass
class BodyConfig:
    """``body``: 10 rectangular parts whose sizes follow from one person height (pixels at the processing
    scale), the hinge points and the thesis's two trees (:class:`torchpose.core.body.Body`)."""

    #: person height in pixels at the processing scale
    person_height: float = 120.0
    proportions: ProportionsConfig = field(default_factory=ProportionsConfig)
    #: explicit sizes in pixels that override the proportions: ``{part_type: {length?, width?}}``,
    #: e.g. ``+body.sizes.torso.length=40``
    sizes: Dict[str, Any] = field(default_factory=dict)
    hinges: HingesConfig = field(default_factory=HingesConfig)
    #: ``{stylised: [[child, parent], ...], single: [...]}``, root first: stylised = the lateral walking pose
    #: of thesis 4.2 (one arm, both legs, head); single = the single-arm single-leg structure of thesis 5.2
    trees: Dict[str, Any] = field(default_factory=lambda: {k: [list(e) for e in v] for k, v in DEFAULT_TREES.items()})

    def __post_init__(self):
        _gt0("body.person_height", self.person_height)
        for t in PART_TYPES:
            p = getattr(self.proportions, t)
            _gt0(f"body.proportions.{t}.length", p.length, " (a fraction of body.person_height)")
            _gt0(f"body.proportions.{t}.width", p.width, " (a fraction of the part's length)")
        for t, over in self.sizes.items():
            if t not in PART_TYPES:
                raise ConfigError(f"body.sizes names unknown part type {t!r}; types are {', '.join(PART_TYPES)}")
            _need(
                isinstance(over, Mapping) and set(over) <= {"length", "width"},
                f"body.sizes.{t}",
                "a mapping {length, width} (pixels)",
                over,
            )
            for k, v in over.items():
                _gt0(f"body.sizes.{t}.{k}", v, " (pixels)")
        for f in dataclasses.fields(self.hinges):
            _in01(f"body.hinges.{f.name}", getattr(self.hinges, f.name))
        for name in ("stylised", "single"):
            _need(name in self.trees, f"body.trees.{name}", "a list of [child, parent] pairs", None)
        for name, edges in self.trees.items():
            ok = isinstance(edges, list) and all(isinstance(e, list) and len(e) == 2 for e in edges)
            _need(ok, f"body.trees.{name}", "a list of [child, parent] pairs of part names", edges)
            try:
                Tree.from_edges(edges)
            except ConfigError as e:
                raise ConfigError(f"body.trees.{name}: {e}") from None


# -- build (stage 1) -----------------------------------------------------------------------------------------


@dataclass
class EdgesConfig:
    """``build.edges``: oriented edges (:func:`torchpose.ops.edges.oriented_edges`)."""

    #: Gaussian derivative scale (pixels)
    sigma: float = 1.0
    #: along-edge / across-edge sigma ratio of the elongated derivative filters
    elongation: float = 3.0
    #: gradient magnitude threshold after non-maximum suppression, in contrast units (a step of contrast c reads c)
    threshold: float = 0.08
    #: orientation bins over 360 degrees
    num_bins: int = 24


@dataclass
class ChamferThresholds:
    """``build.chamfer.thresholds``: the largest mean chamfer distance (pixels) of a candidate, per part class."""

    torso: float = 4.0
    head: float = 4.0
    arm: float = 4.0
    leg: float = 4.0


@dataclass
class ChamferConfig:
    """``build.chamfer``: rectangle templates matched against the oriented edges
    (:class:`torchpose.ops.chamfer.ChamferMatcher`)."""

    #: template orientations over a half turn (12 = 15 degrees apart)
    num_orient: int = 12
    #: neighbouring orientation bins kept on each side
    tolerance_bins: int = 1
    #: distance transform truncation (pixels)
    max_distance: float = 16.0
    #: also match the rectangles' short sides (helps on clean synthetic edges, hurts on real joints)
    short_sides: bool = False
    thresholds: ChamferThresholds = field(default_factory=ChamferThresholds)
    #: candidates per part and frame, sampled with replacement from the score distribution
    max_candidates: int = 200
    #: candidates from every orientation's cost map (non-maximum suppression in position per orientation), rather
    #: than only the best orientation per pixel (the thesis's step 3)
    per_orientation: bool = True
    #: skip the (part, orientation) pairs that the strict constraints rule out for every pose (the torso within
    #: ``constraints.torso_tol`` of vertical, the head within ``torso_tol + head_tol``, the legs within
    #: ``upper/lower_leg_max`` of straight down): the same poses are possible
    prune_orientations: bool = True
    #: frames per correlation call when keeping every orientation (memory)
    frame_chunk: int = 4
    #: chamfer costs at every ``stride``-th pixel in x and y (1 = every pixel, the thesis); candidates are the
    #: local maxima on that grid, exact there (the distance maps stay full size); 2 is about 2x faster and changes
    #: which frame wins on some clips (docs/studies.md)
    stride: int = 1
    #: with ``stride > 1``: the frames whose strided search scored best are searched again at stride 1, and the
    #: frame is chosen among those (0 = choose from the strided search)
    refine_frames: int = 4


@dataclass
class StylisedConstraints:
    """``build.constraints``: the strict kinematic constraints of the walking pose (thesis 4.2; degrees, and
    fractions of part lengths; :class:`torchpose.model.potentials.StylisedParams`)."""

    #: largest gap between a child's proximal end and its hinge on the parent, a fraction of the child's length
    joint_tol: float = 0.35
    #: the torso within this of vertical
    torso_tol: float = 20.0
    #: the head axis within this of the torso axis reversed
    head_tol: float = 30.0
    #: upper and lower arm directions differ by at most this
    elbow_tol: float = 45.0
    #: left/right split of the upper legs, absolute: each on its side of the vertical within this (thesis step 5)
    side_margin: float = 60.0
    #: ... and relative: ``upper_leg_1`` at least this much further to the image left
    leg_order: float = 10.0
    #: upper legs within this of straight down
    upper_leg_max: float = 60.0
    #: lower legs within this of straight down
    lower_leg_max: float = 75.0
    #: a lower leg may cross the vertical to the other side by at most this
    same_side_tol: float = 30.0
    #: the knees at least this fraction of the upper leg length apart
    knee_sep: float = 0.25
    #: the ankles at least this fraction of the lower leg length apart
    ankle_sep: float = 0.5


@dataclass
class AppearanceConfig:
    """``build.appearance``: the per-part colour models (thesis 4.3.1-4.3.2,
    :func:`torchpose.model.appearance.fit_appearance`)."""

    #: colour features: rgb (the thesis), lab or chroma
    space: str = "rgb"
    #: negatives of each part's classifier: background (the thesis) or background+parts (the other parts too)
    negatives: str = "background+parts"
    #: background pixels sampled as negatives
    max_negatives: int = 50000


@dataclass
class PoolConfig:
    """``build.pool``: the appearance learned from several stylised detections of the person
    (:mod:`torchpose.stage1.pool`; beyond the thesis, which learns from the chosen one)."""

    #: at most this many detections: the chosen one and the best-scoring others at its height that agree with it
    #: (1 = the chosen detection alone, the thesis)
    frames: int = 5
    #: a detection agrees when the chosen detection's colour models give its part pixels at least this mean
    #: probability of their own part type (and it is where the person can be: ``build.people.max_speed``,
    #: ``build.people.slack``)
    agree: float = 0.5

    def __post_init__(self):
        _int_ge("build.pool.frames", self.frames, 1)
        _in01("build.pool.agree", self.agree)


@dataclass
class PeopleConfig:
    """``build.people``: the stylised detections grouped into people (:mod:`torchpose.stage1.people`; beyond the
    thesis, which keeps one detection). How many people are tracked is the top-level ``people``."""

    #: a person moves at most this many person heights per frame between two of its detections
    max_speed: float = 0.1
    #: plus this many person heights of slack (the detections' own error)
    slack: float = 0.25
    #: ``people=auto`` tracks the groups with a detection in at least this fraction of the searched frames (the
    #: first person always)
    support: float = 0.2
    #: a group of one detection is tracked when its frame score (the misclassified fraction) is at most this
    alone: float = 0.05
    #: at most this many groups are formed (each costs one appearance fit)
    max_groups: int = 6

    def __post_init__(self):
        _need(_is_num(self.max_speed) and self.max_speed >= 0, "build.people.max_speed", ">= 0", self.max_speed)
        _need(_is_num(self.slack) and self.slack >= 0, "build.people.slack", ">= 0", self.slack)
        _in01("build.people.support", self.support)
        _in01("build.people.alone", self.alone)
        _int_ge("build.people.max_groups", self.max_groups, 1)


@dataclass
class ForegroundConfig:
    """``build.foreground``: edges weighted by the foreground probability (beyond the thesis;
    :mod:`torchpose.model.foreground`)."""

    #: weight the edges by the foreground probability
    enabled: bool = True
    #: frames of the clip-wide median background
    num_frames: int = 15
    #: median fraction of changed pixels above which the camera counts as moving
    moving_threshold: float = 0.15
    #: register frames by a translation first (hand-held drift)
    align: bool = False
    #: largest translation the alignment absorbs, a fraction of the frame side
    max_shift: float = 0.1
    #: where the camera moves (the clip-wide model switches itself off): local = each searched frame against the
    #: median of its neighbours (``local_offsets``) registered onto it by homographies; off = no foreground
    #: weighting on a moving camera (the thesis)
    moving_camera: str = "local"
    #: the neighbours' frame offsets
    local_offsets: List[int] = field(default_factory=lambda: [-24, -16, -8, 8, 16, 24])
    #: misregistration (parallax) tolerance, processing pixels
    local_radius: int = 2
    #: colour distance ([0, 1] units, L2 over RGB) that reads as changed
    local_sigma: float = 0.15
    #: RANSAC inliers a neighbour's homography needs to be used
    local_min_inliers: int = 40


@dataclass
class BuildConfig:
    """``build``: stage 1, model building (thesis chapter 4): find the stylised (lateral walking) pose, pick the
    best frame, learn the appearance (:func:`torchpose.stage1.build.build_model`)."""

    #: frames searched: every ``frame_stride``-th frame; null = automatic, so that at most ``max_frames`` are searched
    frame_stride: Optional[int] = None
    max_frames: int = 48
    #: person heights tried, as factors of ``body.person_height``; the best-scoring one is kept ([1.0] = as given)
    scale_factors: List[float] = field(default_factory=lambda: [0.75, 0.87, 1.0, 1.15, 1.3])
    #: how the (frame, height) is chosen among the found poses: frame_score (the best frame score over all
    #: heights, thesis 4.3.3), rank_sum (the smallest sum of the ranks by frame score and by the pose's image
    #: likelihood), consensus (the median height of the 5 best-scoring frame-heights, then the best frame at it)
    #: or chamfer (the height whose poses have the lowest median chamfer distance); docs/studies.md compares them
    scale_by: str = "frame_score"
    edges: EdgesConfig = field(default_factory=EdgesConfig)
    chamfer: ChamferConfig = field(default_factory=ChamferConfig)
    #: annealing constant of eq. 4.2.1 (pixels of chamfer distance): P(I|x) ~ exp(-cost / k)
    k: float = 1.0
    #: posterior samples per frame
    num_samples: int = 2000
    constraints: StylisedConstraints = field(default_factory=StylisedConstraints)
    #: Ramanan et al.'s colour-similarity constraint between the two legs
    leg_colour_similarity: bool = False
    #: largest RGB distance (0..sqrt 3) between the mean colours of the two legs
    leg_colour_max_distance: float = 0.25
    #: frame score (4.3.3): the misclassified pixels of each part against its flanks: true = as a fraction of
    #: all tested pixels; false = the raw count (the thesis; biased across person heights); part_mean = the mean
    #: of the parts' fractions
    score_normalised: Any = True
    appearance: AppearanceConfig = field(default_factory=AppearanceConfig)
    pool: PoolConfig = field(default_factory=PoolConfig)
    people: PeopleConfig = field(default_factory=PeopleConfig)
    foreground: ForegroundConfig = field(default_factory=ForegroundConfig)

    def __post_init__(self):
        _need(_is_num(self.k) and self.k > 0, "build.k", "> 0", self.k)
        _int_ge("build.num_samples", self.num_samples, 1)
        _int_ge("build.max_frames", self.max_frames, 1)
        _need(
            self.frame_stride is None or (isinstance(self.frame_stride, int) and self.frame_stride >= 1),
            "build.frame_stride",
            ">= 1 or null",
            self.frame_stride,
        )
        _factors("build.scale_factors", self.scale_factors)
        _choice("build.scale_by", self.scale_by, SCALE_BY)
        _need(
            self.score_normalised in (True, False, "part_mean"),
            "build.score_normalised",
            "true, false or part_mean",
            self.score_normalised,
        )
        e = self.edges
        _gt0("build.edges.sigma", e.sigma, " (pixels)")
        _gt0("build.edges.elongation", e.elongation)
        _need(_is_num(e.threshold) and e.threshold >= 0, "build.edges.threshold", ">= 0", e.threshold)
        _need(e.num_bins >= 2 and e.num_bins % 2 == 0, "build.edges.num_bins", "even and >= 2", e.num_bins)
        c = self.chamfer
        _int_ge("build.chamfer.num_orient", c.num_orient, 2)
        top = (e.num_bins // 2 - 1) // 2
        _need(
            0 <= c.tolerance_bins <= top,
            "build.chamfer.tolerance_bins",
            f"in [0, {top}] (with build.edges.num_bins={e.num_bins})",
            c.tolerance_bins,
        )
        _gt0("build.chamfer.max_distance", c.max_distance, " (pixels)")
        for f in dataclasses.fields(c.thresholds):
            _gt0(f"build.chamfer.thresholds.{f.name}", getattr(c.thresholds, f.name), " (pixels)", finite=False)
        _int_ge("build.chamfer.max_candidates", c.max_candidates, 1)
        _int_ge("build.chamfer.frame_chunk", c.frame_chunk, 1)
        _int_ge("build.chamfer.stride", c.stride, 1)
        _int_ge("build.chamfer.refine_frames", c.refine_frames, 0)
        _finite_fields(
            "build.constraints",
            self.constraints,
            nonneg=(
                "joint_tol",
                "torso_tol",
                "head_tol",
                "elbow_tol",
                "upper_leg_max",
                "lower_leg_max",
                "same_side_tol",
                "knee_sep",
                "ankle_sep",
            ),
        )
        _ge0("build.leg_colour_max_distance", self.leg_colour_max_distance)
        a = self.appearance
        _choice("build.appearance.space", a.space, COLOUR_SPACES)
        _choice("build.appearance.negatives", a.negatives, ("background", "background+parts"))
        _int_ge("build.appearance.max_negatives", a.max_negatives, 1)
        g = self.foreground
        _int_ge("build.foreground.num_frames", g.num_frames, 1)
        _in01("build.foreground.moving_threshold", g.moving_threshold)
        _in01("build.foreground.max_shift", g.max_shift)
        _choice("build.foreground.moving_camera", g.moving_camera, ("local", "off"))
        _need(
            len(g.local_offsets) >= 1 and all(isinstance(o, int) and o != 0 for o in g.local_offsets),
            "build.foreground.local_offsets",
            "a list of non-zero frame offsets",
            g.local_offsets,
        )
        _int_ge("build.foreground.local_radius", g.local_radius, 0)
        _gt0("build.foreground.local_sigma", g.local_sigma)
        _int_ge("build.foreground.local_min_inliers", g.local_min_inliers, 4)


# -- detect (stage 2) ----------------------------------------------------------------------------------------


@dataclass
class DetectThresholds:
    """``detect.thresholds``: a candidate of a part type needs ``score >= -threshold`` (``detect.units=relative``:
    a fraction of an empty part's cost) or ``log Phi >= threshold`` (``thesis``: ``log(thresh_i)`` of Table 6.1).
    Defaults: the cross-validated setting of ``experiments/tune.py`` (docs/results.md)."""

    torso: float = 0.9424
    head: float = 0.8140
    upper_arm: float = 0.8198
    lower_arm: float = 0.5966
    upper_leg: float = 0.8541
    lower_leg: float = 0.7816


@dataclass
class SecondMode:
    """``detect.second_mode``: the fraction of the samples a second mode (the second arm / leg) needs."""

    arm: float = 0.1112
    leg: float = 0.0810


@dataclass
class GeneralConstraints:
    """``detect.constraints``: the kinematic constraints of the general pose (thesis 5.2): hard joints plus soft
    preferences; degrees (:class:`torchpose.model.potentials.GeneralParams`)."""

    #: the largest joint gap, a fraction of the child's length
    joint_tol: float = 0.4
    #: the soft joint term ``-w (d / (tol L))^2``: ``-joint_weight`` at the largest gap; candidates are sparse
    #: (local maxima per orientation), so a wide hard limit with a steep soft term keeps frames where no pair of
    #: maxima meets exactly (docs/results.md, "Constraint tolerances of the defaults")
    joint_weight: float = 2.56
    #: the head axis within this of the torso axis reversed
    head_tol: float = 60.0
    #: soft head alignment ``w (cos(delta) - 1)``
    head_weight: float = 1.0
    #: "the upper arm/leg should preferably be far away from the torso": ``w (1 - cos(delta)) / 2``
    away_weight: float = 1.0
    #: the same for the lower leg and its upper leg
    lower_leg_away_weight: float = 1.0
    #: "shoulder and wrist should not overlap": radius, a fraction of the upper arm length
    wrist_radius: float = 0.5
    #: ... and the penalty ``-w max(0, 1 - d^2 / r^2)`` for a wrist-shoulder distance ``d``
    wrist_weight: float = 2.0


@dataclass
class LearnedMapsConfig:
    """``detect.learned``: the learned part maps of ``detect.part_maps=learned|fused``
    (:mod:`torchpose.model.partnet`)."""

    #: the network's weights file; null = the file shipped in the package (torchpose/weights/partnet.pt)
    weights: Optional[str] = None
    #: fused: the weight of the learned maps' log-odds, ``logit p = w logit p_learned + (1 - w) logit p_colour``
    fuse_weight: float = 0.25
    #: a part type with no candidate above its threshold in a frame keeps its best one there (the learned maps
    #: are confident: without it a frame where one part type is missed gets no pose at all)
    keep_best: bool = False
    #: frames per batch of the network (memory)
    chunk: int = 8

    def __post_init__(self):
        _in01("detect.learned.fuse_weight", self.fuse_weight)
        _int_ge("detect.learned.chunk", self.chunk, 1)


@dataclass
class DetectConfig:
    """``detect``: stage 2, detection (thesis 5.1-5.3): colour part filters, the single-arm single-leg pictorial
    structure, posterior samples and their modes (:class:`torchpose.stage2.detect.Detector`)."""

    #: relative: scores are log Phi divided by the interior filter's weight (-1 = an empty part), scale-free;
    #: thesis: log Phi of eq. 5.1.3 as written (thresholds = log(thresh_i), Table 6.1)
    units: str = "relative"
    #: annealing: the tree's image likelihood is softmax(score / k) over each frame's candidates
    k: float = 0.5
    #: the part maps the filters see: colour (the video's own colour models, thesis 5.1), learned (the part-map
    #: network of ``detect.learned``) or fused (both, as a product of experts)
    part_maps: str = "colour"
    learned: LearnedMapsConfig = field(default_factory=LearnedMapsConfig)
    #: orientations of the limb filters (12 = 15 degrees apart, thesis 5.1)
    num_orient: int = 12
    #: flank weights of the exterior filter: thesis (as written, flanks ~2.9x the interior) or balanced (flanks
    #: scaled to the interior's total)
    flank_weight: str = "balanced"
    #: the filters' normaliser: variance or std of the kernel
    spread: str = "variance"
    #: null = use the probabilities; 0.5 = the thesis's binary indicator Y_i (eq. 5.1.1)
    binarize: Optional[float] = None
    thresholds: DetectThresholds = field(default_factory=DetectThresholds)
    #: at most this many candidates per frame and part type (both directions of each are kept)
    max_candidates: int = 300
    #: posterior samples per frame (thesis 5.2.1: 1000)
    num_samples: int = 1000
    #: the root posterior as the mixture with and without the arm (thesis 5.2.1 step 6)
    mixture: bool = True
    #: mean-shift bandwidth: ``bandwidth`` x the torso length (``bandwidth_unit=torso``, thesis 5.3) or x each
    #: part's own length (``part``: two limbs that share a joint are often closer than a torso length)
    bandwidth: float = 0.3
    bandwidth_unit: str = "part"
    #: a first mode needs this fraction of the samples
    first_mode: float = 0.0
    second_mode: SecondMode = field(default_factory=SecondMode)
    #: temporal variants: each candidate's motion prior is clamped at ``log(motion_floor)`` below the best
    #: candidate's, so a limb the previous frame missed can still be found on image evidence (0 = the thesis's
    #: prior as is: a limb lost once stays suppressed)
    motion_floor: float = 0.5319
    #: pool the previous, current and next frames' samples into mode finding (single_frame only)
    temporal_smoothing: bool = False
    #: several people: a later person may not take a torso within this many torso lengths of one an earlier
    #: person holds in the frame (:mod:`torchpose.temporal.people`)
    exclusion: float = 0.5
    #: fuse model building's foreground probability into the part maps (still camera only): off | multiply
    fuse_foreground: str = "multiply"
    #: on a moving camera, also fuse model building's neighbour-registered foreground (with fuse_foreground=multiply)
    fuse_moving_foreground: bool = False
    #: with several ``scale_factors``: a frame keeps the factor whose evidence less ``scale_prior * |ln factor|``
    #: is highest (0 = the evidence alone)
    scale_prior: float = 0.0
    #: gated scale search: every frame is detected at factor 1.0, and the other ``scale_factors`` are tried only
    #: in frames whose evidence there (the best sample's mean part score, in ``units``) is below this; null =
    #: every factor in every frame
    scale_search_below: Optional[float] = -1.0
    #: per-frame scale search: person-height factors around the learned one (each frame keeps its best)
    scale_factors: List[float] = field(default_factory=lambda: [0.7, 0.85, 1.0, 1.2, 1.4])
    #: the potentials at every ``stride``-th pixel in x and y (1 = every pixel, the thesis); candidates are the
    #: local maxima on that grid, exact there (the FFT spectrum folded onto itself)
    stride: int = 2
    #: frames per batch of the (t, 6, O, H, W) potentials (memory)
    frame_chunk: int = 4
    constraints: GeneralConstraints = field(default_factory=GeneralConstraints)

    def __post_init__(self):
        _choice("detect.units", self.units, ("relative", "thesis"))
        _choice("detect.part_maps", self.part_maps, ("colour", "learned", "fused"))
        _need(_is_num(self.k) and self.k > 0, "detect.k", "> 0", self.k)
        _int_ge("detect.num_samples", self.num_samples, 1)
        _int_ge("detect.max_candidates", self.max_candidates, 1)
        _int_ge("detect.num_orient", self.num_orient, 1)
        _ge0("detect.exclusion", self.exclusion)
        _choice("detect.flank_weight", self.flank_weight, ("thesis", "balanced"))
        _choice("detect.spread", self.spread, ("variance", "std"))
        if self.binarize is not None:
            _in01("detect.binarize", self.binarize, hi_open=True)
        for f in dataclasses.fields(self.thresholds):
            v = getattr(self.thresholds, f.name)
            if self.units == "relative":
                _need(
                    _is_num(v) and v > 0, f"detect.thresholds.{f.name}", "> 0 (a fraction of an empty part's cost)", v
                )
            else:
                _need(_is_num(v) and v <= 0, f"detect.thresholds.{f.name}", "<= 0 (log Phi, thesis units)", v)
        _in01("detect.second_mode.arm", self.second_mode.arm)
        _in01("detect.second_mode.leg", self.second_mode.leg)
        _need(_is_num(self.bandwidth) and self.bandwidth > 0, "detect.bandwidth", "> 0", self.bandwidth)
        _choice("detect.bandwidth_unit", self.bandwidth_unit, ("torso", "part"))
        _in01("detect.motion_floor", self.motion_floor)
        _in01("detect.first_mode", self.first_mode)
        _factors("detect.scale_factors", self.scale_factors)
        _choice("detect.fuse_foreground", self.fuse_foreground, ("off", "multiply"))
        _ge0("detect.scale_prior", self.scale_prior)
        if self.scale_search_below is not None:
            _need(
                _is_num(self.scale_search_below) and math.isfinite(self.scale_search_below),
                "detect.scale_search_below",
                "null or a finite number",
                self.scale_search_below,
            )
            _need(
                len(self.scale_factors) == 1 or 1.0 in [float(v) for v in self.scale_factors],
                "detect.scale_factors",
                "to contain 1.0 when detect.scale_search_below is set",
                self.scale_factors,
            )
        _int_ge("detect.frame_chunk", self.frame_chunk, 1)
        _int_ge("detect.stride", self.stride, 1)
        _finite_fields(
            "detect.constraints",
            self.constraints,
            nonneg=(
                "joint_tol",
                "joint_weight",
                "head_tol",
                "head_weight",
                "away_weight",
                "lower_leg_away_weight",
                "wrist_radius",
                "wrist_weight",
            ),
        )


# -- motion, variant, processing -----------------------------------------------------------------------------


@dataclass
class MotionConfig:
    """``motion``: the motion model of the temporal variants (thesis 3.2.4-3.2.9; the ``motion`` group picks
    ``model``; :class:`torchpose.model.motion.MotionParams`). Distances are pixels per frame at the processing
    scale (``processing.person_height``, 120 px)."""

    #: none | bounded_velocity (Ramanan et al. 2007, eq. 3.2.5) | gaussian_von_mises (Brubaker et al. 2010,
    #: eqs. 3.2.6-3.2.9)
    model: str = "bounded_velocity"
    #: bounded velocity: largest centre displacement with potential 1 (the thesis used 8 and found it activity
    #: specific); the default is the cross-validated one of ``experiments/tune.py``
    v_max: float = 26.334
    #: bounded velocity: the potential outside ``v_max``, in (0, 1] (a small number instead of 0, so that a too
    #: small ``v_max`` never discards every candidate)
    epsilon: float = 0.01
    #: Gaussian: standard deviations of the centre displacement (the thesis tried 7 to 14)
    sigma_x: float = 10.0
    sigma_y: float = 10.0
    #: von Mises concentration of the angle change (0 = any rotation; the thesis chose values between 1 and 4)
    kappa: float = 2.0
    #: overrides by part type or class (arm, leg), type before class, e.g. ``+motion.per_part.lower_arm.v_max=14``
    per_part: Optional[Dict[str, Any]] = field(default_factory=dict)
    #: where the previous frame's placements are compared: none (at the previous placement, the thesis) or
    #: torso_velocity (moved by the torso's last displacement)
    predict: str = "none"
    #: arms' and legs' ``v_max``, ``sigma_x`` and ``sigma_y`` = ``limb_scale`` x the shared ones (before
    #: ``per_part``, whose values are absolute): a swinging foot or hand moves at up to twice the body's speed;
    #: 1 = the thesis's one set for all parts
    limb_scale: float = 2.0

    def __post_init__(self):
        if self.per_part is None:  # an empty YAML value
            self.per_part = {}
        check_motion(self.model, self.v_max, self.epsilon, self.sigma_x, self.sigma_y, self.kappa)
        _need(
            _finite(self.limb_scale) and self.limb_scale > 0,
            "motion.limb_scale",
            "a finite number > 0",
            self.limb_scale,
        )
        _choice("motion.predict", self.predict, MOTION_PREDICTIONS)
        check_per_part(self.per_part, self)


@dataclass
class VariantConfig:
    """``variant``: single_frame (thesis 5.2.1: every frame on its own), mode_parent (Algorithm 1: the previous
    frame's modes are observed parents) or sample_marginal (Algorithm 2: the motion prior averaged over the
    previous frame's samples, weighted by their image likelihood) or video (the torso's best track over the whole
    clip, with an absent state, then each frame's limbs given it)."""

    name: str = "mode_parent"
    #: video: the absent state's cost per frame, against the log posterior of the frame's torso candidates
    absent: float = 3.0
    #: video: the cost of a track starting (the person entering, or found again)
    enter: float = 3.0
    #: video: the cost of a track ending (the person leaving, or lost)
    leave: float = 3.0
    #: video: a torso candidate's evidence is the posterior mass within the torso's mean-shift bandwidth
    #: (``detect.bandwidth``) of it, the density mean shift climbs, rather than its own posterior
    density: bool = True
    #: video: the limbs given the torso track: ``mode_parent`` (frame by frame, Algorithm 1's prior from the
    #: previous frame's modes) or ``chain`` (each part's own chain in time given its parent's track, max-product)
    limbs: str = "mode_parent"

    def __post_init__(self):
        _choice("variant.name", self.name, VARIANTS)
        _choice("variant.limbs", self.limbs, VIDEO_LIMBS)
        for k in ("absent", "enter", "leave"):
            v = getattr(self, k)
            _need(_is_num(v) and math.isfinite(v), f"variant.{k}", "a finite number", v)


@dataclass
class ProcessingConfig:
    """``processing``: frames are resized so that the person is about ``person_height`` pixels tall (the unit of
    ``body.person_height`` and every distance of the config)."""

    #: the person's height at the processing scale; null = process at the input resolution
    person_height: Optional[float] = 120.0
    #: largest processing frame side; larger inputs are downscaled further (with a notice); 0 or null = no limit
    max_side: Optional[int] = 960
    #: the input person height in pixels if known (null = ``input_height * person_fraction``)
    input_person_height: Optional[float] = None
    person_fraction: float = 0.45

    def __post_init__(self):
        for k in ("person_height", "input_person_height"):
            v = getattr(self, k)
            _need(v is None or (_finite(v) and v > 0), f"processing.{k}", "a finite number > 0 (or null)", v)
        _need(
            self.max_side is None or self.max_side >= 0,
            "processing.max_side",
            "an integer >= 0 (pixels; 0 or null = no limit)",
            self.max_side,
        )
        _in01("processing.person_fraction", self.person_fraction, lo_open=True)


@dataclass
class BatchConfig:
    """``batch``: runs over a folder (``video=FOLDER``, :mod:`torchpose.batch`)."""

    #: skip an input whose done.json matches the config hash and the input's size and mtime
    resume: bool = True


# -- the commands --------------------------------------------------------------------------------------------


@dataclass
class PipelineConfig:
    """The tracker's config: the sections every pipeline command (track, build, demo, bench) composes."""

    body: BodyConfig = field(default_factory=BodyConfig)
    build: BuildConfig = field(default_factory=BuildConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    variant: VariantConfig = field(default_factory=VariantConfig)
    #: auto (cuda when available, else cpu), cpu, cuda or cuda:N
    device: str = "auto"
    #: frames are processed in chunks of this many (memory does not grow with the video's length)
    chunk_size: int = 16
    #: the seed of every random choice (candidate sampling, tree sampling)
    seed: int = 0
    #: people tracked: auto (every group of stylised detections seen in ``build.people.support`` of the searched
    #: frames) or a number N (the chosen detection's group and the N - 1 best-supported others); each has its own
    #: appearance, and two never hold the same torso in a frame
    people: Any = "auto"
    #: glibc only: large freed blocks stay in the process for the next chunk instead of going back to the kernel
    #: (no page faults on every new array; faster on the CPU, higher peak RSS); process-wide (torchpose/runtime.py)
    retain_freed_memory: bool = True
    processing: ProcessingConfig = field(default_factory=ProcessingConfig)

    def __post_init__(self):
        _need(
            isinstance(self.device, str) and re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device.lower()) is not None,
            "device",
            "auto, cpu, cuda or cuda:N",
            self.device,
        )
        _need(
            isinstance(self.chunk_size, int) and self.chunk_size >= 1, "chunk_size", "an integer >= 1", self.chunk_size
        )
        _need(
            isinstance(self.seed, int) and -(2**63) <= self.seed < 2**63 - 1,
            "seed",
            "an integer in [-2**63, 2**63 - 1)",
            self.seed,
        )
        people_count(self.people)


@dataclass
class TrackConfig(PipelineConfig):
    """``torchpose track video=PATH output_dir=DIR``: model building, then detection on every frame."""

    #: a video file, a folder of frames, a clip folder with a ``frames/`` subfolder, or a folder of those (a batch)
    video: Any = MISSING
    output_dir: Any = "${hydra:runtime.output_dir}"
    #: write overlay.mp4 beside poses.json
    overlay: bool = True
    #: a truth of the video (``truth_format``): the job scores its own output into metrics.json beside poses.json
    #: (the table of ``torchpose evaluate``); with ``video=FOLDER``, a folder whose files are matched to the inputs
    #: by name (``<stem>.json``, ``.csv``, ...); null = no score
    truth: Optional[str] = None
    #: how ``truth`` is read: one of :data:`TRUTH_FORMATS` (auto: told from the file)
    truth_format: str = "auto"
    batch: BatchConfig = field(default_factory=BatchConfig)

    def __post_init__(self):
        super().__post_init__()
        _choice("truth_format", self.truth_format, TRUTH_FORMATS)


@dataclass
class BuildCommandConfig(PipelineConfig):
    """``torchpose build video=PATH output_dir=DIR``: stage 1 alone -> appearance.pt, model_building.json."""

    video: Any = MISSING
    output_dir: Any = "${hydra:runtime.output_dir}"
    #: a truth of the video (as for ``track``): the chosen stylised pose is scored against the truth's person in
    #: its frame, into metrics.json beside model_building.json; null = no score
    truth: Optional[str] = None
    truth_format: str = TrackConfig.truth_format

    def __post_init__(self):
        super().__post_init__()
        _choice("truth_format", self.truth_format, TRUTH_FORMATS)


class SynthConfigError(ConfigError, ValueError):
    """A :class:`SynthConfig` value is out of range (both a ConfigError and a ValueError)."""


@dataclass(unsafe_hash=True)
class SynthConfig:
    """What :func:`torchpose.eval.synth.render_clip` renders.

    Attributes:
        height, width: frame size in pixels.
        num_frames: clip length ``T``.
        fps: frame rate; a gait cycle lasts about one second (``fps`` frames).
        person_height: pixels from the head top to the ankles of the standing person; part sizes come from
            ``Body.from_height(person_height)``.
        motion: one of :data:`SYNTH_MOTIONS`: ``"walk"`` (lateral walk, mid-stride at frame 0), ``"arm_swing"``
            (standing, arms sweeping up to 120 deg), ``"jump"`` (vertical jumps with tucked legs), ``"turn"``
            (walk, stop, turn round, walk back), ``"fast"`` (walking with a displacement of more than one
            torso width per frame), ``"mixed"`` (segments of walk, arm swing, jump, turn and fast).
        speed: multiplier of the walking speed (and cadence: the feet do not slide).
        direction: ``+1`` walks left to right, ``-1`` right to left (the initial direction).
        seed: draws background, clutter and noise.
        noise_std: standard deviation of the Gaussian pixel noise (0..255 scale).
        motion_blur: blur the person along its velocity (exposure half the frame interval).
        clutter: number of background clutter shapes (rectangles, bars, ellipses, blobs).
        distractor: one of :data:`SYNTH_DISTRACTORS`: ``"none"``, ``"puppet"`` (a second, differently dressed
            person walking the other way, behind the first), ``"torso_arms"`` (sleeves and forearms the colour of
            the torso) or ``"lookalike"`` (a team-mate in the same clothes, 0.92 times the height, jumping on the
            spot behind the first at 3/4 of the frame width, 1/4 when the person starts walking right to left:
            the walker crosses it; it never takes a lateral walking pose, so model building still finds the
            walker).
        colours: overrides of :data:`torchpose.eval.synth.DEFAULT_COLOURS`, ``{part_type or "hair": (r, g, b)}``.
        min_visible: a part counts as ``present`` in the truth only when at least this fraction of its
            in-image area is not hidden by parts drawn in front of it (0 = every part in the image is present;
            0.5 makes the truth, like the MediaPipe references, score only what a camera can see).
    """

    height: int = 240
    width: int = 320
    num_frames: int = 48
    fps: float = 25.0
    person_height: float = 120.0
    motion: str = "walk"
    speed: float = 1.0
    direction: int = 1
    seed: int = 0
    noise_std: float = 4.0
    motion_blur: bool = True
    clutter: int = 12
    distractor: str = "none"
    colours: Optional[Dict[str, Any]] = field(default=None, hash=False)
    min_visible: float = 0.0

    def __post_init__(self):
        self.validate()

    def validate(self) -> "SynthConfig":
        """Raise :class:`SynthConfigError` naming the first bad value; return ``self``."""
        if self.motion not in SYNTH_MOTIONS:
            raise SynthConfigError(f"synth.motion must be one of {', '.join(SYNTH_MOTIONS)}, got {self.motion!r}")
        if self.distractor not in SYNTH_DISTRACTORS:
            raise SynthConfigError(
                f"synth.distractor must be one of {', '.join(SYNTH_DISTRACTORS)}, got {self.distractor!r}"
            )
        if int(self.height) < 16 or int(self.width) < 16:
            raise SynthConfigError(f"synth frame size must be at least 16x16, got {self.width}x{self.height}")
        if int(self.num_frames) < 1:
            raise SynthConfigError(f"synth.num_frames must be >= 1, got {self.num_frames}")
        for name in ("fps", "person_height", "speed"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise SynthConfigError(f"synth.{name} must be > 0, got {getattr(self, name)}")
        if self.direction not in (1, -1):
            raise SynthConfigError(f"synth.direction must be +1 or -1, got {self.direction}")
        if not (math.isfinite(float(self.noise_std)) and float(self.noise_std) >= 0):
            raise SynthConfigError(f"synth.noise_std must be >= 0, got {self.noise_std}")
        if not 0.0 <= float(self.min_visible) <= 1.0:
            raise SynthConfigError(f"synth.min_visible must be in [0, 1], got {self.min_visible}")
        if int(self.clutter) < 0:
            raise SynthConfigError(f"synth.clutter must be >= 0, got {self.clutter}")
        for k, v in dict(self.colours or {}).items():
            if k not in PART_TYPES and k != "hair":
                raise SynthConfigError(
                    f"synth.colours names unknown part type {k!r}; types are {', '.join(PART_TYPES)}, hair"
                )
            try:
                c = [float(x) for x in v]
            except (TypeError, ValueError):
                c = []
            if len(c) != 3 or not all(math.isfinite(x) and 0 <= x <= 255 for x in c):
                raise SynthConfigError(f"synth.colours[{k!r}] must be three numbers in 0..255, got {v!r}")
        return self


def scored_synth() -> SynthConfig:
    """The synthetic clip of ``demo`` and ``tune``: the truth scores only what a camera sees (a part hidden more
    than half is not in it)."""
    return SynthConfig(min_visible=0.5)


@dataclass
class DemoConfig(PipelineConfig):
    """``torchpose demo``: render the built-in synthetic clip, track it, evaluate against its exact truth."""

    output_dir: Any = "${hydra:runtime.output_dir}"
    #: the clip (:func:`scored_synth`)
    synth: SynthConfig = field(default_factory=scored_synth)


@dataclass
class BenchConfig(PipelineConfig):
    """``torchpose bench``: the tracker's speed against a straightforward OpenCV/numpy baseline of its hot
    stages, on synthetic clips (:mod:`torchpose.bench.run`)."""

    #: frame sizes [height, width]; the person is ``person_fraction`` x height tall, and frames are processed at
    #: their input size (processing scale 1.0)
    sizes: List[Any] = field(default_factory=lambda: [[240, 320], [480, 640]])
    #: clip length: 250 frames = 10 s at 25 fps, so that model building (``build.max_frames`` searched frames) is
    #: amortised over the clip as on a real video; 16 is the worst case (every frame searched)
    frames: int = 250
    #: medians over this many repeats of every timing (each timing is already a mean over the clip's frames)
    repeats: int = 1
    person_fraction: float = 0.5
    #: ... but at least this tall (px): model building finds no stylised pose in a 30 px person
    min_person_height: float = 48.0
    #: one untimed short run before the first size (imports, FFT plans, caches)
    warmup: bool = True
    #: also time the baseline's hot stages (false: torchpose only)
    baseline: bool = True
    #: torch and OpenCV threads (null = their defaults); 1 is steadier on a CPU shared with other jobs
    threads: Optional[int] = None
    #: also write the rows as JSON here (null = print only)
    output: Optional[str] = None

    def __post_init__(self):
        super().__post_init__()
        ok = (
            isinstance(self.sizes, list)
            and len(self.sizes) >= 1
            and all(
                isinstance(s, list)
                and len(s) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and v >= 16 for v in s)
                for s in self.sizes
            )
        )
        _need(ok, "sizes", "a list of [height, width] pairs of integers >= 16", self.sizes)
        _int_ge("frames", self.frames, 3)
        _int_ge("repeats", self.repeats, 1)
        _in01("person_fraction", self.person_fraction, lo_open=True)
        _gt0("min_person_height", self.min_person_height, " (pixels)")
        _need(self.threads is None or self.threads >= 1, "threads", ">= 1 or null", self.threads)


@dataclass
class EvaluateConfig:
    """``torchpose evaluate prediction=PATH truth=PATH``: per-part PCP of a poses.json against a truth file (any
    ``truth_format``: :func:`torchpose.eval.datasets.load_references`)."""

    prediction: Any = MISSING
    truth: Any = MISSING
    output_dir: Any = "${hydra:runtime.output_dir}"
    #: a part is correct when both its ends are within this fraction of the truth stick's length (Ferrari et al.)
    pcp_threshold: float = 0.5
    truth_format: str = TrackConfig.truth_format

    def __post_init__(self):
        _choice("truth_format", self.truth_format, TRUTH_FORMATS)
        _need(
            _finite(self.pcp_threshold) and self.pcp_threshold > 0,
            "pcp_threshold",
            "a finite number > 0",
            self.pcp_threshold,
        )


@dataclass
class ExportConfig:
    """``torchpose export prediction=PATH format=coco|dlc_csv [output=PATH]``: a poses.json in another tool's
    format (coco: COKO keypoint results; dlc_csv: a DeepLabCut CSV; :mod:`torchpose.io.export`)."""

    prediction: Any = MISSING
    format: str = MISSING
    #: the output file; null = beside the prediction (poses.json -> poses.coco.json / poses.dlc.csv)
    output: Optional[str] = None
    #: COCO: image_id = frame index + image_id_offset
    image_id_offset: int = 0
    #: COCO: the person category's id
    category_id: int = 1
    #: DeepLabCut: the scorer row's value
    scorer: str = "torchpose"

    def __post_init__(self):
        _choice("format", self.format, EXPORT_FORMATS)


#: ``tune.sampler``: Optuna's samplers (``random``: RandomSampler, ``tpe``: TPESampler), seeded by ``tune.seed``.
TUNE_SAMPLERS: tuple[str, ...] = ("random", "tpe")
#: The sections ``tune.space`` may search: stage 2 and the temporal model (model building runs once per clip).
TUNE_SECTIONS: tuple[str, ...] = ("detect", "motion", "variant")


def _default_space() -> dict[str, Any]:
    """The search space of ``torchpose tune``: the detection thresholds, the second-mode fractions, the annealing
    constant, the motion floor and the bounded-velocity motion (the ranges of ``experiments/tune.py``)."""
    thr = [0.4, 1.0]
    return {
        "detect": {
            "thresholds": {t: list(thr) for t in PART_TYPES},
            "second_mode": {"arm": [0.02, 0.4], "leg": [0.02, 0.4]},
            "k": [0.1, 2.0, "log"],
            "motion_floor": [0.0, 0.9],
        },
        "motion": {"v_max": [2.0, 40.0, "log"], "epsilon": [1.0e-4, 0.3, "log"]},
    }


def space_leaves(space: Any, prefix: str = "") -> dict[str, dict[str, Any]]:
    """``tune.space`` as ``{config key: {"low", "high", "log"} or {"choices"}}``: a leaf is ``[low, high]``
    (uniform), ``[low, high, log]`` (log-uniform), ``{low, high, log: true|false}`` or ``{choices: [...]}``; one
    :class:`ConfigError` line for a bad one."""
    out: dict[str, dict[str, Any]] = {}
    if not isinstance(space, Mapping):
        raise ConfigError(
            f"tune.space{'.' + prefix.rstrip('.') if prefix else ''} must be a mapping, got {_show(space)}"
        )
    for k, v in space.items():
        key = f"{prefix}{k}"
        where = f"tune.space.{key}"
        if isinstance(v, Mapping) and ("low" in v or "high" in v or "choices" in v):
            if "choices" in v:
                ch = v["choices"]
                _need(isinstance(ch, (list, tuple)) and len(ch) >= 1, where + ".choices", "a non-empty list", ch)
                leaf: dict[str, Any] = {"choices": list(ch)}
            else:
                leaf = {"low": v.get("low"), "high": v.get("high"), "log": v.get("log", False)}
                unknown = set(v) - {"low", "high", "log"}
                _need(not unknown, where, "a mapping with keys low, high, log (or choices)", dict(v))
        elif isinstance(v, Mapping):
            out.update(space_leaves(v, f"{key}."))
            continue
        elif isinstance(v, (list, tuple)) and (len(v) == 2 or len(v) == 3 and v[2] == "log"):
            leaf = {"low": v[0], "high": v[1], "log": len(v) == 3}
        else:
            raise ConfigError(f"{where} must be [low, high], [low, high, log] or {{choices: [...]}}, got {_show(v)}")
        if "low" in leaf:
            lo, hi = leaf["low"], leaf["high"]
            _need(_finite(lo) and _finite(hi) and lo < hi, where, "a range low < high of finite numbers", [lo, hi])
            _need(isinstance(leaf["log"], bool), where + ".log", "true or false", leaf["log"])
            _need(not leaf["log"] or lo > 0, where, "a range of numbers > 0 (log: true)", [lo, hi])
        section = key.split(".")[0]
        _need(
            section in TUNE_SECTIONS,
            where,
            f"a key of {', '.join(TUNE_SECTIONS)} (model building runs once per clip and is not searched)",
            key,
        )
        hint = _optional(_hint_at(PipelineConfig, _path(key)))
        if hint is None:
            raise ConfigError(f"{where}: {key} is not a config key")
        if "low" in leaf:
            _need(hint in (float, int), where, f"a number key ({key} is {_describe(hint)})", key)
        out[key] = leaf
    return out


@dataclass
class TuneConfig:
    """``tune``: what ``torchpose tune`` searches and on which clips (:mod:`torchpose.tune`)."""

    #: the labelled clips: a list of videos, clip folders, folders of them and built-in synthetic clips
    #: ``synthetic:<motion>[:<distractor>[:<seed>]]`` (rendered into ``output_dir/synthetic/`` from ``tune.synth``
    #: with their exact truths), or one folder
    clips: Any = MISSING
    #: the truths of the other clips: a folder of ``<stem>.json`` (``.csv``, ...; matched by name as
    #: ``track truth=FOLDER``), or one file for one clip
    truth: Optional[str] = None
    #: trials in all: a rerun into the same ``output_dir`` resumes the study and runs only the missing ones
    trials: int = 40
    #: random (draws that do not look at the scores: the leave-one-clip-out report is exact) or tpe
    sampler: str = "tpe"
    seed: int = 0
    #: also report leave-one-clip-out: for each clip the trial best on the others, scored on it (folds.csv)
    folds: bool = False
    #: the preset's name: ``output_dir/preset/<name>.yaml``
    name: str = "tuned"
    #: the search space, by config key: ``[low, high]`` (uniform), ``[low, high, log]`` (log-uniform) or
    #: ``{choices: [...]}``; ``tune.space.motion.v_max=[4,30]`` changes a range, ``+tune.space.detect.bandwidth=[..]``
    #: adds a key
    space: Dict[str, Any] = field(default_factory=_default_space)
    #: the synthetic clips' settings (a ``synthetic:`` name sets the motion, distractor and seed; the person height
    #: is their ``processing.input_person_height``)
    synth: SynthConfig = field(default_factory=scored_synth)
    #: score each clip on at most this many frames per trial: ``tune.runs`` runs of consecutive frames spread evenly
    #: over the frames where its truth sees someone, each tracked on its own (model building still sees the whole
    #: clip); null = every frame, one run
    frames: Optional[int] = None
    runs: int = 4

    def __post_init__(self):
        _int_ge("tune.trials", self.trials, 1)
        if self.frames is not None:
            _int_ge("tune.frames", self.frames, 1)
        _int_ge("tune.runs", self.runs, 1)
        _choice("tune.sampler", self.sampler, TUNE_SAMPLERS)
        _need(isinstance(self.seed, int) and not isinstance(self.seed, bool), "tune.seed", "an integer", self.seed)
        _need(
            isinstance(self.name, str) and re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9_.-]*", self.name) is not None,
            "tune.name",
            "a file name (letters, digits, _ . -)",
            self.name,
        )
        _need(bool(space_leaves(self.space)), "tune.space", "a mapping with at least one key to search", self.space)


@dataclass
class TuneCommandConfig(PipelineConfig):
    """``torchpose tune tune.clips=[...] tune.truth=FOLDER output_dir=DIR``: search detection and temporal
    parameters on labelled clips with Optuna; writes the best setting as a preset."""

    output_dir: Any = "${hydra:runtime.output_dir}"
    truth_format: str = TrackConfig.truth_format
    tune: TuneConfig = field(default_factory=TuneConfig)

    def __post_init__(self):
        super().__post_init__()
        _choice("truth_format", self.truth_format, TRUTH_FORMATS)


#: Each command's config.
COMMANDS: dict[str, type] = {
    "track": TrackConfig,
    "build": BuildCommandConfig,
    "demo": DemoConfig,
    "bench": BenchConfig,
    "evaluate": EvaluateConfig,
    "export": ExportConfig,
    "tune": TuneCommandConfig,
}
#: The config of each section of :class:`PipelineConfig`.
SECTIONS: dict[str, type] = {
    "body": BodyConfig,
    "build": BuildConfig,
    "detect": DetectConfig,
    "motion": MotionConfig,
    "variant": VariantConfig,
    "processing": ProcessingConfig,
}


# -- Hydra ---------------------------------------------------------------------------------------------------


def conf_dir() -> str:
    """The folder of the Hydra configs (the ``motion``, ``variant`` and ``preset`` groups and one primary config
    per command): the repository's ``conf/`` (editable install) or the packaged copy (``torchpose.conf``).
    The command configs are registered in Hydra's ConfigStore first (:func:`register`)."""
    register()
    repo = Path(__file__).resolve().parents[2] / "conf"
    if (repo / "common.yaml").is_file():
        return str(repo)
    from importlib.resources import files

    return str(files("torchpose.conf"))


_REGISTERED = False


def register() -> None:
    """Store each command's config in Hydra's ConfigStore as ``<command>_schema`` (the first entry of the
    defaults list of ``conf/<command>.yaml``). Idempotent; importing ``torchpose.conf`` calls it."""
    global _REGISTERED
    if _REGISTERED:
        return
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for name, node in COMMANDS.items():
        cs.store(name=f"{name}_schema", node=node)
    _REGISTERED = True


def load(command: str, overrides: Sequence[str] = ()) -> Any:
    """The config of ``command`` composed from ``conf/`` with Hydra ``overrides``, as its dataclass (e.g.
    :class:`TrackConfig`); ``${hydra:...}`` values (``output_dir``) are left to the caller (``None``).

    Raises:
        ConfigError: one line for an unknown key or group option, a value of the wrong type or out of range.
    """
    return typed(compose(command, overrides), COMMANDS[command])


_HYDRA: Any = None  # the GlobalHydra of compose(): its config loader keeps what it has read


def compose(command: str, overrides: Sequence[str] = ()) -> DictConfig:
    """The composed (typed) DictConfig of ``command`` with ``overrides``, outside a Hydra app or inside one (its
    own Hydra state is put back afterwards); one :class:`ConfigError` line for an override Hydra rejects."""
    from hydra import compose as hcompose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.singleton import Singleton
    from hydra.errors import HydraException

    global _HYDRA
    if command not in COMMANDS:
        raise ConfigError(f"unknown command {command!r}; choose one of {', '.join(COMMANDS)}")
    path = conf_dir()
    theirs = Singleton._instances.pop(GlobalHydra, None)  # a Hydra app's (or another initialize's) state
    try:
        if _HYDRA is None:
            initialize_config_dir(path, version_base="1.3", job_name=command)
            _HYDRA = Singleton._instances[GlobalHydra]
        Singleton._instances[GlobalHydra] = _HYDRA
        return hcompose(command, overrides=list(overrides))
    except (HydraException, OmegaConfBaseException) as e:
        raise ConfigError(compose_error(e, COMMANDS[command])) from None
    finally:
        Singleton._instances.pop(GlobalHydra, None)
        if theirs is not None:
            Singleton._instances[GlobalHydra] = theirs


def compose_error(e: BaseException, schema: type) -> str:
    """One line for a Hydra / OmegaConf composition error: the key, what it allows and the value where the
    error names them (an unknown key, a value of the wrong type, a deletion), else the error's text on one line."""
    cause: BaseException | None = e
    while cause is not None and not isinstance(cause, OmegaConfBaseException):
        cause = cause.__cause__ or cause.__context__
    text = " ".join(ln.strip() for ln in str(e).splitlines() if ln.strip())
    override = re.search(r"Could not override '([^']+)'", text)
    msg = str(cause).splitlines()[0] if isinstance(cause, OmegaConfBaseException) and str(cause) else ""
    key = (getattr(cause, "full_key", None) or "") if cause is not None else ""
    if "does not support deletion" in msg:
        return f"cannot delete {key}: every key has a default (torchpose/core/config.py); set it instead"
    if "Ambiguous value for argument" in text:
        arg = re.search(r"Ambiguous value for argument '([^']+)'", text)
        return (
            f"ambiguous value {arg.group(1) if arg else ''}: add --multirun to sweep over it, write "
            "key=[a,b] for a list or quote it for a string"
        )
    if re.search(r"Key '[^']+' (?:is )?not in", msg) or "not in struct" in text:
        m = re.search(r"Key '([^']+)' (?:is )?not in", msg)
        missing = key or (m.group(1) if m else "")
        full = override.group(1) if override else (missing or "?")
        parent = missing.rsplit(".", 1)[0] if "." in missing else ""
        node = _hint_at(schema, _path(parent)) if parent else schema
        if typing.get_origin(_optional(node)) in (dict, Dict):  # a free mapping (motion.per_part): add with +
            plus = re.search(r"To append to your config use (\S+)", text)
            return f"{missing} is not set; add it with {plus.group(1) if plus else '+' + full + '=...'}"
        keys = [f.name for f in dataclasses.fields(node)] if dataclasses.is_dataclass(node) else []
        has = f" ({parent or 'the top level'} has: {', '.join(keys)})" if keys else ""
        return f"unknown config key {full}{has}"
    if isinstance(cause, OmegaConfBaseException) and key:
        hint = _hint_at(schema, _path(key))
        value = getattr(cause, "value", None)
        if value is None:
            mv = re.search(r"Value '([^']*)'", msg)
            value = mv.group(1) if mv else None
        if hint is not None:
            return f"{key} must be {_describe(hint)}, got {_show(value)}"
        return f"config value {key}: {msg}"
    return text or type(e).__name__


def _optional(hint: Any) -> Any:
    """``X`` of ``Optional[X]``; other hints as they are."""
    if typing.get_origin(hint) is typing.Union:
        rest = [a for a in typing.get_args(hint) if a is not type(None)]
        return rest[0] if len(rest) == 1 else hint
    return hint


def _describe(hint: Any) -> str:
    """What a type hint allows, in words."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Union:
        rest = [a for a in args if a is not type(None)]
        return f"{' or '.join(_describe(a) for a in rest)} or null"
    if hint is float:
        return "a number"
    if hint is int:
        return "an integer"
    if hint is bool:
        return "true or false"
    if hint is str:
        return "a string"
    if origin in (list, List) or hint is list:
        return "a list"
    if dataclasses.is_dataclass(hint):
        return f"a mapping with keys {', '.join(f.name for f in dataclasses.fields(hint))}"
    if origin in (dict, Dict) or hint is dict:
        return "a mapping"
    return "a value"


def _path(full_key: str) -> list:
    """``"body.sizes[0].x"`` -> ``["body", "sizes", 0, "x"]``."""
    out: list = []
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", full_key):
        out.append(int(part[1:-1]) if part.startswith("[") else part)
    return out


def _hint_at(schema: type, path: list) -> Any:
    """The type hint of the schema field at ``path`` (``None`` when it leaves the dataclasses)."""
    hint: Any = schema
    for p in path:
        if dataclasses.is_dataclass(hint) and isinstance(p, str):
            hints = typing.get_type_hints(hint)
            if p not in hints:
                return None
            hint = hints[p]
        elif typing.get_origin(hint) in (list, List) and isinstance(p, int):
            hint = (typing.get_args(hint) or (Any,))[0]
        elif typing.get_origin(hint) in (dict, Dict):
            hint = (typing.get_args(hint) or (str, Any))[1]
        else:
            return None
    return hint


def _value_at(plain: Any, path: list, default: Any) -> Any:
    for p in path:
        try:
            plain = plain[p]
        except (KeyError, IndexError, TypeError):
            return default
    return plain


def _check_keys(node: DictConfig, plain: dict, prefix: str) -> None:
    """Unknown keys and mappings / lists in the wrong place, against the structured ``node``."""
    for k, v in plain.items():
        key = f"{prefix}{k}"
        if k not in node.keys():  # (``in node`` is False for a key whose value is ``???``)
            where = prefix.rstrip(".") or "the top level"
            raise ConfigError(f"unknown config key {key} ({where} has: {', '.join(map(str, node.keys()))})")
        child = node._get_node(k)
        if isinstance(child, DictConfig) and dataclasses.is_dataclass(OmegaConf.get_type(child)):
            _need(isinstance(v, Mapping), key, f"a mapping with keys {', '.join(map(str, child.keys()))}", v)
            _check_keys(child, v, f"{key}.")
        elif isinstance(child, DictConfig):
            _need(isinstance(v, Mapping) or (v is None and child._is_optional()), key, "a mapping", v)
        elif isinstance(child, ListConfig):
            _need(isinstance(v, list) or (v is None and child._is_optional()), key, "a list", v)


def _plain(cfg: Any, prefix: str) -> Any:
    """A config (DictConfig, mapping or dataclass) as plain containers, interpolations resolved; a ``${hydra:...}``
    value outside a Hydra job (``output_dir`` composed by :func:`compose`) becomes ``None``."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        cfg = OmegaConf.structured(cfg)
    try:
        node = cfg if isinstance(cfg, (DictConfig, ListConfig)) else OmegaConf.create(dict(cfg))
        return OmegaConf.to_container(node, resolve=True, throw_on_missing=False)
    except OmegaConfBaseException:
        pass
    raw = OmegaConf.to_container(node, resolve=False, throw_on_missing=False)

    def drop(v):
        if isinstance(v, dict):
            return {k: drop(x) for k, x in v.items()}
        if isinstance(v, list):
            return [drop(x) for x in v]
        return None if isinstance(v, str) and v.startswith("${hydra:") else v

    try:
        return OmegaConf.to_container(OmegaConf.create(drop(raw)), resolve=True, throw_on_missing=False)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        raise ConfigError(f"config value {prefix}{key}: {str(e).splitlines()[0]}") from None


def typed(cfg: Any, schema: type = PipelineConfig, prefix: str = "") -> Any:
    """``cfg`` (a composed DictConfig, a partial mapping or a dataclass) as the dataclass ``schema``: missing keys
    take the defaults of this module, and every value is checked. For ``PipelineConfig`` a command's own keys
    (``video``, ``synth``, ...; those of a structured config that extends it) are left out, any other unknown
    key is an error.

    Args:
        cfg: the config; ``None`` = every default.
        schema: a dataclass of this module (:data:`COMMANDS`, :data:`SECTIONS`, ``PipelineConfig``, ...).
        prefix: the key of ``cfg`` in the whole tree (``"detect."`` for a section), for the messages.

    Raises:
        ConfigError: one line naming the key: an unknown key, a missing mandatory value (``???``), a value of the
            wrong type or out of range.
    """
    if isinstance(cfg, schema):
        return cfg
    if cfg is None:
        cfg = {}
    if isinstance(cfg, DictConfig) and not prefix and _is_a(OmegaConf.get_type(cfg), schema):
        _unknown_keys(cfg, "")  # Hydra's ``+key=value`` adds keys the schema lacks
        fast = _to_object(cfg)  # composed against this schema already: its types are checked
        if fast is not None:
            return fast
    if not isinstance(cfg, (Mapping, DictConfig)) and not dataclasses.is_dataclass(cfg):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a mapping, got {_show(cfg)}")
    plain = _plain(cfg, prefix)
    plain.pop("hydra", None)
    if prefix == "" and schema is PipelineConfig:  # a command's config: its pipeline sections
        kind = OmegaConf.get_type(cfg) if isinstance(cfg, DictConfig) else type(cfg)
        others = {
            f.name for c in (*COMMANDS.values(), kind) if dataclasses.is_dataclass(c) for f in dataclasses.fields(c)
        }
        names = {f.name for f in dataclasses.fields(schema)}
        plain = {k: v for k, v in plain.items() if k in names or k not in others}  # a key no command has: reported
    try:
        base = OmegaConf.structured(schema)
        _check_keys(base, plain, prefix)
        merged = OmegaConf.merge(base, plain)
        return OmegaConf.to_object(merged)
    except ConfigError as e:  # one line, whatever omegaconf added on the way
        raise ConfigError(str(e).splitlines()[0] if str(e) else "invalid config") from None
    except MissingMandatoryValue as e:
        key = f"{prefix}{getattr(e, 'full_key', None) or '?'}"
        raise ConfigError(f"{key} is missing: set {key}=...") from None
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or ""
        path = _path(key)
        hint = _hint_at(schema, path) if key else None
        if hint is None:
            raise ConfigError(f"config value {prefix}{key or '?'}: {str(e).splitlines()[0]}") from None
        value = _value_at(plain, path, getattr(e, "value", None))
        raise ConfigError(f"{prefix}{key} must be {_describe(hint)}, got {_show(value)}") from None


def _unknown_keys(node: DictConfig, prefix: str) -> None:
    """Raise one :class:`ConfigError` line for a key of the typed ``node`` that its dataclass does not have."""
    t = OmegaConf.get_type(node)
    if not dataclasses.is_dataclass(t):
        return
    names = [f.name for f in dataclasses.fields(t)]
    for k in node.keys():
        if k not in names:
            where = prefix.rstrip(".") or "the top level"
            raise ConfigError(f"unknown config key {prefix}{k} ({where} has: {', '.join(names)})")
        child = node._get_node(k)
        if isinstance(child, DictConfig) and not child._is_none() and not child._is_missing():
            _unknown_keys(child, f"{prefix}{k}.")


def _is_a(t: Any, schema: type) -> bool:
    return isinstance(t, type) and issubclass(t, schema)


def _to_object(cfg: DictConfig) -> Any:
    """``OmegaConf.to_object(cfg)`` (the dataclasses' range checks run); outside a Hydra job a top-level
    ``${hydra:...}`` value (``output_dir``) that nothing resolves is None. None where that fails otherwise (a
    missing value): :func:`typed`'s full path then reports it."""

    def obj(c):
        try:
            return OmegaConf.to_object(c)
        except ConfigError as e:
            raise ConfigError(str(e).splitlines()[0] if str(e) else "invalid config") from None
        except OmegaConfBaseException:
            return None

    out = obj(cfg)
    hydra_only = [k for k in cfg if OmegaConf.is_interpolation(cfg, k) and "${hydra:" in str(cfg._get_node(k)._value())]
    if out is not None or not hydra_only:
        return out
    cfg = cfg.copy()
    for k in hydra_only:
        cfg[k] = None
    return obj(cfg)


def validate(cfg: Any, command: str) -> Any:
    """:func:`typed` for a command's composed config (``COMMANDS[command]``): the typed config, or one
    :class:`ConfigError` line."""
    return typed(cfg, COMMANDS[command])
