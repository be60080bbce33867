"""Results tables of the experiment scripts: one CSV and one Markdown table (also printed) per run."""

from __future__ import annotations

import csv
from pathlib import Path


def write_rows(rows: list[dict], out: Path, keys: list[str]) -> None:
    """Write ``rows`` to ``out.csv`` and ``out.md`` with the columns ``keys`` that any row has, in that order."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    keys = [k for k in keys if any(k in r for r in rows)]
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    md = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    md += ["| " + " | ".join("" if r.get(k) is None else str(r.get(k)) for k in keys) + " |" for r in rows]
    out.with_suffix(".md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
