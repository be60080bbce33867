"""Structured configs: dataclasses mirroring the config tree of ``conf/`` (``track``, ``build``, ``demo`` and
``bench``, which compose ``common.yaml``: body, build, detect, motion, variant, processing, ...).

:func:`validate` is the command line's first check of a composed config, before any work: it merges the
config into ``OmegaConf.structured(schema)`` (an unknown key or a value of the wrong type is one line,
not an omegaconf traceback) and builds the dataclasses (``OmegaConf.to_object``), whose ``__post_init__``
checks every range. Each problem is one :class:`~torchpose.core.errors.ConfigError` line naming the key, what is
allowed and the bad value, e.g. ``detect.thresholds.torso must be > 0 (a fraction of an empty part's cost),
got -0.5``. The stages keep their own checks (``check_build_config``, ``check_detect_config``,
``motion_params``, ``check_variant``, ``Body.from_height``) as a second line for callers from Python.

Only the top-level group dataclasses (:class:`BodySchema`, :class:`BuildSchema`, ...) and the command
schemas have a ``__post_init__``: they check their whole subtree, so every message carries the full key.
Values that can be null or of varying shape are ``Optional`` / ``Any`` (``video``, ``body.sizes``,
``body.trees``, ``motion.per_part``, ``build.score_normalised``, ``bench.sizes``) and checked by hand.
tests/test_schema.py keeps the schema and ``conf/`` in sync (every key of every composed config is here).

Example:
    >>> from omegaconf import OmegaConf
    >>> validate(OmegaConf.create({"video": "clip.mp4", "output_dir": "out", "detect": {"k": 0}}), "track")
    Traceback (most recent call last):
    ...
    torchpose.core.errors.ConfigError: detect.k must be > 0, got 0.0
"""

from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf
from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

from torchpose.core.errors import ConfigError

__all__ = ["SCHEMAS", "TrackSchema", "BuildCommandSchema", "DemoSchema", "BenchSchema", "BodySchema",
           "BuildSchema", "DetectSchema", "MotionSchema", "VariantSchema", "ProcessingSchema", "SECTIONS",
           "validate", "validate_section", "command_of"]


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


def _int_ge(key: str, v: Any, m: int) -> None:
    _need(isinstance(v, int) and not isinstance(v, bool) and v >= m, key, f">= {m}", v)


def _choice(key: str, v: Any, options: typing.Sequence[str]) -> None:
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


# -- body ----------------------------------------------------------------------------------------------------


@dataclass
class PartProportion:
    length: float = MISSING
    width: float = MISSING


def _prop(length: float, width: float):
    return field(default_factory=lambda: PartProportion(length, width))


@dataclass
class ProportionsSchema:
    torso: PartProportion = _prop(0.30, 0.50)
    head: PartProportion = _prop(0.18, 0.65)
    upper_arm: PartProportion = _prop(0.165, 0.32)
    lower_arm: PartProportion = _prop(0.145, 0.30)
    upper_leg: PartProportion = _prop(0.22, 0.38)
    lower_leg: PartProportion = _prop(0.22, 0.32)


@dataclass
class HingesSchema:
    head: float = 0.0
    upper_arm: float = 0.05
    lower_arm: float = 1.0
    upper_leg: float = 1.0
    lower_leg: float = 1.0


@dataclass
class BodySchema:
    """``body``: conf/body/default.yaml."""

    person_height: float = 120.0
    proportions: ProportionsSchema = field(default_factory=ProportionsSchema)
    #: ``{part_type: {length?, width?}}`` in pixels
    sizes: Dict[str, Any] = field(default_factory=dict)
    hinges: HingesSchema = field(default_factory=HingesSchema)
    #: ``{stylised: [[child, parent], ...], single: [...]}``
    trees: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        from torchpose.core.body import PART_TYPES, Tree

        _gt0("body.person_height", self.person_height)
        for t in PART_TYPES:
            p = getattr(self.proportions, t)
            _gt0(f"body.proportions.{t}.length", p.length, " (a fraction of body.person_height)")
            _gt0(f"body.proportions.{t}.width", p.width, " (a fraction of the part's length)")
        for t, over in self.sizes.items():
            if t not in PART_TYPES:
                raise ConfigError(f"body.sizes names unknown part type {t!r}; types are {', '.join(PART_TYPES)}")
            _need(isinstance(over, dict) and set(over) <= {"length", "width"}, f"body.sizes.{t}",
                  "a mapping {length, width} (pixels)", over)
            for k, v in over.items():
                _gt0(f"body.sizes.{t}.{k}", v, " (pixels)")
        for f in dataclasses.fields(self.hinges):
            _in01(f"body.hinges.{f.name}", getattr(self.hinges, f.name))
        for name in ("stylised", "single") if self.trees else ():  # none given: Body's built-in trees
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
class EdgesSchema:
    sigma: float = 1.0
    elongation: float = 3.0
    threshold: float = 0.08
    num_bins: int = 24


@dataclass
class ChamferThresholdsSchema:
    torso: float = 4.0
    head: float = 4.0
    arm: float = 4.0
    leg: float = 4.0


@dataclass
class ChamferSchema:
    num_orient: int = 12
    tolerance_bins: int = 1
    max_distance: float = 16.0
    short_sides: bool = False
    thresholds: ChamferThresholdsSchema = field(default_factory=ChamferThresholdsSchema)
    max_candidates: int = 200
    per_orientation: bool = True
    prune_orientations: bool = True
    frame_chunk: int = 4
    stride: int = 1
    refine_frames: int = 4


@dataclass
class StylisedConstraintsSchema:
    joint_tol: float = 0.35
    torso_tol: float = 20.0
    head_tol: float = 30.0
    elbow_tol: float = 45.0
    side_margin: float = 60.0
    leg_order: float = 10.0
    upper_leg_max: float = 60.0
    lower_leg_max: float = 75.0
    same_side_tol: float = 30.0
    knee_sep: float = 0.25
    ankle_sep: float = 0.5


@dataclass
class AppearanceSchema:
    space: str = "rgb"
    negatives: str = "background+parts"
    max_negatives: int = 50000


@dataclass
class ForegroundSchema:
    enabled: bool = True
    num_frames: int = 15
    moving_threshold: float = 0.15
    align: bool = False
    max_shift: float = 0.1
    moving_camera: str = "local"
    local_offsets: List[int] = field(default_factory=lambda: [-24, -16, -8, 8, 16, 24])
    local_radius: int = 2
    local_sigma: float = 0.15
    local_min_inliers: int = 40


@dataclass
class BuildSchema:
    """``build``: conf/build/default.yaml (ranges as :func:`torchpose.stage1.build.check_build_config`)."""

    enabled: bool = True
    frame_stride: Optional[int] = None
    max_frames: int = 48
    scale_factors: List[float] = field(default_factory=lambda: [0.75, 0.87, 1.0, 1.15, 1.3])
    scale_by: str = "frame_score"
    edges: EdgesSchema = field(default_factory=EdgesSchema)
    chamfer: ChamferSchema = field(default_factory=ChamferSchema)
    k: float = 1.0
    num_samples: int = 2000
    constraints: StylisedConstraintsSchema = field(default_factory=StylisedConstraintsSchema)
    leg_colour_similarity: bool = False
    leg_colour_max_distance: float = 0.25
    #: true, false or part_mean
    score_normalised: Any = True
    appearance: AppearanceSchema = field(default_factory=AppearanceSchema)
    foreground: ForegroundSchema = field(default_factory=ForegroundSchema)

    def __post_init__(self):
        from torchpose.model.appearance import COLOUR_SPACES
        from torchpose.stage1.frames import SCALE_BY

        _need(_is_num(self.k) and self.k > 0, "build.k", "> 0", self.k)
        _int_ge("build.num_samples", self.num_samples, 1)
        _int_ge("build.max_frames", self.max_frames, 1)
        _need(self.frame_stride is None or self.frame_stride >= 1, "build.frame_stride", ">= 1 or null", self.frame_stride)
        _factors("build.scale_factors", self.scale_factors)
        _choice("build.scale_by", self.scale_by, SCALE_BY)
        _need(self.score_normalised in (True, False, "part_mean"), "build.score_normalised",
              "true, false or part_mean", self.score_normalised)
        e = self.edges
        _gt0("build.edges.sigma", e.sigma, " (pixels)")
        _gt0("build.edges.elongation", e.elongation)
        _need(_is_num(e.threshold) and e.threshold >= 0, "build.edges.threshold", ">= 0", e.threshold)
        _need(e.num_bins >= 2 and e.num_bins % 2 == 0, "build.edges.num_bins", "even and >= 2", e.num_bins)
        c = self.chamfer
        _int_ge("build.chamfer.num_orient", c.num_orient, 2)
        top = (e.num_bins // 2 - 1) // 2
        _need(0 <= c.tolerance_bins <= top, "build.chamfer.tolerance_bins",
              f"in [0, {top}] (with build.edges.num_bins={e.num_bins})", c.tolerance_bins)
        _gt0("build.chamfer.max_distance", c.max_distance, " (pixels)")
        for f in dataclasses.fields(c.thresholds):
            v = getattr(c.thresholds, f.name)
            _gt0(f"build.chamfer.thresholds.{f.name}", v, " (pixels)", finite=False)
        _int_ge("build.chamfer.max_candidates", c.max_candidates, 1)
        _int_ge("build.chamfer.frame_chunk", c.frame_chunk, 1)
        _int_ge("build.chamfer.stride", c.stride, 1)
        _int_ge("build.chamfer.refine_frames", c.refine_frames, 0)
        _finite_fields("build.constraints", self.constraints,
                       nonneg=("joint_tol", "torso_tol", "head_tol", "elbow_tol", "upper_leg_max", "lower_leg_max",
                               "same_side_tol", "knee_sep", "ankle_sep"))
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
        _need(len(g.local_offsets) >= 1 and all(isinstance(o, int) and o != 0 for o in g.local_offsets),
              "build.foreground.local_offsets", "a list of non-zero frame offsets", g.local_offsets)
        _int_ge("build.foreground.local_radius", g.local_radius, 0)
        _gt0("build.foreground.local_sigma", g.local_sigma)
        _int_ge("build.foreground.local_min_inliers", g.local_min_inliers, 4)


# -- detect (stage 2) ----------------------------------------------------------------------------------------


@dataclass
class DetectThresholdsSchema:
    torso: float = 0.65
    head: float = 0.7
    upper_arm: float = 0.75
    lower_arm: float = 0.75
    upper_leg: float = 0.75
    lower_leg: float = 0.75


@dataclass
class SecondModeSchema:
    arm: float = 0.1
    leg: float = 0.1


@dataclass
class GeneralConstraintsSchema:
    joint_tol: float = 0.25
    joint_weight: float = 1.0
    head_tol: float = 60.0
    head_weight: float = 1.0
    away_weight: float = 1.0
    lower_leg_away_weight: float = 1.0
    wrist_radius: float = 0.5
    wrist_weight: float = 2.0


@dataclass
class DetectSchema:
    """``detect``: conf/detect/default.yaml (ranges as :func:`torchpose.stage2.detect.check_detect_config`)."""

    units: str = "relative"
    k: float = 0.5
    num_orient: int = 12
    flank_weight: str = "balanced"
    spread: str = "variance"
    binarize: Optional[float] = None
    thresholds: DetectThresholdsSchema = field(default_factory=DetectThresholdsSchema)
    max_candidates: int = 300
    num_samples: int = 1000
    mixture: bool = True
    bandwidth: float = 0.3
    bandwidth_unit: str = "part"
    first_mode: float = 0.0
    second_mode: SecondModeSchema = field(default_factory=SecondModeSchema)
    motion_floor: float = 0.3
    temporal_smoothing: bool = False
    fuse_foreground: str = "multiply"
    fuse_moving_foreground: bool = False
    scale_prior: float = 0.0
    scale_search_below: Optional[float] = -1.0
    scale_factors: List[float] = field(default_factory=lambda: [0.7, 0.85, 1.0, 1.2, 1.4])
    stride: int = 2
    frame_chunk: int = 4
    constraints: GeneralConstraintsSchema = field(default_factory=GeneralConstraintsSchema)

    def __post_init__(self):
        _choice("detect.units", self.units, ("relative", "thesis"))
        _need(_is_num(self.k) and self.k > 0, "detect.k", "> 0", self.k)
        _int_ge("detect.num_samples", self.num_samples, 1)
        _int_ge("detect.max_candidates", self.max_candidates, 1)
        _int_ge("detect.num_orient", self.num_orient, 1)
        _choice("detect.flank_weight", self.flank_weight, ("thesis", "balanced"))
        _choice("detect.spread", self.spread, ("variance", "std"))
        if self.binarize is not None:
            _in01("detect.binarize", self.binarize, hi_open=True)
        for f in dataclasses.fields(self.thresholds):
            v = getattr(self.thresholds, f.name)
            if self.units == "relative":
                _need(_is_num(v) and v > 0, f"detect.thresholds.{f.name}",
                      "> 0 (a fraction of an empty part's cost)", v)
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
            _need(_is_num(self.scale_search_below) and math.isfinite(self.scale_search_below),
                  "detect.scale_search_below", "null or a finite number", self.scale_search_below)
            _need(len(self.scale_factors) == 1 or 1.0 in [float(v) for v in self.scale_factors],
                  "detect.scale_factors", "to contain 1.0 when detect.scale_search_below is set", self.scale_factors)
        _int_ge("detect.frame_chunk", self.frame_chunk, 1)
        _int_ge("detect.stride", self.stride, 1)
        _finite_fields("detect.constraints", self.constraints,
                       nonneg=("joint_tol", "joint_weight", "head_tol", "head_weight", "away_weight",
                               "lower_leg_away_weight", "wrist_radius", "wrist_weight"))


# -- motion, variant, processing -----------------------------------------------------------------------------


@dataclass
class MotionSchema:
    """``motion``: one of conf/motion/*.yaml; the keys a model does not use keep
    :class:`torchpose.model.motion.MotionParams`'s defaults. Ranges and messages: :func:`torchpose.model.motion.motion_params`."""

    model: str = "none"
    v_max: float = 8.0
    epsilon: float = 1.0e-3
    sigma_x: float = 10.0
    sigma_y: float = 10.0
    kappa: float = 2.0
    #: ``{part type or arm/leg: {key: value}}``
    per_part: Dict[str, Any] = field(default_factory=dict)
    #: none | torso_velocity (where the previous placements are compared)
    predict: str = "none"
    #: arms' and legs' v_max / sigma_x / sigma_y = limb_scale x the shared ones (before per_part)
    limb_scale: float = 1.0

    def __post_init__(self):
        from torchpose.model.motion import MotionParams

        known = {f.name for f in dataclasses.fields(MotionParams)}
        MotionParams(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name in known})


@dataclass
class VariantSchema:
    """``variant``: one of conf/variant/*.yaml."""

    name: str = "single_frame"

    def __post_init__(self):
        from torchpose.temporal.priors import check_variant

        check_variant(self.name)


@dataclass
class ProcessingSchema:
    """``processing``: the processing scale (conf/common.yaml)."""

    person_height: Optional[float] = 120.0
    max_side: Optional[int] = 960
    input_person_height: Optional[float] = None
    person_fraction: float = 0.45

    def __post_init__(self):
        for k in ("person_height", "input_person_height"):
            v = getattr(self, k)
            _need(v is None or (_finite(v) and v > 0), f"processing.{k}", "a finite number > 0 (or null)", v)
        _need(self.max_side is None or self.max_side >= 0, "processing.max_side",
              "an integer >= 0 (pixels; 0 or null = no limit)", self.max_side)
        _in01("processing.person_fraction", self.person_fraction, lo_open=True)


@dataclass
class BatchSchema:
    resume: bool = True


# -- the commands --------------------------------------------------------------------------------------------


@dataclass
class CommonSchema:
    """The keys of conf/common.yaml, in every pipeline command."""

    body: BodySchema = field(default_factory=BodySchema)
    build: BuildSchema = field(default_factory=BuildSchema)
    detect: DetectSchema = field(default_factory=DetectSchema)
    motion: MotionSchema = field(default_factory=MotionSchema)
    variant: VariantSchema = field(default_factory=VariantSchema)
    device: str = "auto"
    chunk_size: int = 16
    seed: int = 0
    retain_freed_memory: bool = True
    processing: ProcessingSchema = field(default_factory=ProcessingSchema)

    def __post_init__(self):
        _need(re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device.lower()) is not None, "device",
              "auto, cpu, cuda or cuda:N", self.device)
        _need(self.chunk_size >= 1, "chunk_size", "an integer >= 1", self.chunk_size)
        _need(-(2**63) <= self.seed < 2**63 - 1, "seed", "an integer in [-2**63, 2**63 - 1)", self.seed)


@dataclass
class TrackSchema(CommonSchema):
    """``torchpose track``: conf/track.yaml."""

    video: Any = MISSING
    output_dir: Any = MISSING
    overlay: bool = True
    batch: BatchSchema = field(default_factory=BatchSchema)


@dataclass
class BuildCommandSchema(CommonSchema):
    """``torchpose build``: conf/build.yaml."""

    video: Any = MISSING
    output_dir: Any = MISSING


@dataclass
class SynthSchema:
    """``synth`` of ``torchpose demo``: the fields of :class:`torchpose.eval.synth.SynthConfig` (which checks them)."""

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
    colours: Optional[Dict[str, Any]] = None
    min_visible: float = 0.0


@dataclass
class DemoSchema(CommonSchema):
    """``torchpose demo``: conf/demo.yaml."""

    output_dir: Any = MISSING
    synth: SynthSchema = field(default_factory=SynthSchema)

    def __post_init__(self):
        super().__post_init__()
        from torchpose.eval.synth import SynthConfig

        SynthConfig(**dataclasses.asdict(self.synth)).validate()


@dataclass
class BenchSchema(CommonSchema):
    """``torchpose bench``: conf/bench.yaml (ranges as :func:`torchpose.bench.run.cmd_bench`)."""

    sizes: List[Any] = field(default_factory=lambda: [[240, 320], [480, 640]])
    frames: int = 16
    repeats: int = 3
    person_fraction: float = 0.5
    min_person_height: float = 48.0
    warmup: bool = True
    baseline: bool = True
    threads: Optional[int] = None
    output: Optional[str] = None

    def __post_init__(self):
        super().__post_init__()
        ok = len(self.sizes) >= 1 and all(isinstance(s, list) and len(s) == 2 and all(
            isinstance(v, int) and not isinstance(v, bool) and v >= 16 for v in s) for s in self.sizes)
        _need(ok, "sizes", "a list of [height, width] pairs of integers >= 16", self.sizes)
        _int_ge("frames", self.frames, 3)
        _int_ge("repeats", self.repeats, 1)
        _in01("person_fraction", self.person_fraction, lo_open=True)
        _gt0("min_person_height", self.min_person_height, " (pixels)")
        _need(self.threads is None or self.threads >= 1, "threads", ">= 1 or null", self.threads)


#: The schema of each command whose config composes the pipeline sections (conf/common.yaml).
SCHEMAS: dict[str, type] = {"track": TrackSchema, "build": BuildCommandSchema, "demo": DemoSchema,
                            "bench": BenchSchema}


# -- validate ------------------------------------------------------------------------------------------------


def command_of(cfg: Any) -> str:
    """The command whose composed config ``cfg`` is, from its top-level keys."""
    keys = set(cfg)
    if "synth" in keys:
        return "demo"
    if {"sizes", "repeats"} <= keys:
        return "bench"
    if "overlay" in keys or "batch" in keys:
        return "track"
    if "video" in keys:
        return "build"
    raise ValueError(f"not a config of {', '.join(SCHEMAS)} (top-level keys: {', '.join(sorted(map(str, keys)))})")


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
    if origin in (dict, Dict) or hint is dict or dataclasses.is_dataclass(hint):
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
            _need(isinstance(v, dict), key, f"a mapping with keys {', '.join(map(str, child.keys()))}", v)
            _check_keys(child, v, f"{key}.")
        elif isinstance(child, DictConfig):
            _need(isinstance(v, dict) or (v is None and child._is_optional()), key, "a mapping", v)
        elif isinstance(child, ListConfig):
            _need(isinstance(v, list) or (v is None and child._is_optional()), key, "a list", v)


def validate(cfg: Any, command: str | None = None) -> None:
    """Check a composed config against its command's schema; raise one :class:`ConfigError` line.

    Args:
        cfg: the composed config (DictConfig or mapping) of ``command``; a ``hydra`` node is ignored.
            Interpolations are resolved (``${hydra:...}`` needs a Hydra job).
        command: ``track``, ``build``, ``demo`` or ``bench`` (:data:`SCHEMAS`); ``None`` = from the keys.

    Raises:
        ConfigError: an unknown key, a missing mandatory value (``???``), a value of the wrong type or out of
            its range; the message names the key, what is allowed and the value.
    """
    _validate(cfg, SCHEMAS[command or command_of(cfg)], "")


#: The schema of each section of conf/common.yaml, for :func:`validate_section`.
SECTIONS: dict[str, type] = {"body": BodySchema, "build": BuildSchema, "detect": DetectSchema,
                             "motion": MotionSchema, "variant": VariantSchema, "processing": ProcessingSchema}


def validate_section(name: str, section: Any) -> None:
    """:func:`validate` for one section of the config (``validate_section("detect", cfg.detect)``);
    messages carry the full key (``detect.k must be > 0, got 0``)."""
    _validate(section, SECTIONS[name], f"{name}.")


def _validate(cfg: Any, schema: type, prefix: str) -> None:
    try:
        _validate_impl(cfg, schema, prefix)
    except ConfigError as e:  # one line, whatever omegaconf added on the way
        raise ConfigError(str(e).splitlines()[0] if str(e) else "invalid config") from None


def _validate_impl(cfg: Any, schema: type, prefix: str) -> None:
    try:
        node = cfg if isinstance(cfg, (DictConfig, ListConfig)) else OmegaConf.create(dict(cfg))
        plain = OmegaConf.to_container(node, resolve=True, throw_on_missing=False)
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        raise ConfigError(f"config value {prefix}{key}: {str(e).splitlines()[0]}") from None
    if not prefix:
        plain.pop("hydra", None)
    base = OmegaConf.structured(schema)
    _check_keys(base, plain, prefix)
    try:
        OmegaConf.to_object(OmegaConf.merge(base, plain))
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
