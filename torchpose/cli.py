"""The ``torchpose`` command line: Hydra subcommands.

    torchpose demo [key=value ...]                         synthetic clip -> track -> evaluate
    torchpose track video=PATH output_dir=DIR [key=value]  track a video or a folder of frames
    torchpose build video=PATH output_dir=DIR              stage 1 (model building) alone
    torchpose evaluate prediction=PATH truth=PATH          per-part PCP table, metrics.json
    torchpose export prediction=PATH format=coco|dlc_csv   COCO keypoint results / DeepLabCut CSV [output=PATH]

Every command takes Hydra overrides and ``--multirun``; ``--help`` shows the composed config. Errors a user
can act on (bad input, bad config, nothing found) end in one line on stderr and a non-zero exit status.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from pathlib import Path

from .errors import ConfigError, TorchposeError

log = logging.getLogger("torchpose")

USAGE = __doc__


def conf_dir() -> str:
    """The folder of the Hydra configs: the repository's ``conf/`` (editable install) or the packaged copy."""
    repo = Path(__file__).resolve().parent.parent / "conf"
    if (repo / "common.yaml").is_file():
        return str(repo)
    from importlib.resources import files

    return str(files("torchpose.conf"))


def _is_multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - no Hydra context (called from Python)
        return False


def _guard(fn: Callable) -> Callable:
    """Turn user errors into one line on stderr and an exit status; in a multirun, log and go on."""

    def wrapped(cfg):
        if _is_multirun():
            import torch

            torch.set_num_threads(1)  # joblib jobs are separate processes: one torch thread each
        try:
            _check_common(cfg)
            return fn(cfg)
        except TorchposeError as e:
            log.error("%s", e)
            if _is_multirun():
                Path(cfg.output_dir).mkdir(parents=True, exist_ok=True)
                (Path(cfg.output_dir) / "error.txt").write_text(f"{e}\n")
                return None
            print(f"torchpose: error: {e}", file=sys.stderr)
            sys.exit(e.exit_code)
        except Exception as e:  # config values missing or of the wrong type are user errors too
            from omegaconf.errors import OmegaConfBaseException

            if not isinstance(e, OmegaConfBaseException):
                raise
            msg = f"config: {e.__class__.__name__}: {str(e).splitlines()[0]}"
            key = getattr(e, "full_key", None)
            if key:
                msg = f"config value {key!r}: {str(e).splitlines()[0]}"
            print(f"torchpose: error: {msg}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt:
            print("torchpose: interrupted", file=sys.stderr)
            sys.exit(130)

    wrapped.__name__ = fn.__name__
    return wrapped


def _check_common(cfg) -> None:
    """Reject out-of-range top-level values before any work (the stages read them late)."""
    n = cfg.get("chunk_size", 16)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ConfigError(f"chunk_size must be an integer >= 1, got {n!r}")


# -- commands ------------------------------------------------------------------------------------------------


def cmd_track(cfg) -> float | None:
    from .tracker import Tracker

    tracker = Tracker(cfg)
    result = tracker.track(cfg.video)
    files = tracker.write(result, cfg.output_dir, overlay=bool(cfg.get("overlay", True)))
    found = int(result.track.present.any(dim=1).sum())
    log.info("tracked %d frames (%d with a person); wrote %s", len(result.track), found,
             ", ".join(str(p) for p in files.values()))
    return float(found) / max(len(result.track), 1)


def cmd_build(cfg) -> float:
    from .tracker import Tracker, write_build

    tracker = Tracker(cfg)
    source, build = tracker.build(cfg.video)
    files = write_build(build, source, cfg.output_dir)
    log.info("best frame %d, person height %.1f px (input); wrote %s", build.best_frame,
             build.person_height / build.scale, ", ".join(str(p) for p in files.values()))
    return float(min(r["fraction"] for r in build.frame_scores if r["found"]))


def cmd_demo(cfg) -> float:
    from .metrics import evaluate
    from .io.poses import read_poses
    from .io.atomic import write_text
    from .synth import SynthConfig, render_clip, write_clip
    from .tracker import Tracker

    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    clip = render_clip(SynthConfig(**{k: v for k, v in cfg.synth.items()}))
    video = write_clip(clip, out / "clip.mp4", truth_path=out / "truth.json")
    log.info("rendered a synthetic %s clip: %d frames of %dx%d -> %s", cfg.synth.motion, len(clip.frames),
             clip.frames.shape[2], clip.frames.shape[1], video)
    # the synthetic person's height is known exactly: no need to guess the processing scale
    cfg.processing.input_person_height = float(cfg.synth.person_height)
    tracker = Tracker(cfg)
    result = tracker.track(video)
    tracker.write(result, out)
    metrics = evaluate(read_poses(out / "poses.json"), read_poses(out / "truth.json"))
    write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    _print_metrics(metrics)
    log.info("demo outputs in %s: clip.mp4, truth.json, poses.json, overlay.mp4, metrics.json", out)
    return float(metrics["strict"]["overall"])


def cmd_evaluate(cfg) -> float:
    from .datasets import load_reference
    from .io.atomic import write_text
    from .io.poses import read_poses
    from .metrics import evaluate

    pred = read_poses(cfg.prediction)
    truth = load_reference(cfg.truth)
    metrics = evaluate(pred, truth, thresh=float(cfg.pcp_threshold))
    metrics["prediction"], metrics["truth"] = str(cfg.prediction), str(cfg.truth)
    out = Path(cfg.output_dir)
    write_text(out / "metrics.json", json.dumps(metrics, indent=2))
    _print_metrics(metrics)
    return float(metrics["strict"]["overall"])


def cmd_export(cfg) -> None:
    from .export import write_export

    out = write_export(cfg.prediction, str(cfg.format), cfg.get("output"), image_id_offset=int(cfg.image_id_offset),
                       category_id=int(cfg.category_id), scorer=str(cfg.scorer))
    log.info("wrote %s", out)
    print(out)


def _print_metrics(m: dict) -> None:
    rows = ["torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg", "overall"]
    lines = [f"{'part':<10} {'strict PCP':>10} {'loose PCP':>10} {'n':>6}"]
    for r in rows:
        s, lo = m["strict"].get(r), m["loose"].get(r)
        n = m.get("counts", {}).get(r, "")
        fmt = lambda v: f"{v:10.3f}" if isinstance(v, (int, float)) and v == v else f"{'-':>10}"
        lines.append(f"{r:<10} {fmt(s)} {fmt(lo)} {n:>6}")
    print("\n".join(lines))


COMMANDS: dict[str, Callable] = {"demo": cmd_demo, "track": cmd_track, "build": cmd_build, "evaluate": cmd_evaluate}
COMMANDS["export"] = cmd_export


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
    import hydra

    task = hydra.main(version_base="1.3", config_path=conf_dir(), config_name=cmd)(_guard(COMMANDS[cmd]))
    sys.argv = [f"torchpose-{cmd}"] + argv[1:]
    task()


if __name__ == "__main__":
    main()
