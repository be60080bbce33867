"""Structured configs (torchpose/schema.py): the schema stays in sync with conf/, agrees with the stages' own
validators, and every invalid value class of issue 8 ends in exit status 2 and one stderr line on the command
line (negative / zero part sizes, thresholds out of range, an unknown motion model or variant, a wrong type)."""

import dataclasses
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from torchpose.cli import conf_dir
from torchpose.core.errors import ConfigError
from torchpose.core.config import SCHEMAS, SECTIONS, validate, validate_section

CONF = Path(conf_dir())
GROUPS = ("motion", "variant", "preset")
OPTIONS = {g: sorted(p.stem for p in (CONF / g).glob("*.yaml")) for g in GROUPS}
DEFAULTS = {"motion": "none", "variant": "single_frame", "preset": "default"}


def _required(command: str) -> list[str]:
    """Values a command's config leaves mandatory (``???``) or to Hydra's job (``${hydra:...}``)."""
    return {"track": ["video=x.mp4", "output_dir=/tmp/out"], "build": ["video=x.mp4", "output_dir=/tmp/out"],
            "demo": ["output_dir=/tmp/out"]}.get(command, [])


def _compose(command: str, overrides=()) -> DictConfig:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        return compose(config_name=command, overrides=[*_required(command), *overrides])


def _keys(cfg, prefix=()):
    """Every key path of a composed config (mappings only; a list is one value)."""
    for k in cfg.keys():
        node = cfg._get_node(k)
        yield (*prefix, k)
        if isinstance(node, DictConfig) and not node._is_none() and not node._is_missing():
            yield from _keys(node, (*prefix, k))


def _in_schema(schema: type, path) -> bool:
    """Whether ``path`` names a field of the schema (anything under a ``Dict[str, Any]`` / ``Any`` field counts)."""
    hint = schema
    for p in path:
        if not dataclasses.is_dataclass(hint):
            return typing.get_origin(hint) in (dict, typing.Dict) or hint is typing.Any
        hints = typing.get_type_hints(hint)
        if p not in hints:
            return False
        hint = hints[p]
        if typing.get_origin(hint) is typing.Union:  # Optional[X]
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
    return True


def _combinations():
    """Every command with each option of each group, the other groups at their defaults (the groups fill
    disjoint sections, except preset=thesis, which also sets build and detect values)."""
    seen = set()
    for command in SCHEMAS:
        combos = [tuple(o if g == group else DEFAULTS[g] for g in GROUPS) for group in GROUPS for o in OPTIONS[group]]
        combos += [("gaussian_von_mises", "sample_marginal", "thesis")] if command == "track" else []
        for c in combos:
            if (command, c) not in seen:
                seen.add((command, c))
                yield command, c


def test_the_groups_have_options():
    assert len(OPTIONS["motion"]) >= 3 and len(OPTIONS["variant"]) >= 3 and len(OPTIONS["preset"]) >= 2
    assert all(DEFAULTS[g] in OPTIONS[g] for g in GROUPS)


@pytest.mark.parametrize("command,choice", list(_combinations()), ids=lambda v: v if isinstance(v, str) else "-".join(v))
def test_schema_matches_every_composed_config(command, choice):
    cfg = _compose(command, [f"{g}={o}" for g, o in zip(GROUPS, choice)])
    missing = [".".join(map(str, p)) for p in _keys(cfg) if not _in_schema(SCHEMAS[command], p)]
    assert not missing, f"keys of conf/ that torchpose/schema.py lacks: {missing}"
    validate(cfg, command)  # the shipped values pass their own schema


def test_only_the_pipeline_commands_compose_the_pipeline_sections():
    """Every primary config that includes common.yaml (body, build, detect, ...) has a schema."""
    for yaml in sorted(CONF.glob("*.yaml")):
        if yaml.stem == "common":
            continue
        with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
            cfg = compose(config_name=yaml.stem)
        assert ("body" in cfg) == (yaml.stem in SCHEMAS), yaml.stem


def test_key_check_can_fail():
    """The sync check above catches a key the schema lacks (what a new yaml key without a schema field gives)."""
    cfg = _compose("track", ["+detect.brand_new=1", "+motion.per_part.arm.v_max=3"])
    missing = [".".join(map(str, p)) for p in _keys(cfg) if not _in_schema(SCHEMAS["track"], p)]
    assert missing == ["detect.brand_new"]  # per_part is a free mapping
    with pytest.raises(ConfigError, match=r"^unknown config key detect.brand_new \(detect has: units, k, "):
        validate(cfg, "track")


def test_validate_section_names_the_full_key():
    cfg = _compose("track")
    for name in SECTIONS:
        validate_section(name, cfg[name])
    bad = cfg.detect.copy()
    bad.k = 0
    with pytest.raises(ConfigError, match=r"^detect.k must be > 0, got 0.0$"):
        validate_section("detect", bad)
    bad = cfg.body.copy()
    bad.person_height = "x"
    with pytest.raises(ConfigError, match=r"^body.person_height must be a number, got 'x'$"):
        validate_section("body", bad)


def test_synth_and_motion_schemas_mirror_their_dataclasses():
    from torchpose.model.motion import MotionParams
    from torchpose.core.config import MotionSchema, SynthSchema
    from torchpose.eval.synth import SynthConfig

    names = lambda c: [f.name for f in dataclasses.fields(c)]
    assert names(SynthSchema) == names(SynthConfig)
    assert {f.name: f.default for f in dataclasses.fields(SynthSchema)} == \
        {f.name: f.default for f in dataclasses.fields(SynthConfig)}
    assert set(names(MotionParams)) <= set(names(MotionSchema))


# -- validate: one line naming key, allowed values and the bad value -------------------------------------------

BAD = [
    # negative or zero part sizes
    (["body.person_height=-1"], "body.person_height must be a finite number > 0, got -1.0"),
    (["body.person_height=0"], "body.person_height must be a finite number > 0, got 0.0"),
    (["+body.sizes.torso.length=-5"], "body.sizes.torso.length must be a finite number > 0 (pixels), got -5"),
    (["+body.sizes.head.width=0"], "body.sizes.head.width must be a finite number > 0 (pixels), got 0"),
    (["body.proportions.upper_leg.length=0"], "body.proportions.upper_leg.length must be a finite number > 0"),
    (["+body.sizes.tail.length=3"], "body.sizes names unknown part type 'tail'"),
    # thresholds out of range
    (["detect.thresholds.torso=-0.5"], "detect.thresholds.torso must be > 0 (a fraction of an empty part's cost), got -0.5"),
    (["preset=thesis", "detect.thresholds.head=0.5"], "detect.thresholds.head must be <= 0 (log Phi, thesis units), got 0.5"),
    (["detect.thresholds.lower_leg=nan"], "detect.thresholds.lower_leg must be > 0"),
    (["build.chamfer.thresholds.arm=0"], "build.chamfer.thresholds.arm must be > 0 (pixels), got 0.0"),
    (["detect.second_mode.leg=1.5"], "detect.second_mode.leg must be in [0, 1], got 1.5"),
    (["detect.binarize=1"], "detect.binarize must be in [0, 1), got 1.0"),
    (["detect.motion_floor=-0.1"], "detect.motion_floor must be in [0, 1], got -0.1"),
    (["build.edges.threshold=-1"], "build.edges.threshold must be >= 0, got -1.0"),
    # unknown motion model or variant
    (["motion.model=foo"], "motion.model must be one of none, bounded_velocity, gaussian_von_mises, got 'foo'"),
    (["variant.name=bar"], "variant.name must be one of single_frame, mode_parent, sample_marginal, got 'bar'"),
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
    (["build.scale_by=median"], "build.scale_by must be one of frame_score, chamfer, consensus, rank_sum, got 'median'"),
    (["build.chamfer.tolerance_bins=6"], "build.chamfer.tolerance_bins must be in [0, 5] (with build.edges.num_bins=24)"),
    (["build.edges.num_bins=23"], "build.edges.num_bins must be even and >= 2, got 23"),
    (["body.trees.single=[[head,torso],[arm,torso]]"], "body.trees.single: body tree names unknown part 'arm'"),
    (["build.foreground.moving_camera=yes"], "build.foreground.moving_camera must be one of local, off, got 'yes'"),
    (["build.foreground.local_offsets=[-8,0]"], "build.foreground.local_offsets must be a list of non-zero frame offsets"),
    (["build.foreground.local_radius=-1"], "build.foreground.local_radius must be >= 0, got -1"),
    (["build.foreground.local_sigma=0"], "build.foreground.local_sigma must be a finite number > 0, got 0.0"),
    (["build.foreground.local_min_inliers=3"], "build.foreground.local_min_inliers must be >= 4, got 3"),
    (["detect.fuse_moving_foreground=maybe"], "detect.fuse_moving_foreground must be true or false, got 'maybe'"),
]


@pytest.mark.parametrize("overrides,message", BAD, ids=[" ".join(o) for o, _ in BAD])
def test_validate_rejects_with_one_line(overrides, message):
    with pytest.raises(ConfigError) as e:
        validate(_compose("track", overrides), "track")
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
    ["build.foreground.moving_camera=off", "build.foreground.local_offsets=[5]", "build.foreground.local_radius=0",
     "detect.fuse_moving_foreground=true"],
]


@pytest.mark.parametrize("overrides", GOOD, ids=[" ".join(o) for o in GOOD])
def test_validate_accepts_the_edges_of_the_ranges(overrides):
    validate(_compose("track", overrides), "track")


def _rejects(fn, *a) -> bool:
    try:
        fn(*a)
        return False
    except ConfigError:
        return True


# keys the stages check themselves, and values on both sides of their ranges (integers only for int keys)
STAGE_KEYS = {
    "detect": {"k": "f", "num_samples": "i", "max_candidates": "i", "num_orient": "i", "binarize": "f",
               "thresholds.torso": "f", "thresholds.upper_leg": "f", "second_mode.arm": "f", "bandwidth": "f",
               "motion_floor": "f", "first_mode": "f"},
    "build": {"k": "f", "num_samples": "i", "chamfer.max_candidates": "i", "chamfer.num_orient": "i",
              "edges.threshold": "f", "chamfer.thresholds.leg": "f", "max_frames": "i", "frame_stride": "i",
              "chamfer.stride": "i", "chamfer.refine_frames": "i"},
    "motion": {"v_max": "f", "epsilon": "f", "sigma_x": "f", "kappa": "f"},
}
FLOATS = ["-1", "0", "0.5", "1", "1.5", "nan", "inf", "-inf"]
INTS = ["-1", "0", "1", "2", "7"]


@pytest.mark.parametrize("group", sorted(STAGE_KEYS))
def test_schema_agrees_with_the_stage_validators(group):
    """Where a stage checks a value itself (check_detect_config, check_build_config, motion_params), the schema
    accepts and rejects exactly the same values."""
    from torchpose.stage1.build import check_build_config
    from torchpose.stage2.detect import check_detect_config
    from torchpose.model.motion import motion_params

    stage = {"detect": check_detect_config, "build": check_build_config, "motion": motion_params}[group]
    base = ["motion=bounded_velocity" if group == "motion" else "motion=none"]
    for preset in (["preset=default", "preset=thesis"] if group == "detect" else ["preset=default"]):
        with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
            plain = compose(config_name="track", overrides=[*_required("track"), *base, preset])
        disagree = []
        for key, kind in STAGE_KEYS[group].items():
            for v in (FLOATS if kind == "f" else INTS):
                cfg = plain.copy()
                OmegaConf.set_struct(cfg, False)  # motion.sigma_x is not in the bounded_velocity group
                OmegaConf.update(cfg, f"{group}.{key}", int(v) if kind == "i" else float(v))
                if _rejects(stage, cfg[group]) != _rejects(validate_section, group, cfg[group]):
                    disagree.append(f"{group}.{key}={v} ({preset})")
        assert not disagree, disagree


# -- through the command line: exit status 2, exactly one stderr line, nothing written -------------------------

ENV = dict(os.environ, HYDRA_FULL_ERROR="0")


def run(tmp_path, command, *overrides):
    out = tmp_path / "out"
    args = [f"output_dir={out}"] if command != "bench" else []
    p = subprocess.run([sys.executable, "-m", "torchpose.cli", command, *args, *overrides], capture_output=True,
                       cwd=tmp_path, env=ENV, timeout=300)
    return subprocess.CompletedProcess(p.args, p.returncode, p.stdout.decode("utf-8", "replace"),
                                       p.stderr.decode("utf-8", "replace")), out


CLI_BAD = [
    ("track", ["+body.sizes.upper_arm.length=-4"], "body.sizes.upper_arm.length must be a finite number > 0 (pixels), got -4"),
    ("track", ["detect.thresholds.torso=-0.2"], "detect.thresholds.torso must be > 0 (a fraction of an empty part's cost), got -0.2"),
    ("track", ["motion.model=teleport"], "motion.model must be one of none, bounded_velocity, gaussian_von_mises, got 'teleport'"),
    ("track", ["variant.name=three_frame"], "variant.name must be one of single_frame, mode_parent, sample_marginal, got 'three_frame'"),
    ("track", ["body.person_height=tall"], "body.person_height must be a number, got 'tall'"),
    ("build", ["build.chamfer.thresholds.torso=-1"], "build.chamfer.thresholds.torso must be > 0 (pixels), got -1.0"),
    ("demo", ["synth.num_frames=0"], "synth.num_frames must be >= 1, got 0"),
    ("bench", ["frames=2"], "frames must be >= 3, got 2"),
]


@pytest.mark.parametrize("command,overrides,message", CLI_BAD, ids=[f"{c}-{o[0]}" for c, o, _ in CLI_BAD])
def test_cli_invalid_value_one_line_exit_2(tmp_path, command, overrides, message):
    video = [f"video={tmp_path / 'clip.mp4'}"] if command in ("track", "build") else []  # checked before the input
    p, out = run(tmp_path, command, *video, *overrides)
    lines = [l for l in p.stderr.splitlines() if l.strip()]
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert lines == [f"torchpose: error: {message}"], p.stderr
    assert "Traceback" not in p.stdout + p.stderr
    assert not out.exists() or not any(f.is_file() for f in out.rglob("*")), sorted(out.rglob("*"))


def test_scale_by_choices_match_model_building():
    """The schema accepts every ``build.scale_by`` that model building implements, and both stages reject the same
    unknown value."""
    from torchpose.stage1.frames import SCALE_BY
    from torchpose.stage1.build import check_build_config

    for v in SCALE_BY:
        cfg = _compose("track", [f"build.scale_by={v}"])
        validate(cfg, "track")
        check_build_config(cfg.build)
    cfg = _compose("track", ["build.scale_by=best"])
    with pytest.raises(ConfigError):
        validate(cfg, "track")
    with pytest.raises(ConfigError, match="scale_by"):
        check_build_config(cfg.build)
