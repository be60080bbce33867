"""The summary of a ``--multirun`` (torchpose/io/summary.py): a real joblib sweep of ``track`` with ``truth=`` and
jobs that fail, and the gathering from job folders as any launcher leaves them."""

import csv
import importlib.util
import json
import os
import time
from pathlib import Path

import pytest
from cli_run import run
from omegaconf import OmegaConf

from torchpose.io.summary import JOB_FILE, SweepSummary, gather, write_summary


def _track_sweep(tmp_path, *overrides):
    """A ``track --multirun`` with ``overrides`` over a 6-frame synthetic walk with its truth: ``(video, sweep
    folder, finished process)``."""
    from torchpose.eval.synth import SynthConfig, render_clip, write_clip

    clip = render_clip(SynthConfig(num_frames=6, height=160, width=200, person_height=80.0))
    video = write_clip(clip, tmp_path / "w.mp4", truth_path=tmp_path / "w.json")
    sweep = tmp_path / "sweep"
    fixed = ["processing.input_person_height=80", "overlay=false", "device=cpu", "build.scale_factors=[1.0]"]
    args = ["track", "--multirun", f"video={video}", f"truth={tmp_path / 'w.json'}", *fixed, *overrides]
    return video, sweep, run(*args, f"hydra.sweep.dir={sweep}", cwd=tmp_path, timeout=600)


@pytest.mark.slow
def test_track_sweep_with_truth_summarises_every_job_ranked_by_pcp(tmp_path):
    video, sweep, p = _track_sweep(
        tmp_path,
        "detect.thresholds.torso=0.6,0.8,1.0,-1",  # -1 is out of range: those jobs fail, the others go on
        "motion.v_max=8,16,26",
    )
    assert "Traceback" not in p.stdout + p.stderr, p.stderr[-3000:]
    # the sweep ends with one line naming the failed jobs and exit status 2, after the summary
    assert p.returncode == 2 and p.stderr.splitlines()[-1] == (
        f"torchpose: error: 3 of 12 jobs failed; see {sweep}/summary.md"
    ), p.stderr[-3000:]
    for name in ("summary.csv", "summary.md", "summary.png"):
        assert (sweep / name).is_file() and (sweep / name).stat().st_size > 0, name
    rows = list(csv.DictReader((sweep / "summary.csv").open()))
    assert len(rows) == 12
    metrics = {}
    for f in sweep.glob("*/metrics.json"):
        metrics[f.parent.name] = json.loads(f.read_text())["strict"]["overall"]
    assert len(metrics) == 9  # the nine-job sweep, each job scored
    best = max(metrics, key=lambda k: (metrics[k], -int(k)))
    assert rows[0]["folder"] == best and float(rows[0]["pcp"]) == pytest.approx(metrics[best])
    pcps = [float(r["pcp"]) for r in rows if r["pcp"]]
    assert pcps == sorted(pcps, reverse=True) and len(pcps) == 9
    for r in rows:
        job = json.loads((sweep / r["folder"] / JOB_FILE).read_text())
        assert f"detect.thresholds.torso={r['detect.thresholds.torso']}" in job["overrides"]
        assert f"motion.v_max={r['motion.v_max']}" in job["overrides"]
        if r["detect.thresholds.torso"] == "-1":
            assert r["status"] == "failed" and "detect.thresholds.torso must be > 0" in r["error"] and not r["pcp"]
        else:
            assert r["status"] == "completed" and not r["error"] and float(r["seconds"]) > 0
            assert float(r["torso"]) >= 0 and r["video"] == str(video)
    md = (sweep / "summary.md").read_text()
    assert "12 jobs, 3 failed, ranked by strict overall PCP" in md and f"`video={video}`" in md


def _job(root: Path, name: str, overrides: list[str], record: dict | None):
    d = root / name
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(OmegaConf.to_yaml(overrides))
    if record is not None:
        (d / JOB_FILE).write_text(json.dumps({"overrides": overrides, "job": int(name), **record}))


def test_summary_from_job_folders_ranks_and_keeps_failed_and_missing_jobs(tmp_path):
    m = lambda x: {"pcp": x, "torso": x}
    _job(tmp_path, "0", ["motion.v_max=8"], {"status": "completed", "metrics": m(0.2), "seconds": 3.0})
    _job(tmp_path, "1", ["motion.v_max=16"], {"status": "completed", "metrics": m(0.7), "seconds": 3.0})
    _job(tmp_path, "2", ["motion.v_max=x"], {"status": "failed", "error": "motion.v_max must be a number"})
    _job(tmp_path, "3", ["motion.v_max=32"], None)  # killed: no job.json
    old = tmp_path / "9" / ".hydra"  # a job an earlier sweep left in the folder
    old.mkdir(parents=True)
    (old / "overrides.yaml").write_text("- motion.v_max=64\n")
    os.utime(old / "overrides.yaml", (time.time() - 3600, time.time() - 3600))
    assert len(gather(tmp_path)) == 5 and len(gather(tmp_path, since=time.time())) == 4
    rows = write_summary(tmp_path, since=time.time())
    assert [r["job"] for r in rows[:2]] == [1, 0]
    by = {r["folder"]: r for r in rows}
    assert by["2"]["error"] == "motion.v_max must be a number" and by["3"]["status"] == "missing"
    assert by["3"]["overrides"] == {"motion.v_max": "32"}
    # a parameter with a value that is no number is not plotted: nothing to plot, no summary.png
    assert not (tmp_path / "summary.png").exists()
    text = (tmp_path / "summary.csv").read_text().splitlines()
    assert text[0].startswith("job,motion.v_max,status,pcp,torso,value,seconds,folder,error")
    assert text[1].startswith("1,16,completed,0.7")


def test_callback_records_a_job_that_raised_and_summarises_at_the_end(tmp_path):
    """A task that is not a torchpose command and raises: on_job_end writes its job.json from Hydra's JobReturn,
    on_multirun_end the summary."""
    from hydra.core.utils import JobReturn, JobStatus
    from hydra.types import RunMode

    _job(tmp_path, "0", ["a=1"], {"status": "completed", "value": 0.5})
    d = tmp_path / "1"
    (d / ".hydra").mkdir(parents=True)
    cfg = OmegaConf.create(
        {
            "hydra": {
                "mode": RunMode.MULTIRUN,
                "runtime": {"output_dir": str(d)},
                "job": {"num": 1, "name": "mine"},
                "sweep": {"dir": str(tmp_path)},
            }
        }
    )
    cb = SweepSummary()
    cb.on_job_start(cfg)
    ret = JobReturn(overrides=["a=2"], status=JobStatus.FAILED, _return_value=RuntimeError("boom\nsecond line"))
    cb.on_job_end(cfg, ret)
    rec = json.loads((d / JOB_FILE).read_text())
    assert rec["status"] == "failed" and rec["error"] == "RuntimeError: boom second line" and rec["job"] == 1
    cb.on_multirun_end(cfg)
    rows = gather(tmp_path)
    assert {r["folder"]: r["status"] for r in rows} == {"0": "completed", "1": "failed"}
    assert (tmp_path / "summary.png").is_file()  # a=1,2 is a numeric sweep with a value


def _installed(*modules: str) -> bool:
    try:
        return all(importlib.util.find_spec(m) is not None for m in modules)
    except ModuleNotFoundError:
        return False


LAUNCHERS = [
    pytest.param(
        ["hydra/launcher=submitit_local"],
        marks=pytest.mark.skipif(
            not _installed("hydra_plugins.hydra_submitit_launcher"),
            reason="hydra-submitit-launcher not installed (pip install hydra-submitit-launcher)",
        ),
        id="submitit_local",
    ),
    pytest.param(
        ["hydra/launcher=ray_torchpose", "hydra.launcher.ray.init.num_cpus=2"],
        marks=pytest.mark.skipif(
            not _installed("ray", "hydra_plugins.hydra_ray_launcher"),
            reason="ray / hydra-ray-launcher not installed (pip install hydra-ray-launcher)",
        ),
        id="ray",
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize("launcher", LAUNCHERS)
def test_launcher_sweep_summarises_scores_and_errors(tmp_path, launcher):
    """submitit and Ray run each job in another process from a pickled task: the job still records its error and
    its metrics file, so the summary ranks by PCP and the failed job carries its error."""
    _, sweep, p = _track_sweep(tmp_path, *launcher, "detect.thresholds.torso=0.8,-1")
    assert p.returncode == 2 and p.stderr.splitlines()[-1] == (
        f"torchpose: error: 1 of 2 jobs failed; see {sweep}/summary.md"
    ), p.stderr[-3000:]
    rows = {r["detect.thresholds.torso"]: r for r in csv.DictReader((sweep / "summary.csv").open())}
    good, bad = rows["0.8"], rows["-1"]
    metrics = json.loads((sweep / good["folder"] / "metrics.json").read_text())["strict"]
    assert good["status"] == "completed" and float(good["pcp"]) == pytest.approx(metrics["overall"])
    assert float(good["torso"]) == pytest.approx(metrics["torso"])
    assert bad["status"] == "failed" and "detect.thresholds.torso must be > 0" in bad["error"]
    assert "ranked by strict overall PCP" in (sweep / "summary.md").read_text()
