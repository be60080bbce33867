"""The ``torchpose`` command line: Hydra subcommands.

    torchpose demo [key=value ...]                         synthetic clip -> track -> evaluate
    torchpose track video=PATH output_dir=DIR [key=value]  track a video or a folder of frames
    torchpose build video=PATH output_dir=DIR              stage 1 (model building) alone
    torchpose evaluate prediction=PATH truth=PATH          per-part PCP table, metrics.json
    torchpose export prediction=PATH format=coco|dlc_csv   COCO keypoint results / DeepLabCut CSV [output=PATH]
    torchpose tune tune.clips=[...] tune.truth=DIR         search detection / motion parameters -> a preset

Every command takes Hydra overrides and ``--multirun``; ``--help`` shows the composed config. Errors a user
can act on (bad input, bad config, nothing found) end in one line on stderr and a non-zero exit status.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path

from torchpose.core.config import conf_dir, load, validate
from torchpose.core.errors import TorchposeError

log = logging.getLogger("torchpose")

USAGE = __doc__


def _is_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - no Hydra context (called from Python)
        return False


#: What the running job tells its job.json besides its status (a ``--multirun``; :mod:`torchpose.io.summary`).
_JOB: dict = {}


def _record(**kw) -> None:
    _JOB.update(kw)


def _guard(fn: Callable) -> Callable:
    """Run a command on its typed config (:func:`torchpose.core.config.validate`); turn user errors into one
    line on stderr and an exit status. In a multirun a failing job (any error) is logged, written to
    ``error.txt`` and to its ``job.json`` (:func:`torchpose.io.summary.write_job`, in a ``finally``), and the
    sweep goes on: the summary of the sweep lists it, and the command exits with status 2 at the end."""

    def wrapped(cfg):
        # module-level functions only: a launcher that pickles this closure by value (submitit, Ray) must still
        # reach this module's _JOB in the job's process
        return _multirun_job(fn, cfg) if _is_multirun() else _run(fn, cfg)

    wrapped.__name__ = fn.__name__
    return wrapped


def _multirun_job(fn: Callable, cfg):
    """One job of a multirun: ``fn`` on ``cfg``, with its job.json written whatever happens."""
    import time

    import torch

    from torchpose.io.summary import hydra_job, one_line, write_job

    torch.set_num_threads(1)  # joblib jobs are separate processes: one torch thread each
    _JOB.clear()
    t0, status, error, value = time.time(), "failed", None, None
    try:
        value = _run(fn, cfg, multirun=True)
        status = "completed" if "error" not in _JOB else "failed"
        error = _JOB.get("error")
        return value
    except Exception as e:  # noqa: BLE001 - any failure of one job is reported, the sweep goes on
        log.exception("job failed: %s", one_line(e))
        error = one_line(e)
        _error_txt(cfg, error)
        return None
    finally:
        job = hydra_job()
        if job.get("job_dir"):
            write_job(
                job["job_dir"],
                {
                    **job,
                    "command": fn.__name__.removeprefix("cmd_"),
                    "status": status,
                    "error": error,
                    "seconds": round(time.time() - t0, 3),
                    "value": value if isinstance(value, (int, float)) and value == value else None,
                    "output_dir": str(cfg.get("output_dir", "")) if hasattr(cfg, "get") else "",
                    "metrics_file": _JOB.get("metrics_file"),
                },
            )


def _error_txt(cfg, msg: str) -> None:
    try:
        out = Path(str(cfg.output_dir))
        out.mkdir(parents=True, exist_ok=True)
        (out / "error.txt").write_text(f"{msg}\n")
    except Exception:  # noqa: BLE001 - an output_dir that cannot be made: job.json still tells
        pass


def _run(fn: Callable, cfg, multirun: bool = False):
    try:
        typed_cfg = validate(cfg, fn.__name__.removeprefix("cmd_"))
        if getattr(typed_cfg, "retain_freed_memory", False):
            from torchpose.runtime import retain_freed_memory

            retain_freed_memory()
        return fn(typed_cfg)
    except TorchposeError as e:
        log.error("%s", e)
        if multirun:
            _error_txt(cfg, str(e))
            _record(error=" ".join(str(e).split()))
            return None
        print(f"torchpose: error: {e}", file=sys.stderr)
        sys.exit(e.exit_code)
    except KeyboardInterrupt:
        print("torchpose: interrupted", file=sys.stderr)
        sys.exit(130)


# -- commands ------------------------------------------------------------------------------------------------


def cmd_track(cfg) -> float | None:
    """One clip into ``output_dir``; a folder of videos / clip folders (or, in a ``--multirun`` with one
    ``output_dir`` for every job, each job's video) into ``output_dir/<name>-<config hash>/`` with resume
    (torchpose/batch.py)."""
    from torchpose.batch import list_batch, run_batch

    cfg.video = str(cfg.video)  # video=3 (a file named 3) parses as an int
    inputs = list_batch(cfg.video, exclude=[cfg.output_dir])
    if not inputs and _shared_multirun_output(cfg):
        inputs = [Path(cfg.video)]
    if not inputs:
        found, frames, score = _track_one(cfg, Path(cfg.output_dir), stats=True)
        return score if score is not None else float(found) / max(frames, 1)
    res = run_batch(cfg, inputs, cfg.output_dir, _track_one, resume=cfg.batch.resume)
    log.info("%s", res.summary())
    if res.failed:
        _record(error="; ".join(f"{Path(v).name}: {m}" for v, m in res.failed))
    if res.failed and not _is_multirun():
        sys.exit(2)
    return float(len(res.tracked) + len(res.skipped)) / len(inputs)


def _track_one(cfg, output_dir: Path, stats: bool = False):
    """Track ``cfg.video`` into ``output_dir`` (and score it against ``cfg.truth`` into metrics.json): the files
    written (``{name: path}``), or with ``stats`` ``(frames with a person, frames, strict overall PCP or None)``."""
    from torchpose.core.config import EvaluateConfig
    from torchpose.eval.metrics import evaluate
    from torchpose.io.atomic import write_text
    from torchpose.tracker import Tracker

    _check_frame_size(cfg)
    truth_path = _truth_of(cfg)
    truth = _read_truth(truth_path, cfg.video, cfg.truth_format) if truth_path is not None else None
    tracker = Tracker(cfg)
    result = tracker.track(cfg.video)
    files = tracker.write(result, output_dir, overlay=cfg.overlay)
    score = None
    if truth is not None:
        metrics = evaluate(result.poses_file(), truth, thresh=float(EvaluateConfig.pcp_threshold))
        metrics["prediction"], metrics["truth"] = str(files["poses"]), str(truth_path)
        files["metrics"] = Path(output_dir) / "metrics.json"
        write_text(files["metrics"], json.dumps(metrics, indent=2))
        _record(metrics_file=str(files["metrics"]))
        score = metrics["strict"]["overall"]
        score = None if score is None or score != score else float(score)
        log.info("strict overall PCP against %s: %s", truth_path, "-" if score is None else f"{score:.3f}")
    found = int(result.track.present.any(dim=1).sum())
    log.info(
        "tracked %d frames (%d with a person); wrote %s",
        len(result.track),
        found,
        ", ".join(str(p) for p in files.values()),
    )
    return (found, len(result.track), score) if stats else files


def _truth_of(cfg) -> Path | None:
    """The truth file of ``cfg.video`` (:func:`~torchpose.eval.datasets.truth_file`), ``None`` without a truth."""
    from torchpose.eval.datasets import truth_file

    return truth_file(cfg.truth, cfg.video)


def _read_truth(path: Path, video, format: str) -> tuple:
    from torchpose.eval.datasets import read_truth

    return read_truth(path, video, format)


def _check_frame_size(cfg) -> None:
    from torchpose.tracker import check_frame_size

    check_frame_size(cfg, cfg.video)


def _shared_multirun_output(cfg) -> bool:
    """In a ``--multirun``, whether ``output_dir`` was set to one folder for every job (not Hydra's per-job one)."""
    if not _is_multirun():
        return False
    from hydra.core.hydra_config import HydraConfig

    return Path(cfg.output_dir).resolve() != Path(HydraConfig.get().runtime.output_dir).resolve()


def cmd_build(cfg) -> float:
    """Stage 1 alone; with ``truth=``, the chosen stylised pose scored against the truth in its frame
    (metrics.json beside model_building.json; the strict overall PCP is returned)."""
    from torchpose.tracker import Tracker, write_build

    cfg.video = str(cfg.video)
    truth_path = _truth_of(cfg)
    truth = _read_truth(truth_path, cfg.video, cfg.truth_format) if truth_path is not None else None
    tracker = Tracker(cfg)
    source, build = tracker.build(cfg.video)
    files = write_build(build, source, cfg.output_dir)
    log.info(
        "best frame %d, person height %.1f px (input); wrote %s",
        build.best_frame,
        build.person_height / build.scale,
        ", ".join(str(p) for p in files.values()),
    )
    if truth is not None:
        score = _score_build(build, source, truth, truth_path, Path(cfg.output_dir))
        _record(metrics_file=str(Path(cfg.output_dir) / "metrics.json"))
        return score if score is not None else float("nan")
    return float(min(r["fraction"] for r in build.frame_scores if r["found"]))


def _score_build(build, source, truth, truth_path: Path, out: Path) -> float | None:
    """The chosen stylised pose (frame ``build.best_frame``) against each truth person's sticks in that frame,
    into ``out/metrics.json``; the strict overall PCP (``None`` when the truth does not label that frame)."""
    import dataclasses

    import torch

    from torchpose.core.config import EvaluateConfig
    from torchpose.core.types import Track
    from torchpose.eval.metrics import evaluate
    from torchpose.io.atomic import write_text
    from torchpose.io.poses import PosesFile

    pose = Track.from_poses([build.pose]).to(device="cpu").scale(1.0 / build.scale)
    pose = Track(pose.rects, pose.score, pose.present, torch.tensor([int(build.best_frame)]))
    people = []
    for k, ref in truth:
        keep = ref.index == int(build.best_frame)
        if bool(keep.any()):
            people.append(
                (
                    k,
                    dataclasses.replace(
                        ref, ends=ref.ends[keep], visible=ref.visible[keep], index=ref.index[keep], frames=()
                    ),
                )
            )
    pred = PosesFile(pose, str(source.path), source.width, source.height, source.fps)
    if people:
        metrics = evaluate(pred, tuple(people), thresh=float(EvaluateConfig.pcp_threshold))
    else:
        log.warning("the truth %s does not label frame %d (the chosen pose)", truth_path, build.best_frame)
        metrics = {"frames": 0, "strict": {"overall": None}, "loose": {"overall": None}}
    metrics.update(prediction="model_building.json", truth=str(truth_path), frame=int(build.best_frame))
    write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    score = metrics["strict"]["overall"]
    score = None if score is None or score != score else float(score)
    log.info(
        "chosen pose (frame %d) against %s: strict PCP %s",
        build.best_frame,
        truth_path,
        "-" if score is None else f"{score:.3f}",
    )
    return score


def cmd_demo(cfg) -> float:
    from torchpose.eval.metrics import evaluate
    from torchpose.eval.synth import render_clip, write_clip
    from torchpose.io.atomic import write_text
    from torchpose.io.poses import read_poses
    from torchpose.tracker import Tracker

    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    clip = render_clip(cfg.synth)
    video = write_clip(clip, out / "clip.mp4", truth_path=out / "truth.json")
    log.info(
        "rendered a synthetic %s clip: %d frames of %dx%d -> %s",
        cfg.synth.motion,
        len(clip.frames),
        clip.frames.shape[2],
        clip.frames.shape[1],
        video,
    )
    # the synthetic person's height is known exactly: no need to guess the processing scale
    cfg.processing.input_person_height = float(cfg.synth.person_height)
    tracker = Tracker(cfg)
    result = tracker.track(video)
    tracker.write(result, out)
    metrics = evaluate(read_poses(out / "poses.json"), read_poses(out / "truth.json"))
    write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    _record(metrics_file=str(out / "metrics.json"))
    _print_metrics(metrics)
    log.info("demo outputs in %s: clip.mp4, truth.json, poses.json, overlay.mp4, metrics.json", out)
    return float(metrics["strict"]["overall"])


def cmd_evaluate(cfg) -> float:
    from torchpose.eval.datasets import load_references
    from torchpose.eval.metrics import evaluate
    from torchpose.io.atomic import write_text
    from torchpose.io.poses import read_poses

    pred = read_poses(cfg.prediction)
    truth = load_references(cfg.truth, cfg.truth_format)
    metrics = evaluate(pred, truth, thresh=float(cfg.pcp_threshold))
    metrics["prediction"], metrics["truth"] = str(cfg.prediction), str(cfg.truth)
    out = Path(cfg.output_dir)
    write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    _print_metrics(metrics)
    return float(metrics["strict"]["overall"])


def cmd_tune(cfg) -> float:
    """``torchpose tune``: Optuna over ``tune.space`` on labelled clips (:mod:`torchpose.tune`)."""
    from torchpose.tune import run_tune

    return run_tune(cfg)


def cmd_export(cfg) -> None:
    from torchpose.io.export import write_export

    out = write_export(
        cfg.prediction,
        str(cfg.format),
        cfg.output,
        image_id_offset=cfg.image_id_offset,
        category_id=cfg.category_id,
        scorer=cfg.scorer,
    )
    log.info("wrote %s", out)
    print(out)


def _print_metrics(m: dict) -> None:
    from torchpose.eval.metrics import people_lines

    rows = ["torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall"]
    lines = [*people_lines(m), f"{'part':<10} {'strict PCP':>10} {'loose PCP':>10} {'n':>6}"]
    for r in rows:
        s, lo = m["strict"].get(r), m["loose"].get(r)
        n = m.get("counts", {}).get(r, "")
        fmt = lambda v: f"{v:10.3f}" if isinstance(v, (int, float)) and v == v else f"{'-':>10}"
        lines.append(f"{r:<10} {fmt(s)} {fmt(lo)} {n:>6}")
    print("\n".join(lines))


def cmd_bench(cfg) -> float:
    """``torchpose bench``: the tracker's speed against the loop baseline (:mod:`torchpose.bench.run`)."""
    from torchpose.bench.run import run_bench

    res = run_bench(cfg)
    return float(res["line"].split()[1])


COMMANDS: dict[str, Callable] = {
    "demo": cmd_demo,
    "track": cmd_track,
    "build": cmd_build,
    "evaluate": cmd_evaluate,
    "export": cmd_export,
    "bench": cmd_bench,
    "tune": cmd_tune,
}


def _preset_files(argv: list[str]) -> list[str]:
    """``preset=PATH`` / ``+preset=PATH`` (a preset file, such as ``torchpose tune`` writes) as ``preset=<stem>``
    and ``hydra.searchpath=[file://ROOT]``, ``ROOT/preset/<stem>.yaml`` being the file: its own grandparent when it
    lies in a folder named ``preset`` (as tune writes it: that path works on every launcher's machines), else a
    copy in a temporary folder of this process (local launchers)."""
    import atexit
    import re
    import shutil
    import tempfile

    from torchpose.core.errors import InputError

    out = []
    for arg in argv:
        m = re.fullmatch(r"\+?preset=(.+)", arg)
        value = m.group(1) if m else ""
        if not m or not (value.endswith((".yaml", ".yml")) or "/" in value or "\\" in value):
            out.append(arg)
            continue
        path = Path(value).expanduser().resolve()
        if not path.is_file():
            raise InputError(f"preset file not found: {path}")
        shipped = (Path(conf_dir()) / "preset" / f"{path.stem}.yaml").is_file()
        if path.parent.name == "preset" and path.suffix == ".yaml" and not shipped:
            root = path.parent.parent
        else:
            root = Path(tempfile.mkdtemp(prefix="torchpose-preset-"))
            atexit.register(shutil.rmtree, root, True)
            (root / "preset").mkdir()
            shutil.copyfile(path, root / "preset" / f"file_{path.stem}.yaml")
            path = root / "preset" / f"file_{path.stem}.yaml"
        out += [f"preset={path.stem}", f"hydra.searchpath=[file://{root}]"]
    return out


def _search_roots(overrides: list[str]) -> list[Path]:
    """The config folders: the package's, then those of a ``hydra.searchpath=[file://...]`` override."""
    roots = [Path(conf_dir())]
    for arg in overrides:
        if arg.startswith("hydra.searchpath="):
            roots += [
                Path(p.strip()[len("file://") :])
                for p in arg.split("=", 1)[1].strip("[]").split(",")
                if p.strip().startswith("file://")
            ]
    return roots


def _unknown_group_option(overrides: list[str]) -> str | None:
    """The message for a config-group choice that does not exist (``motion=foo``), else None; Hydra's own
    message for it is a multi-line block."""
    roots = _search_roots(overrides)
    root = roots[0]
    for arg in overrides:
        if arg.startswith("-") or "=" not in arg:
            continue
        key, value = arg.split("=", 1)
        key = key.lstrip("+~")
        group = root / key
        if "." in key or key.startswith("hydra") or not group.is_dir():
            continue
        for v in value.split(","):  # a --multirun sweep lists several
            if v and not any((r / key / f"{v}.yaml").is_file() for r in roots):
                opts = sorted(f.stem for f in group.glob("*.yaml"))
                return f"unknown {key} {v!r}; choose one of {', '.join(opts)}"
    return None


#: Hydra's flags that show something instead of running (the pre-check leaves them to Hydra).
_SHOW_FLAGS = {
    "-h",
    "--help",
    "--hydra-help",
    "--version",
    "-c",
    "--cfg",
    "-i",
    "--info",
    "-sc",
    "--shell-completion",
    "-p",
    "--package",
    "--resolve",
}
#: Hydra's flags that pick another config (the pre-check cannot know it).
_CONFIG_FLAGS = {"-cp", "--config-path", "-cn", "--config-name", "-cd", "--config-dir", "--experimental-rerun"}


def _config_error(cmd: str, argv: list[str]) -> str | None:
    """The one-line message for a config the command would reject (an unknown key or group option, a value of
    the wrong type or out of range, a missing mandatory value, a deletion, a sweep without ``--multirun``), else
    None. It parses the overrides as Hydra does, composes the command's config with them (a sweep's first
    value) and checks it (:func:`torchpose.core.config.load`), before Hydra starts (whose own messages span
    several lines and exit with status 1). Hydra's own overrides (``hydra.*``, ``hydra/launcher=...``) and
    sweeps a sweeper plugin expands (``interval(...)``) are left to Hydra."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    from torchpose.core.errors import ConfigError

    flags = {a.split("=", 1)[0] for a in argv if a.startswith("-")}
    if flags & (_SHOW_FLAGS | _CONFIG_FLAGS):
        return None
    multirun = bool(flags & {"-m", "--multirun"})
    try:
        parsed = OverridesParser.create().parse_overrides([a for a in argv if not a.startswith("-")])
    except HydraException as e:  # a syntax error
        return " ".join(str(e).split())
    ov = []
    for o in parsed:
        if o.is_hydra_override():
            if o.get_key_element() == "hydra.searchpath":  # a preset file's folder
                ov.append(o.input_line)
            continue
        if o.is_sweep_override():
            if not multirun:
                return f"{o.input_line} is a sweep: add --multirun (-m) to run one job per value"
            try:
                ov.append(f"{o.get_key_element()}={next(iter(o.sweep_string_iterator()))}")
            except HydraException:  # interval(...): the sweeper plugin samples it
                continue
        else:
            ov.append(o.input_line)
    try:
        load(cmd, ov)
    except ConfigError as e:
        return str(e)
    return None


def main(argv: list[str] | None = None) -> None:
    """Console entry point: ``torchpose <command> [hydra overrides]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return
    cmd = argv[0]
    if cmd not in COMMANDS:
        print(f"torchpose: error: unknown command {cmd!r}; choose one of {', '.join(COMMANDS)}", file=sys.stderr)
        sys.exit(2)
    from torchpose.core.errors import InputError

    try:
        argv = [cmd, *_preset_files(argv[1:])]
    except InputError as e:
        print(f"torchpose: error: {e}", file=sys.stderr)
        sys.exit(2)
    bad = _unknown_group_option(argv[1:]) or _config_error(cmd, argv[1:])
    if bad:
        print(f"torchpose: error: {bad}", file=sys.stderr)
        sys.exit(2)
    import hydra

    task = hydra.main(version_base="1.3", config_path=conf_dir(), config_name=cmd)(_guard(COMMANDS[cmd]))
    sys.argv = [f"torchpose-{cmd}"] + argv[1:]
    task()
    from torchpose.io.summary import LAST

    if LAST.get("failed"):
        print(
            f"torchpose: error: {LAST['failed']} of {LAST['jobs']} jobs failed; see {LAST['sweep_dir']}/summary.md",
            file=sys.stderr,
        )
        sys.exit(2)


if __name__ == "__main__":
    main()
