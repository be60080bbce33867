"""The structured configs (torchpose/core/config.py): the one source of every default.

- every command composes with every option of every group, and the composed tree is the dataclasses' tree;
- the YAML files of conf/ hold only what differs from the dataclasses (preset=default adds nothing);
- every default the code sees (parameter dataclasses, function signatures) is the config's, and the check
  that says so fails on a drifted value;
- every invalid value is one ConfigError line naming the key (and exit status 2 on the command line).
"""

import ast
import dataclasses
import inspect
import math
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
import torch
from omegaconf import MISSING, OmegaConf

from torchpose.core import config as C
from torchpose.core.body import Body
from torchpose.core.config import COMMANDS, SECTIONS, compose, conf_dir, load, typed
from torchpose.core.errors import ConfigError

CONF = Path(conf_dir())
GROUPS = ("motion", "variant", "preset")
OPTIONS = {g: sorted(p.stem for p in (CONF / g).glob("*.yaml")) for g in GROUPS}
#: What each command's config leaves mandatory (``???``).
REQUIRED = {
    "track": ["video=x.mp4"],
    "build": ["video=x.mp4"],
    "evaluate": ["prediction=p.json", "truth=t.json"],
    "export": ["prediction=p.json", "format=coco"],
}
PIPELINE = ("track", "build", "demo", "bench")


def _plain(obj) -> dict:
    d = OmegaConf.to_container(OmegaConf.structured(obj) if dataclasses.is_dataclass(obj) else obj, resolve=False)
    d.pop("hydra", None)
    d.pop("output_dir", None)  # ${hydra:...}: the job's folder
    return d


def _defaults(command: str):
    """The dataclass of ``command`` with its mandatory values as :data:`REQUIRED` sets them."""
    kw = dict(o.split("=", 1) for o in REQUIRED.get(command, []))
    return COMMANDS[command](**kw)


def test_the_groups_have_options():
    assert OPTIONS["motion"] == ["bounded_velocity", "gaussian_von_mises", "none"]
    assert OPTIONS["variant"] == ["mode_parent", "sample_marginal", "single_frame", "video"]
    assert OPTIONS["preset"] == ["default", "hand_set", "thesis"]
    assert sorted(p.stem for p in CONF.glob("*.yaml") if p.stem != "common") == sorted(COMMANDS)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_the_yaml_adds_nothing_to_the_defaults(command):
    """Composed with no override, every command's config is its dataclass's defaults, value for value: the
    default lives in torchpose/core/config.py alone (and the defaults list picks the group options whose values
    are those defaults)."""
    got = _plain(compose(command, REQUIRED.get(command, [])))
    want = _plain(_defaults(command))
    assert got == want


def test_the_default_comparison_can_fail():
    """The comparison above sees one drifted value (what a YAML file that writes a default again, differently,
    gives)."""
    got = _plain(compose("track", [*REQUIRED["track"], "detect.constraints.joint_tol=0.25"]))
    assert got != _plain(_defaults("track"))


def _combinations():
    for command in PIPELINE:
        for group in GROUPS:
            for option in OPTIONS[group]:
                yield command, f"{group}={option}"
    yield "track", "preset=thesis motion=gaussian_von_mises variant=sample_marginal"


@pytest.mark.parametrize("command,choice", list(_combinations()))
def test_every_group_option_composes_and_types(command, choice):
    cfg = load(command, [*REQUIRED.get(command, []), *choice.split()])
    assert isinstance(cfg, COMMANDS[command])
    assert isinstance(cfg.detect, C.DetectConfig) and isinstance(cfg.motion, C.MotionConfig)
    for piece in choice.split():
        group, option = piece.split("=")
        if group == "motion":
            assert cfg.motion.model == option
        if group == "variant":
            assert cfg.variant.name == option


def test_the_group_options_set_only_schema_keys():
    """A group option that set a key the schema lacks would fail to compose; each motion and variant option
    sets exactly its name."""
    for option in OPTIONS["motion"]:
        assert set(OmegaConf.load(CONF / "motion" / f"{option}.yaml")) == {"model"}
    for option in OPTIONS["variant"]:
        assert dict(OmegaConf.load(CONF / "variant" / f"{option}.yaml")) == {"name": option}
    default = OmegaConf.load(CONF / "preset" / "default.yaml")
    assert not default  # preset=default: the dataclasses' values as they are


def test_presets_change_what_they_say():
    hand = load("track", [*REQUIRED["track"], "preset=hand_set"])
    thesis = load("track", [*REQUIRED["track"], "preset=thesis"])
    assert (hand.variant.name, hand.motion.model) == ("single_frame", "none")
    assert (thesis.variant.name, thesis.motion.model) == ("single_frame", "none")
    assert hand.detect.thresholds.torso == 0.65 and thesis.detect.thresholds.torso == -3.0
    assert thesis.detect.second_mode == hand.detect.second_mode  # thesis builds on hand_set
    assert thesis.detect.units == "thesis" and thesis.motion.limb_scale == 1.0
    # a group chosen on the command line wins over the preset's choice
    assert (
        load("track", [*REQUIRED["track"], "preset=hand_set", "motion=gaussian_von_mises"]).motion.model
        == "gaussian_von_mises"
    )


# -- the defaults the code sees are the config's --------------------------------------------------------------


def _field_diff(a, b) -> list[str]:
    """The fields where the dataclass instances ``a`` and ``b`` differ."""
    out = []
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        same = (
            torch.equal(x, y)
            if isinstance(x, torch.Tensor)
            else (
                math.isclose(x, y, rel_tol=0, abs_tol=1e-12)
                if isinstance(x, float) and isinstance(y, float)
                else x == y
            )
        )
        if not same:
            out.append(f"{f.name}: {x!r} != {y!r}")
    return out


def test_parameter_dataclasses_default_to_the_config():
    from torchpose.model.motion import MotionParams, motion_params
    from torchpose.model.potentials import GeneralParams, StylisedParams

    assert _field_diff(GeneralParams(), GeneralParams.from_config(C.DetectConfig().constraints)) == []
    assert _field_diff(StylisedParams(), StylisedParams.from_config(C.BuildConfig().constraints)) == []
    assert _field_diff(MotionParams(), motion_params(C.MotionConfig())) == []
    assert _field_diff(MotionParams(), motion_params({})) == []  # a partial mapping: the same defaults
    # and the comparison fails on a drifted value
    assert _field_diff(GeneralParams(joint_tol=0.25), GeneralParams.from_config(C.DetectConfig().constraints))


def test_the_body_defaults_to_the_config():
    a, b = Body.from_height(120.0), Body.from_config(C.BodyConfig())
    assert torch.equal(a.length, b.length) and torch.equal(a.width, b.width) and torch.equal(a.hinge, b.hinge)
    assert a.trees == b.trees
    drift = C.BodyConfig()
    drift.proportions.torso.length = 0.31
    assert not torch.equal(a.length, Body.from_config(drift).length)


def test_the_demo_clip_is_the_synth_defaults_but_what_it_names():
    assert _field_diff(C.DemoConfig().synth, C.SynthConfig()) == ["min_visible: 0.5 != 0.0"]


#: Function parameters whose default is a config value: (function, parameter, the config's value).
def _signature_defaults():
    from torchpose import batch, tracker
    from torchpose.bench import baseline, run
    from torchpose.eval import metrics, synth
    from torchpose.io import export, video
    from torchpose.model import appearance, foreground, learn
    from torchpose.ops import chamfer, edges
    from torchpose.stage2 import detect, filters

    e, ch, fg, ap, d = C.EdgesConfig(), C.ChamferConfig(), C.ForegroundConfig(), C.AppearanceConfig(), C.DetectConfig()
    x = C.ExportConfig(prediction="p", format="coco")
    return [
        (
            edges.oriented_edges,
            {"sigma": e.sigma, "elongation": e.elongation, "threshold": e.threshold, "num_bins": e.num_bins},
        ),
        (edges.image_gradients, {"sigma": e.sigma, "elongation": e.elongation}),
        (edges.derivative_kernels, {"elongation": e.elongation}),
        (edges.orientation_bins, {"num_bins": e.num_bins}),
        (chamfer.select_bins, {"num_bins": e.num_bins, "tolerance_bins": ch.tolerance_bins}),
        (chamfer.orientation_masks, {"tolerance_bins": ch.tolerance_bins}),
        (chamfer.distance_transform, {"max_distance": ch.max_distance}),
        (chamfer.orientation_distance_maps, {"tolerance_bins": ch.tolerance_bins, "max_distance": ch.max_distance}),
        (
            chamfer.chamfer_cost,
            {"num_orient": ch.num_orient, "tolerance_bins": ch.tolerance_bins, "max_distance": ch.max_distance},
        ),
        (
            chamfer.ChamferMatcher.__init__,
            {
                "num_orient": ch.num_orient,
                "tolerance_bins": ch.tolerance_bins,
                "max_distance": ch.max_distance,
                "short_sides": ch.short_sides,
            },
        ),
        (chamfer.ChamferMatcher.__call__, {"frame_chunk": ch.frame_chunk}),
        (baseline.select_bins, {"num_bins": e.num_bins, "tolerance_bins": ch.tolerance_bins}),
        (
            baseline.chamfer_costs,
            {"num_bins": e.num_bins, "tolerance_bins": ch.tolerance_bins, "max_distance": ch.max_distance},
        ),
        (
            foreground.background_model,
            {"moving_threshold": fg.moving_threshold, "align": fg.align, "max_shift": fg.max_shift},
        ),
        (foreground.neighbour_homographies, {"min_inliers": fg.local_min_inliers}),
        (foreground.local_foreground, {"radius": fg.local_radius, "sigma": fg.local_sigma}),
        (appearance.fit_appearance, {"space": ap.space, "negatives": ap.negatives, "max_negatives": ap.max_negatives}),
        (appearance.colour_features, {"space": ap.space}),
        (appearance.frame_score, {"space": ap.space}),
        (
            filters.PartFilters.__init__,
            {"num_orient": d.num_orient, "flank_weight": d.flank_weight, "spread": d.spread, "binarize": d.binarize},
        ),
        (filters.part_filter_bank, {"num_orient": d.num_orient, "flank_weight": d.flank_weight, "spread": d.spread}),
        (detect.pick, {"scale_prior": d.scale_prior}),
        (learn.LearnedMotion.__init__, {"sigma": C.MotionConfig().sigma_x, "kappa": C.MotionConfig().kappa}),
        (metrics.evaluate, {"thresh": C.EvaluateConfig.pcp_threshold}),
        (metrics.pcp, {"thresh": C.EvaluateConfig.pcp_threshold}),
        (export.write_export, {"image_id_offset": x.image_id_offset, "category_id": x.category_id, "scorer": x.scorer}),
        (export.to_coco, {"image_id_offset": x.image_id_offset, "category_id": x.category_id}),
        (video.VideoSource.chunks, {"chunk_size": C.PipelineConfig().chunk_size}),
        (tracker.Tracker.write, {"overlay": C.TrackConfig(video="v").overlay}),
        (batch.run_batch, {"resume": C.BatchConfig().resume}),
        (run.bench_size, {"baseline": C.BenchConfig().baseline}),
        (synth.walking_pose, {"direction": C.SynthConfig().direction}),
    ]


def _signature_mismatches(table) -> list[str]:
    bad = []
    for fn, want in table:
        params = inspect.signature(fn).parameters
        for name, value in want.items():
            got = params[name].default
            if got is inspect.Parameter.empty or got != value:
                bad.append(f"{fn.__qualname__}({name}={got!r}), config {value!r}")
    return bad


def test_function_defaults_are_the_configs():
    assert _signature_mismatches(_signature_defaults()) == []


#: Literal defaults named like a config key that are not that key's value: an op's own meaning of the name.
LITERAL_DEFAULTS_ALLOWED = {
    # strides of the ops: 1 = every pixel (the stages pass build.chamfer.stride / detect.stride)
    **{
        (f, "stride"): "every pixel"
        for f in ("ops/candidates.py", "ops/conv.py", "stage2/filters.py", "model/learn.py")
    },
    # the annealing of the ops: 1 = none (the stages pass build.k / detect.k)
    ("model/inference.py", "k"): "no annealing",
    ("stage2/filters.py", "k"): "no annealing",
    # the device of the stages' pieces when called on their own (the config's "auto" is resolved by the Tracker)
    **{
        (f, "device"): "cpu"
        for f in (
            "stage1/background.py",
            "stage1/build.py",
            "stage1/stylised.py",
            "stage2/detect.py",
            "temporal/sequential.py",
        )
    },
    # the part-map network's own: a convolution's stride, its channels, and the training run's settings
    # (torchpose.train.partmaps.TrainConfig: windows per step, channels, its random seed)
    ("model/partnet.py", "stride"): "a convolution's stride",
    ("model/partnet.py", "width"): "channels",
    ("model/partnet.py", "device"): "cpu",
    ("train/partmaps.py", "batch"): "windows per training step",
    ("train/partmaps.py", "width"): "channels",
    ("train/partmaps.py", "seed"): "the training's random seed",
    # metadata of files and records, names in messages
    **{("io/poses.py", k): "file metadata" for k in ("width", "height", "fps", "truth", "name")},
    **{("eval/datasets.py", k): "file metadata" for k in ("width", "height", "fps", "name")},
    ("model/appearance.py", "name"): "message",
    ("model/foreground.py", "name"): "message",
    ("model/foreground.py", "max_shift"): "the shift a background model found (a record, not the option)",
    # the ops' own units: mean shift's bandwidth in pixels, a candidate cap of the dense extractor, the raw
    # gradient's elongation, the stylised tree's soft joint term (no config key: hard joints), the learned
    # kinematics' initial angle concentration
    ("model/modes.py", "bandwidth"): "pixels",
    # mean shift's pooling of neighbouring frames' samples (detect.temporal_smoothing), not build.pool
    ("model/modes.py", "pool"): "neighbouring frames' samples",
    ("ops/candidates.py", "max_candidates"): "dense extractor",
    ("ops/edges.py", "elongation"): "gradient_polar's raw filters",
    ("model/potentials.py", "joint_weight"): "stylised",
    ("model/learn.py", "kappa"): "LearnedKinematics' initial value",
    ("model/learn.py", "length"): "a choice of lengths ('body' or the reference's), not a proportion",
}


def _literal_config_defaults() -> list[tuple[str, str, int, object]]:
    """``(file, name, line, value)`` of every literal default (a function parameter or a dataclass field) in
    torchpose/ whose name is the name of a config key, outside torchpose/core/config.py."""
    names = set()

    def fields(cls):
        for f in dataclasses.fields(cls):
            names.add(f.name)
            hint = typing.get_type_hints(cls)[f.name]
            for h in (hint, *typing.get_args(hint)):
                if dataclasses.is_dataclass(h):
                    fields(h)

    for cls in COMMANDS.values():
        fields(cls)
    out = []
    root = Path(C.__file__).resolve().parents[1]
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        if rel == "core/config.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            pairs = []
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                a = node.args
                pos = a.posonlyargs + a.args
                pairs = [(x.arg, d) for x, d in zip(pos[len(pos) - len(a.defaults) :], a.defaults)]
                pairs += [(x.arg, d) for x, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
            elif isinstance(node, ast.ClassDef):
                pairs = [
                    (b.target.id, b.value)
                    for b in node.body
                    if isinstance(b, ast.AnnAssign) and isinstance(b.target, ast.Name) and b.value is not None
                ]
            for name, d in pairs:
                if name in names and isinstance(d, ast.Constant) and d.value is not None:
                    out.append((rel, name, d.lineno, d.value))
    return out


def test_no_literal_default_restates_a_config_key():
    """A function or dataclass default named like a config key references the config (``EdgesConfig.sigma``)
    rather than writing a number again, except where the name means something else there (listed above)."""
    bad = [
        f"torchpose/{f}:{line} {name}={value!r}"
        for f, name, line, value in _literal_config_defaults()
        if (f, name) not in LITERAL_DEFAULTS_ALLOWED
    ]
    assert bad == []


def test_the_literal_default_scan_sees_one():
    """The scan above finds the literal defaults it is meant to (it is not vacuous)."""
    found = {(f, name) for f, name, _, _ in _literal_config_defaults()}
    assert ("ops/conv.py", "stride") in found and ("io/poses.py", "fps") in found


def test_the_signature_check_can_fail():
    def drifted(frames, sigma=2.0):
        return frames

    assert _signature_mismatches([(drifted, {"sigma": C.EdgesConfig().sigma})]) == [
        "test_the_signature_check_can_fail.<locals>.drifted(sigma=2.0), config 1.0"
    ]


def test_python_and_the_command_line_build_the_same_tracker():
    """A Tracker from Python with no config, one from a partial mapping and one from the composed command-line
    config see the same values."""
    from torchpose.tracker import Tracker

    cli = load("track", REQUIRED["track"])
    plain = C.PipelineConfig()
    pipeline = lambda c: {k: v for k, v in _plain(c).items() if k in C.PipelineConfig.__dataclass_fields__}
    for t in (
        Tracker(),
        Tracker({"chunk_size": plain.chunk_size}),
        Tracker(compose("track", REQUIRED["track"])),
        Tracker(cli),
    ):
        assert pipeline(t.cfg) == pipeline(cli) == _plain(plain)
    assert Tracker(overrides=["detect.k=0.3", "variant=single_frame"]).cfg.detect.k == 0.3


def test_stages_take_partial_mappings_with_the_same_defaults():
    from torchpose.model.appearance import NUM_FEATURES, AppearanceModel
    from torchpose.stage1.stylised import StylisedDetector
    from torchpose.stage2.detect import Detector

    body = Body.from_height(60.0)
    model = AppearanceModel(torch.zeros(6, NUM_FEATURES))
    assert Detector(body, model, (64, 48), {"k": 0.5}).cfg == Detector(body, model, (64, 48), C.DetectConfig()).cfg
    assert Detector(body, model, (64, 48)).cfg == C.DetectConfig()
    assert StylisedDetector(body, None, {"k": 1.0}).cfg == StylisedDetector(body, None).cfg == C.BuildConfig()


# -- one line for every invalid value -------------------------------------------------------------------------

BAD = [
    # negative or zero part sizes
    (["body.person_height=-1"], "body.person_height must be a finite number > 0, got -1.0"),
    (["body.person_height=0"], "body.person_height must be a finite number > 0, got 0.0"),
    (["+body.sizes.torso.length=-5"], "body.sizes.torso.length must be a finite number > 0 (pixels), got -5"),
    (["+body.sizes.head.width=0"], "body.sizes.head.width must be a finite number > 0 (pixels), got 0"),
    (["body.proportions.upper_leg.length=0"], "body.proportions.upper_leg.length must be a finite number > 0"),
    (["+body.sizes.tail.length=3"], "body.sizes names unknown part type 'tail'"),
    # thresholds out of range
    (
        ["detect.thresholds.torso=-0.5"],
        "detect.thresholds.torso must be > 0 (a fraction of an empty part's cost), got -0.5",
    ),
    (
        ["preset=thesis", "detect.thresholds.head=0.5"],
        "detect.thresholds.head must be <= 0 (log Phi, thesis units), got 0.5",
    ),
    (["detect.thresholds.lower_leg=nan"], "detect.thresholds.lower_leg must be > 0"),
    (["build.chamfer.thresholds.arm=0"], "build.chamfer.thresholds.arm must be > 0 (pixels), got 0.0"),
    (["detect.second_mode.leg=1.5"], "detect.second_mode.leg must be in [0, 1], got 1.5"),
    (["detect.binarize=1"], "detect.binarize must be in [0, 1), got 1.0"),
    (["detect.motion_floor=-0.1"], "detect.motion_floor must be in [0, 1], got -0.1"),
    (["build.edges.threshold=-1"], "build.edges.threshold must be >= 0, got -1.0"),
    # unknown motion model or variant
    (["motion.model=foo"], "motion.model must be one of none, bounded_velocity, gaussian_von_mises, got 'foo'"),
    (["variant.name=bar"], "variant.name must be one of single_frame, mode_parent, sample_marginal, video, got 'bar'"),
    (["motion=bounded_velocity", "motion.epsilon=0"], "motion.epsilon must be in (0, 1], got 0.0"),
    (["motion=gaussian_von_mises", "motion.kappa=-1"], "motion.kappa must be a finite number >= 0, got -1.0"),
    (["+motion.per_part.arm.v_max=-2"], "motion.per_part.arm.v_max must be > 0 pixels per frame"),
    # wrong types
    (["body.person_height=abc"], "body.person_height must be a number, got 'abc'"),
    (["chunk_size=1.5"], "chunk_size must be an integer, got 1.5"),
    (["overlay=maybe"], "overlay must be true or false, got 'maybe'"),
    (["retain_freed_memory=sometimes"], "retain_freed_memory must be true or false, got 'sometimes'"),
    (["build.scale_factors=[1.0,x]"], "build.scale_factors[1] must be a number, got 'x'"),
    (["build.scale_factors=2"], "build.scale_factors must be a list, got 2"),
    (["detect.thresholds=5"], "detect.thresholds must be a mapping with keys torso, head, upper_arm"),
    (["processing.max_side=1.5"], "processing.max_side must be an integer or null, got 1.5"),
    (["+detect.colour=red"], "unknown config key detect.colour"),
    (["video=???"], "video is missing: set video=..."),
    # other ranges
    (["chunk_size=0"], "chunk_size must be an integer >= 1, got 0"),
    (["seed=18446744073709551617"], "seed must be an integer in [-2**63, 2**63 - 1), got 18446744073709551617"),
    (["processing.person_height=nan"], "processing.person_height must be a finite number > 0 (or null), got nan"),
    (["processing.person_fraction=0"], "processing.person_fraction must be in (0, 1], got 0.0"),
    (["device=tpu"], "device must be auto, cpu, cuda or cuda:N, got 'tpu'"),
    (
        ["build.scale_by=median"],
        "build.scale_by must be one of frame_score, chamfer, consensus, rank_sum, got 'median'",
    ),
    (
        ["build.chamfer.tolerance_bins=6"],
        "build.chamfer.tolerance_bins must be in [0, 5] (with build.edges.num_bins=24)",
    ),
    (["build.edges.num_bins=23"], "build.edges.num_bins must be even and >= 2, got 23"),
    (["body.trees.single=[[head,torso],[arm,torso]]"], "body.trees.single: body tree names unknown part 'arm'"),
    (["build.foreground.moving_camera=yes"], "build.foreground.moving_camera must be one of local, off, got 'yes'"),
    (
        ["build.foreground.local_offsets=[-8,0]"],
        "build.foreground.local_offsets must be a list of non-zero frame offsets",
    ),
    (["build.foreground.local_radius=-1"], "build.foreground.local_radius must be >= 0, got -1"),
    (["build.foreground.local_sigma=0"], "build.foreground.local_sigma must be a finite number > 0, got 0.0"),
    (["build.foreground.local_min_inliers=3"], "build.foreground.local_min_inliers must be >= 4, got 3"),
    (["detect.fuse_moving_foreground=maybe"], "detect.fuse_moving_foreground must be true or false, got 'maybe'"),
]


@pytest.mark.parametrize("overrides,message", BAD, ids=[" ".join(o) for o, _ in BAD])
def test_invalid_values_are_one_line(overrides, message):
    with pytest.raises(ConfigError) as e:
        load("track", [*REQUIRED["track"], *overrides])
    text = str(e.value)
    assert "\n" not in text and text.startswith(message), text


GOOD = [  # the edges of each allowed range, and values of the other types a key allows
    ["detect.binarize=0", "detect.second_mode.arm=1", "detect.first_mode=0", "detect.motion_floor=1"],
    ["processing.person_fraction=1", "processing.person_height=null", "processing.max_side=null"],
    ["motion=bounded_velocity", "motion.epsilon=1", "motion.v_max=inf"],
    ["motion=gaussian_von_mises", "motion.kappa=0", "+motion.per_part.lower_arm.sigma_x=14"],
    ["body.hinges.head=0", "body.hinges.lower_arm=1", "+body.sizes.torso.width=30"],
    ["build.score_normalised=part_mean", "build.frame_stride=1", "build.chamfer.tolerance_bins=5"],
    ["build.score_normalised=false", "detect.fuse_foreground=off", "build.appearance.space=lab", "device=cuda:1"],
    ["video=3", "seed=-1", "chunk_size=1", "detect.thresholds.torso=1.5", "retain_freed_memory=false"],
    ["preset=thesis", "detect.thresholds.torso=0"],
    [
        "build.foreground.moving_camera=off",
        "build.foreground.local_offsets=[5]",
        "build.foreground.local_radius=0",
        "detect.fuse_moving_foreground=true",
    ],
    ["motion.per_part=null"],
]


@pytest.mark.parametrize("overrides", GOOD, ids=[" ".join(o) for o in GOOD])
def test_the_edges_of_the_ranges_are_accepted(overrides):
    load("track", [*REQUIRED["track"], *overrides])


def test_typed_names_the_section_of_a_partial_mapping():
    with pytest.raises(ConfigError, match=r"^detect.k must be > 0, got 0.0$"):
        typed({"k": 0}, C.DetectConfig, "detect.")
    with pytest.raises(ConfigError, match=r"^unknown config key detect.colour \(detect has: units, k, "):
        typed({"colour": "red"}, C.DetectConfig, "detect.")
    with pytest.raises(ConfigError, match=r"^body.person_height must be a number, got 'x'$"):
        typed({"body": {"person_height": "x"}})
    for name, section in SECTIONS.items():
        assert typed({}, section, f"{name}.") == section()


def test_scale_by_choices_match_model_building():
    """Every ``build.scale_by`` value is one the frame choice implements."""
    from torchpose.stage1.frames import choose_frame

    rows = [
        {
            "index": 0,
            "person_height": 120.0,
            "found": True,
            "fraction": 0.1,
            "misclassified": 3,
            "part_mean": 0.1,
            "loglik": -1.0,
        }
    ]
    from torchpose.stage1.stylised import StylisedDetection

    det = StylisedDetection(None, torch.tensor([True]), torch.tensor([-1.0]), chamfer=torch.tensor([1.0]))
    for v in C.SCALE_BY:
        h, row = choose_frame(rows, {120.0: (torch.tensor([0]), det)}, C.BuildConfig(scale_by=v))
        assert (h, row["index"]) == (120.0, 0), v


# -- through the command line: exit status 2, exactly one stderr line, nothing written -------------------------

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")


def run(tmp_path, command, *overrides):
    out = tmp_path / "out"
    args = [f"output_dir={out}"] if "output_dir" in COMMANDS[command].__dataclass_fields__ else []
    p = subprocess.run(
        [sys.executable, "-m", "torchpose.cli", command, *args, *overrides],
        capture_output=True,
        cwd=tmp_path,
        env=ENV,
        timeout=300,
    )
    return subprocess.CompletedProcess(
        p.args, p.returncode, p.stdout.decode("utf-8", "replace"), p.stderr.decode("utf-8", "replace")
    ), out


CLI_BAD = [
    (
        "track",
        ["+body.sizes.upper_arm.length=-4"],
        "body.sizes.upper_arm.length must be a finite number > 0 (pixels), got -4",
    ),
    (
        "track",
        ["detect.thresholds.torso=-0.2"],
        "detect.thresholds.torso must be > 0 (a fraction of an empty part's cost), got -0.2",
    ),
    (
        "track",
        ["motion.model=teleport"],
        "motion.model must be one of none, bounded_velocity, gaussian_von_mises, got 'teleport'",
    ),
    (
        "track",
        ["variant.name=three_frame"],
        "variant.name must be one of single_frame, mode_parent, sample_marginal, video, got 'three_frame'",
    ),
    ("track", ["body.person_height=tall"], "body.person_height must be a number, got 'tall'"),
    (
        "track",
        ["motion=teleport"],
        "unknown motion 'teleport'; choose one of bounded_velocity, gaussian_von_mises, none",
    ),
    ("build", ["build.chamfer.thresholds.torso=-1"], "build.chamfer.thresholds.torso must be > 0 (pixels), got -1.0"),
    ("demo", ["synth.num_frames=0"], "synth.num_frames must be >= 1, got 0"),
    ("bench", ["frames=2"], "frames must be >= 3, got 2"),
    ("evaluate", ["pcp_threshold=0"], "pcp_threshold must be a finite number > 0, got 0.0"),
    ("export", ["prediction=p.json"], "format is missing: set format=..."),
]


@pytest.mark.slow
@pytest.mark.parametrize("command,overrides,message", CLI_BAD, ids=[f"{c}-{o[0]}" for c, o, _ in CLI_BAD])
def test_cli_invalid_value_one_line_exit_2(tmp_path, command, overrides, message):
    video = [f"video={tmp_path / 'clip.mp4'}"] if command in ("track", "build") else []  # checked before the input
    extra = ["prediction=p.json", "truth=t.json"] if command == "evaluate" else []
    p, out = run(tmp_path, command, *video, *extra, *overrides)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert lines == [f"torchpose: error: {message}"], p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    assert not out.exists() or not any(f.is_file() for f in out.rglob("*")), sorted(out.rglob("*"))


@pytest.mark.slow
def test_cli_help_still_shows_the_config(tmp_path):
    """``--help`` and ``--cfg job`` are Hydra's, even with mandatory values unset."""
    p = subprocess.run(
        [sys.executable, "-m", "torchpose.cli", "track", "--cfg", "job"],
        capture_output=True,
        cwd=tmp_path,
        env=ENV,
        timeout=300,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    assert "detect:" in p.stdout and "joint_tol: 0.4" in p.stdout


def test_missing_is_the_marker_of_a_mandatory_value():
    assert C.TrackConfig.__dataclass_fields__["video"].default is MISSING


PRECHECK = [  # (the command line after `torchpose track`, the one line or None = left to Hydra to run)
    (["-m", "video=x.mp4", "seed=range(2)"], None),
    (["-m", "video=x.mp4", "seed=choice(0,1)"], None),
    (["-m", "video=x.mp4", "detect.scale_factors=[1.0],[1.0,1.2]"], None),
    (["-m", "video='a,b.mp4',c.mp4"], None),
    (["-m", "video=x.mp4", "detect.k=interval(0.1,1)"], None),  # a sweeper plugin's: left to it
    (["-m", "video=x.mp4", "detect.k=0,0.5"], "detect.k must be > 0, got 0.0"),  # the first value is checked
    (["video=x.mp4", "seed=1,2"], "seed=1,2 is a sweep: add --multirun (-m) to run one job per value"),
    (["video=x.mp4", "~detect.k"], "cannot delete detect.k: every key has a default"),
    (["video=x.mp4", "motion.per_part.arm.v_max=3"], "motion.per_part.arm is not set; add it with +motion.per_part"),
    (["video=x.mp4", "+motion.per_part.arm.v_max=3"], None),
    (["video=x.mp4", "hydra/launcher=ray_torchpose", "hydra.job.chdir=true"], None),
    (["--version"], None),
    (["--cfg=job"], None),
    (["--cfg", "job"], None),
    (["--config-name", "mine"], None),
    (["video=x.mp4", "detect.k=["], "no viable alternative"),
]


@pytest.mark.parametrize("argv,message", PRECHECK, ids=[" ".join(a) for a, _ in PRECHECK])
def test_the_command_lines_precheck(argv, message):
    """torchpose/cli.py checks the config before Hydra starts: one line for what would fail, nothing for what
    Hydra runs or shows (sweeps with --multirun, its flags, another config)."""
    from torchpose.cli import _config_error

    got = _config_error("track", argv)
    if message is None:
        assert got is None
    else:
        assert got is not None and "\n" not in got and got.startswith(message), got
