"""The evaluation page's data: the results table rebuilt from results.jsonl, plots, episodes."""

from __future__ import annotations

import math
import re
from pathlib import Path


def _key(v) -> tuple:
    # Sort mixed None / numbers / strings without comparing across kinds.
    return (v is None, isinstance(v, str), v if v is not None else 0)


def aggregate(rows: list[dict]) -> list[dict]:
    """Success rate and SPL mean ± sample std per (task, method, noise)."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r.get("task"), r.get("method"), r.get("noise_wrong")), []).append(r)
    out = []
    for (task, method, noise), rs in sorted(groups.items(), key=lambda kv: tuple(_key(v) for v in kv[0])):
        n = len(rs)
        wins = sum(1 for r in rs if r.get("success") is True)
        spls = [float(r["spl"]) for r in rs if isinstance(r.get("spl"), (int, float))]
        steps = [r["executed"] for r in rs if isinstance(r.get("executed"), (int, float))]
        mean = sum(spls) / len(spls) if spls else None
        std = math.sqrt(sum((x - mean) ** 2 for x in spls) / (len(spls) - 1)) if len(spls) > 1 else None
        out.append({"task": task, "method": method, "noise": noise, "n": n, "successes": wins,
                    "success_rate": wins / n if n else None, "spl_mean": mean, "spl_std": std,
                    "steps_mean": sum(steps) / len(steps) if steps else None})
    return out


def parse_markdown(text: str) -> list[dict]:
    """Blocks of a simple markdown file: headings, paragraphs and pipe tables (nothing else)."""
    blocks: list[dict] = []
    table: list[list[str]] | None = None
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("|"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            if all(re.fullmatch(r":?-{2,}:?", c) for c in cells if c):
                continue  # the header separator row
            if table is None:
                table = []
                blocks.append({"kind": "table", "rows": table})
            table.append(cells)
            continue
        table = None
        if not line:
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", line)
        if m:
            blocks.append({"kind": "heading", "text": m.group(2)})
        else:
            blocks.append({"kind": "para", "text": line})
    return blocks


def plots(folder: Path) -> list[Path]:
    d = folder / "plots"
    return sorted(p for p in d.glob("*") if p.suffix.lower() in (".png", ".svg", ".jpg", ".jpeg")) if d.is_dir() else []
