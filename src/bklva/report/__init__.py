"""Static HTML reports of recorded episodes and evaluations (``bklva report DIR``).

``build_report(DIR)`` writes ``DIR/report.html`` for an episode folder (one with
``episode.jsonl``) or ``DIR/index.html`` for an evaluation folder (one with
``results.jsonl``), plus one page per recorded episode of the evaluation. Pages
are self-contained: inline CSS, no scripts, no network; images are linked
relative to the page, or embedded as data URLs with ``embed=True``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import jinja2

from bklva.errors import BklvaError
from bklva.outputs import inside, output_file, read_text, same_file, write_atomic
from bklva.report.episode import build_view, href, image
from bklva.report.evaluation import aggregate, parse_markdown, plots
from bklva.report.records import load_episode, load_results

__all__ = ["build_report", "EPISODE_PAGE", "EVALUATION_PAGE"]

EPISODE_PAGE = "report.html"
EVALUATION_PAGE = "index.html"
TEMPLATES = Path(__file__).parent / "templates"


def build_report(run_dir: str | os.PathLike, out: str | os.PathLike | None = None, *, embed: bool = False,
                 notes: list[str] | None = None) -> Path:
    """Write the HTML report of an episode or evaluation folder; returns the page's path.

    ``out`` is the page to write (an existing folder gets the default name inside it);
    by default it goes into ``run_dir``. A record whose last line was cut short (a killed
    run) is reported up to that line; ``notes`` (when given) receives what was skipped,
    which the pages show too.
    """
    notes = [] if notes is None else notes
    run = Path(run_dir)
    if run.is_file() and run.name in ("episode.jsonl", "results.jsonl"):
        run = run.parent
    if not run.is_dir():
        raise BklvaError("no such folder", path=str(run))
    if (run / "results.jsonl").is_file():
        kind, default = "evaluation", EVALUATION_PAGE
    elif (run / "episode.jsonl").is_file():
        kind, default = "episode", EPISODE_PAGE
    else:
        raise BklvaError("not a bklva record: the folder holds neither episode.jsonl (an episode) "
                         "nor results.jsonl (an evaluation)", path=str(run))
    page = run / default if out is None else Path(out)
    if page.is_dir():
        page = page / default
    if out is not None and page.parent.is_dir():
        output_file(page, "the report")  # a page the user names: never a device; refused before any work
        for record in ("episode.jsonl", "results.jsonl", "summary.md", "results.json", "results.csv"):
            if same_file(page, run / record):
                raise BklvaError(f"--out would replace the record's own {record}; name another page", path=str(page))
    env = _environment()
    if kind == "episode":
        _write(page, _episode_html(env, run, page, embed, notes=notes), follow_symlinks=out is not None)
    else:
        _evaluation(env, run, page, embed, separate=out is not None, notes=notes)
    return page


def _environment():
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)),
        autoescape=True,  # every string from a record (model answers, dataset names) is untrusted text
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["num"] = _num
    env.filters["secs"] = _secs
    env.filters["pct"] = lambda v: "–" if v is None else f"{100 * v:.0f}%"
    env.filters["tf"] = lambda v: "unknown" if v is None else "true" if v else "false"
    env.filters["slug"] = lambda v: re.sub(r"[^a-z0-9]+", "-", str(v).lower()).strip("-")
    return env


def _secs(v) -> str:
    if v is None:
        return "–"
    return f"{1000 * v:.0f} ms" if v < 0.1 else f"{v:.2f} s" if v < 100 else f"{v:.0f} s"


def _num(v, digits: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, int):
        return f"{v:,}".replace(",", "\u2009")
    if isinstance(v, float):
        return f"{v:.{digits}f}"
    return str(v)


def _write(page: Path, text: str, *, follow_symlinks: bool = True) -> None:
    try:
        page.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BklvaError(f"cannot write the report: {exc.strerror or exc}", path=str(page)) from None
    # In one step: a reader never sees half a page; a device or a folder is never replaced.
    write_atomic(page, text, "the report", follow_symlinks=follow_symlinks)


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` (links resolved) lies inside ``folder`` (links resolved)."""
    p, f = os.path.realpath(path), os.path.realpath(folder)
    return p == f or p.startswith(f.rstrip(os.sep) + os.sep)


def _episode_html(env, folder: Path, page: Path, embed: bool, *, back: str | None = None,
                  context: dict | None = None, notes: list[str] | None = None) -> str:
    view = build_view(folder, load_episode(folder, notes), page.parent, embed)
    return env.get_template("episode.html.j2").render(
        v=view, back=back, ctx={"method": None, "noise_wrong": None, **(context or {})}, embed=embed, source=str(folder))


def _evaluation(env, run: Path, page: Path, embed: bool, *, separate: bool, notes: list[str]) -> None:
    own: list[str] = []
    rows = load_results(run, own)
    notes.extend(own)
    pages_dir = page.parent / (page.stem + "_episodes")
    built: dict[Path, str] = {}
    used: set[str] = set()
    for r in rows:
        r["link"], r["note"] = None, None
        ed = r.get("episode_dir")
        if not ed:
            r["note"] = "not recorded"
            continue
        folder = (run / ed).resolve()
        if not _inside(folder, run) or folder == run.resolve():
            # A record may name any path; the report reads and writes only inside the evaluation folder.
            r["note"] = "outside the evaluation folder: not followed"
            continue
        if not (folder / "episode.jsonl").is_file():
            r["note"] = "no episode.jsonl"
            continue
        if folder not in built:
            if separate:
                # An explicit page location may mean the evaluation folder is read-only: keep
                # every page beside the index instead of inside the episode folders.
                name = re.sub(r"[^A-Za-z0-9._-]+", "_", str(ed)).strip("._") or "episode"
                while name in used:
                    name += "_"
                used.add(name)
                ep_page = inside(page.parent, Path(pages_dir.name) / f"{name}.html", "the episode page")
            else:
                ep_page = folder / EPISODE_PAGE
            # A link named report.html is replaced, not written through, so nothing lands outside.
            _write(ep_page, _episode_html(env, folder, ep_page, embed, back=href(page, ep_page.parent),
                                          context={k: r.get(k) for k in ("method", "noise_wrong")}, notes=notes),
                   follow_symlinks=False)
            built[folder] = href(ep_page, page.parent)
        r["link"] = built[folder]
    summary_md = run / "summary.md"
    md = parse_markdown(read_text(summary_md, "summary.md")) if summary_md.is_file() else []
    plot_views = [{**image(run, str(p.relative_to(run)), page.parent, embed), "name": p.stem} for p in plots(run)]
    rows.sort(key=lambda r: tuple((v is None, isinstance(v, str), v if v is not None else 0)
                                  for v in (r.get("task"), r.get("method"), r.get("noise_wrong"), r.get("seed"))))
    text = env.get_template("evaluation.html.j2").render(
        rows=rows, groups=aggregate(rows), plots=plot_views, summary_md=md, source=str(run), name=run.resolve().name,
        embed=embed, notes=own)
    _write(page, text, follow_symlinks=separate)
