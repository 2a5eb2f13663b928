"""What the benchmark scripts write into docs pages about how they ran, shared by them.

Pages name commands and paths as a reader types them from the repository root: output-only
options (where the script also wrote JSON or the page) are left out of the command, and
paths are shown relative to the repository.
"""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
OUTPUT_ONLY = ("--json", "--out")  # change where results go, not what they are


def shown_path(p: Path | str) -> str:
    """A path relative to the repository root where it lies in or beside it."""
    p = Path(p).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return os.path.relpath(p, REPO) if p.is_relative_to(REPO.parent) else str(p)


def shown_text(text: str) -> str:
    """``text`` (a warning, say) with the absolute folder beside the repository written relatively."""
    return text.replace(str(REPO.parent) + os.sep, "../")


def command_line(argv: list[str] | None = None) -> str:
    """The command as a reader reruns it from the repository root, output-only options left out."""
    args = list(sys.argv if argv is None else argv)
    kept, skip = [], False
    for a in args:
        if skip:
            skip = False
            continue
        if a in OUTPUT_ONLY:
            skip = True
            continue
        if a.split("=", 1)[0] in OUTPUT_ONLY:
            continue
        kept.append(a)
    cmd = shlex.join(["python", *kept])
    cwd = Path.cwd().resolve()
    return cmd if cwd == REPO else f"cd {shlex.quote(shown_path(cwd))} && {cmd}"


def add_force(parser) -> None:
    """``--force``: let a partial run replace the committed page and its data (see :func:`check_partial`)."""
    parser.add_argument("--force", action="store_true",
                        help="let a partial run (a subset, fewer runs) replace the committed page and its data")


def check_partial(parser, args, subset: list[str], committed) -> None:
    """A quick look (``subset``: the options given that make the run partial, e.g. ``['--sizes']``) never
    replaces a committed page or its data (``committed``: their default paths) unless ``--force``:
    the page would show the subset as if it were the whole measurement. One line, exit 2."""
    if not subset or getattr(args, "force", False):
        return
    keep = {Path(c).resolve() for c in committed}
    hit = [shown_path(p) for p in (getattr(args, "json", None), getattr(args, "out", None))
           if p and Path(p).resolve() in keep]
    if hit:
        parser.error(f"{', '.join(subset)} make(s) this a partial run, which would replace the committed "
                     f"{' and '.join(hit)}; write elsewhere (--out FILE, --json FILE) or add --force")
