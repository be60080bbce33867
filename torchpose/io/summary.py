"""A summary of every ``--multirun``: one row per job, ranked by its score, in the sweep folder.

Each job of a sweep records itself in its own folder, ``<job folder>/job.json`` (:func:`write_job`, written
atomically by the job: the ``torchpose`` commands in a ``try``/``finally``, any other task by
:meth:`SweepSummary.on_job_end`)::

    {"format": "torchpose.job/1", "job": 3, "command": "track", "overrides": ["detect.k=0.5", ...],
     "status": "completed" | "failed", "error": null | "one line", "seconds": 12.3, "value": 0.81,
     "output_dir": "...", "metrics_file": ".../metrics.json" | null, "metrics": {"strict": {...}} | null}

At the end of the sweep, :class:`SweepSummary` (a Hydra callback, ``hydra.callbacks.summary`` of
``conf/track.yaml``, ``build.yaml`` and ``demo.yaml``) gathers those files from the sweep folder, whatever launcher
ran the jobs (joblib, submitit, Ray: nothing is kept in the launching process), and writes there
``summary.csv`` and ``summary.md`` (one row per job: its overrides as columns, ``status``, ``pcp`` (the strict
overall PCP) and the strict PCP per part type when the job was scored, ``value`` (what the job returned to
Hydra), ``seconds``, ``folder``, ``error``; ranked by ``pcp`` when any job was scored, else in job order) and
``summary.png`` (the score against each swept numeric parameter). A job folder without ``job.json`` (a job that
was killed) is a row with status ``missing``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from torchpose.io.atomic import atomic_path, write_text

log = logging.getLogger(__name__)

JOB_FILE = "job.json"
JOB_FORMAT = "torchpose.job/1"
SUMMARY_FILES = ("summary.csv", "summary.md", "summary.png")
#: The per-part columns of a scored job (the part types of :func:`torchpose.eval.metrics.evaluate`).
PART_COLUMNS = ("torso", "head", "upper_arm", "lower_arm", "upper_leg", "lower_leg")
#: The last summary this process wrote: ``(failed jobs, jobs, sweep folder)`` (the command line's exit status).
LAST: dict[str, Any] = {}


def one_line(e: BaseException | str) -> str:
    """An error (or a message) on one line, with its type where it is no error of torchpose's."""
    from torchpose.core.errors import TorchposeError

    msg = " ".join(str(e).split())
    if isinstance(e, BaseException) and not isinstance(e, TorchposeError):
        msg = f"{type(e).__name__}: {msg}" if msg else type(e).__name__
    return msg


def scores_of(metrics: Mapping | None) -> dict[str, float | None]:
    """``{"pcp": strict overall, <part type>: strict rate}`` of an evaluation dict (``{}`` without one)."""
    if not isinstance(metrics, Mapping) or not isinstance(metrics.get("strict"), Mapping):
        return {}
    strict = metrics["strict"]
    num = lambda v: float(v) if isinstance(v, (int, float)) and v == v else None
    return {"pcp": num(strict.get("overall")), **{t: num(strict.get(t)) for t in PART_COLUMNS if t in strict}}


def write_job(job_dir: str | os.PathLike, record: Mapping[str, Any]) -> Path:
    """Write ``record`` as ``job_dir/job.json``, atomically; the metrics file it names is read into it."""
    rec = {"format": JOB_FORMAT, **record}
    mf = rec.get("metrics_file")
    if mf and rec.get("metrics") is None:
        try:
            rec["metrics"] = scores_of(json.loads(Path(mf).read_text(encoding="utf-8")))
        except (OSError, ValueError):
            rec["metrics"] = None
    out = Path(job_dir) / JOB_FILE
    write_text(out, json.dumps(rec, indent=1, default=str) + "\n")
    return out


def hydra_job() -> dict[str, Any]:
    """The running Hydra job's number, folder and task overrides (``{}`` outside a Hydra job)."""
    try:
        from hydra.core.hydra_config import HydraConfig

        hc = HydraConfig.get()
        return {
            "job": int(hc.job.num) if hc.job.get("num") is not None else None,
            "job_dir": str(hc.runtime.output_dir),
            "overrides": [str(o) for o in hc.overrides.task],
        }
    except Exception:  # noqa: BLE001 - no Hydra context
        return {}


# -- gathering -----------------------------------------------------------------------------------------------


def _overrides(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for o in items:
        if "=" in o:
            k, v = o.split("=", 1)
            out[k.lstrip("+~")] = v
    return out


#: Seconds of clock difference allowed between the launching machine and the file system of the job folders.
CLOCK_SLACK = 120.0


def gather(sweep_dir: str | os.PathLike, since: float | None = None) -> list[dict[str, Any]]:
    """One row per job folder of ``sweep_dir`` (a folder with Hydra's ``.hydra/``), from its ``job.json``; with
    ``since`` (a time), only the folders whose ``.hydra/`` was written since then (less :data:`CLOCK_SLACK`):
    the jobs of this sweep, not those an earlier sweep left in the same folder."""
    import yaml

    root = Path(sweep_dir)
    rows = []
    for hydra_dir in sorted(root.rglob(".hydra")):
        folder = hydra_dir.parent
        if since is not None:
            try:
                stamp = max(f.stat().st_mtime for f in hydra_dir.iterdir())
            except (OSError, ValueError):
                stamp = 0.0
            if stamp < since - CLOCK_SLACK:
                continue
        rec: dict[str, Any] = {}
        try:
            rec = json.loads((folder / JOB_FILE).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            rec = {}
        if not rec:
            try:
                ov = yaml.safe_load((hydra_dir / "overrides.yaml").read_text(encoding="utf-8")) or []
            except (OSError, yaml.YAMLError):
                ov = []
            rec = {"overrides": ov, "status": "missing", "error": f"no {JOB_FILE}: the job did not finish"}
        rel = os.path.relpath(folder, root)
        job = rec.get("job")
        row = {
            "job": job if job is not None else rel,
            "overrides": _overrides(rec.get("overrides") or []),
            "status": rec.get("status", "missing"),
            "value": rec.get("value"),
            "seconds": rec.get("seconds"),
            "folder": rel,
            "error": rec.get("error") or "",
            **(rec.get("metrics") or {}),
        }
        rows.append(row)
    return rows


def _key(v: Any) -> tuple:
    return (0, v, "") if isinstance(v, (int, float)) else (1, 0, str(v))


def rank(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows best first by ``pcp`` when any is scored (unscored last), else in job order."""
    by_job = sorted(rows, key=lambda r: _key(r["job"]))
    if not any(isinstance(r.get("pcp"), float) for r in rows):
        return by_job
    return sorted(by_job, key=lambda r: -r["pcp"] if isinstance(r.get("pcp"), float) else math.inf)


def _override_keys(rows: list[dict[str, Any]]) -> list[str]:
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r["overrides"] if k not in keys]
    return keys


def table(rows: list[dict[str, Any]]) -> tuple[list[str], list[dict[str, Any]]]:
    """The columns and flat rows of the summary: the job, the overrides that differ between jobs, the scores,
    then the overrides every job shares."""
    keys = _override_keys(rows)
    swept = [k for k in keys if len({r["overrides"].get(k) for r in rows}) > 1]
    same = [k for k in keys if k not in swept]
    parts = [t for t in ("pcp", *PART_COLUMNS) if any(r.get(t) is not None for r in rows)]
    cols = ["job", *swept, "status", *parts, "value", "seconds", "folder", "error", *same]
    flat = [
        {**{k: r["overrides"].get(k, "") for k in keys}, **{c: r.get(c) for c in cols if c not in keys}} for r in rows
    ]
    return cols, flat


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if v != v else f"{v:.4g}" if abs(v) >= 1000 else f"{v:.3f}"
    return str(v)


def to_csv(cols: Sequence[str], flat: Sequence[Mapping[str, Any]]) -> str:
    """CSV text: a header of ``cols``, then a row per mapping (``None`` as an empty cell)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in flat:
        w.writerow(["" if r.get(c) is None else r[c] for c in cols])
    return buf.getvalue()


def to_markdown(cols: list[str], flat: list[dict[str, Any]], title: str, same: Sequence[str] = ()) -> str:
    """The table; the columns ``same`` (overrides every job shares) as one line above it instead."""
    esc = lambda s: s.replace("|", "\\|").replace("\n", " ")
    lines = [f"# {title}", ""]
    if same and flat:
        lines += ["Every job: " + " ".join(f"`{k}={_cell(flat[0].get(k))}`" for k in same), ""]
    cols = [c for c in cols if c not in same]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(esc(_cell(r.get(c))) for c in cols) + " |" for r in flat]
    return "\n".join(lines) + "\n"


def _number(v: Any) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def swept_numeric(rows: list[dict[str, Any]]) -> list[str]:
    """The override keys that take at least two values, every one of them a number."""
    out = []
    for k in _override_keys(rows):
        vals = [r["overrides"].get(k) for r in rows]
        nums = [_number(v) for v in vals]
        if all(n is not None for n in nums) and len(set(nums)) >= 2:
            out.append(k)
    return out


def plot(rows: list[dict[str, Any]], path: Path) -> Path | None:
    """``summary.png``: the score (``pcp``, else ``value``) of each finished job against each swept numeric
    parameter; ``None`` (nothing written) when nothing is swept or scored."""
    params = swept_numeric(rows)
    metric = "pcp" if any(isinstance(r.get("pcp"), float) for r in rows) else "value"
    done = [r for r in rows if _number(r.get(metric)) is not None]
    if not params or not done:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(params), figsize=(3.6 * len(params), 3.2), squeeze=False)
    for ax, k in zip(axes[0], params):
        xs = [_number(r["overrides"][k]) for r in done]
        ys = [_number(r[metric]) for r in done]
        ax.scatter(xs, ys, s=22)
        ax.set_xlabel(k)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("strict overall PCP" if metric == "pcp" else "job value")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return path


def write_summary(
    sweep_dir: str | os.PathLike, title: str | None = None, since: float | None = None
) -> list[dict[str, Any]]:
    """Gather the jobs of ``sweep_dir`` (:func:`gather`) and write its ``summary.csv``, ``summary.md`` and
    ``summary.png``; the ranked rows."""
    root = Path(sweep_dir)
    rows = rank(gather(root, since))
    cols, flat = table(rows)
    failed = sum(r["status"] != "completed" for r in rows)
    by = "strict overall PCP" if "pcp" in cols else "job number"
    title = title or f"Sweep summary: {len(rows)} jobs, {failed} failed, ranked by {by}"
    write_text(root / "summary.csv", to_csv(cols, flat))
    same = [k for k in _override_keys(rows) if len({r["overrides"].get(k) for r in rows}) == 1]
    write_text(root / "summary.md", to_markdown(cols, flat, title, same if len(rows) > 1 else ()))
    if plot(rows, root / "summary.png") is None:
        (root / "summary.png").unlink(missing_ok=True)
    LAST.update(failed=failed, jobs=len(rows), sweep_dir=str(root))
    return rows


# -- the Hydra callback --------------------------------------------------------------------------------------

try:
    from hydra.experimental.callback import Callback as _Callback
except ImportError:  # pragma: no cover - Hydra is a dependency
    _Callback = object


class SweepSummary(_Callback):
    """Hydra callback: ``job.json`` for a job that did not write its own, and the sweep's summary files at the end
    of a ``--multirun`` (see the module docstring)."""

    def __init__(self) -> None:
        self._start = time.time()
        self._sweep_start: float | None = None

    def on_multirun_start(self, config: Any, **kwargs: Any) -> None:
        self._sweep_start = time.time()

    def on_job_start(self, config: Any, **kwargs: Any) -> None:
        self._start = time.time()

    def on_job_end(self, config: Any, job_return: Any, **kwargs: Any) -> None:
        from hydra.types import RunMode

        try:
            if config.hydra.mode != RunMode.MULTIRUN:
                return
            folder = Path(str(config.hydra.runtime.output_dir))
            if (folder / JOB_FILE).is_file() and (folder / JOB_FILE).stat().st_mtime >= self._start - 1:
                return  # the job wrote its own
            failed = str(getattr(job_return.status, "name", "")) == "FAILED"
            value = None if failed else getattr(job_return, "_return_value", None)
            write_job(
                folder,
                {
                    "job": int(config.hydra.job.num),
                    "command": str(config.hydra.job.name),
                    "overrides": list(job_return.overrides or []),
                    "status": "failed" if failed else "completed",
                    "error": one_line(job_return._return_value) if failed else None,
                    "seconds": round(time.time() - self._start, 3),
                    "value": value if isinstance(value, (int, float, str, type(None))) else str(value),
                },
            )
        except Exception as e:  # noqa: BLE001 - a summary never breaks a job
            log.warning("could not record the job for the sweep summary: %s", one_line(e))

    def on_multirun_end(self, config: Any, **kwargs: Any) -> None:
        sweep = Path(str(config.hydra.sweep.dir))
        try:
            rows = write_summary(sweep, since=self._sweep_start)
        except Exception as e:  # noqa: BLE001 - the jobs' own outputs stand without a summary
            log.error("could not write the sweep summary in %s: %s", sweep, one_line(e))
            return
        failed = [r for r in rows if r["status"] != "completed"]
        log.info("sweep summary of %d jobs (%d failed): %s", len(rows), len(failed), sweep / "summary.md")
