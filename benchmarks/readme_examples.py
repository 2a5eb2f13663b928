"""Rewrite the example outputs in README.md from real runs.

Every code block that follows a line ``<!-- example: COMMAND -->`` in the README is
replaced by what ``COMMAND`` prints on stdout when run now (from a fresh temporary
folder, with this checkout's ``bklva``), so the README shows what a new user will see
rather than what an earlier version printed. Timings are those of the machine it runs
on. Run from the repository root:

    python benchmarks/readme_examples.py            # rewrite README.md
    python benchmarks/readme_examples.py --check    # exit 1 if an example's text (timings aside) changed
"""

from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^<!-- example: (.+?) -->\n```\n(.*?)```\n", re.M | re.S)
_TIMES = re.compile(r"\d+\.\d+")


def run(command: str) -> str:
    args = shlex.split(command)
    if args[0] != "bklva":
        raise SystemExit(f"readme_examples.py: only bklva commands are run, not {command!r}")
    with tempfile.TemporaryDirectory() as cwd:
        r = subprocess.run([sys.executable, "-m", "bklva.cli", *args[1:]], cwd=cwd, capture_output=True, text=True,
                           timeout=600)
    if r.returncode not in (0, 1):
        raise SystemExit(f"readme_examples.py: {command!r} exited {r.returncode}:\n{r.stderr}")
    return r.stdout


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="readme_examples.py", description=__doc__.splitlines()[0])
    p.add_argument("--readme", type=Path, default=REPO / "README.md")
    p.add_argument("--check", action="store_true", help="compare instead of rewriting (numbers with decimals ignored)")
    args = p.parse_args(argv)
    text = args.readme.read_text(encoding="utf-8")
    stale = []

    def replace(m: re.Match) -> str:
        fresh = run(m.group(1))
        if _TIMES.sub("#", fresh) != _TIMES.sub("#", m.group(2)):
            stale.append(m.group(1))
        return f"<!-- example: {m.group(1)} -->\n```\n{fresh}```\n"

    new = MARKER.sub(replace, text)
    if args.check:
        for c in stale:
            print(f"README.md: the example of {c!r} is out of date (run benchmarks/readme_examples.py)")
        return 1 if stale else 0
    args.readme.write_text(new, encoding="utf-8")
    print(f"rewrote {len(MARKER.findall(text))} example(s) in {args.readme.name}"
          + (f"; changed: {', '.join(stale)}" if stale else "; none changed"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
