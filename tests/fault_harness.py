"""What every fault case checks: the exit status, one clear line, no traceback, and that
nothing outside the places a command may write has changed.

``Sandbox`` is a temporary folder that is also the working directory; a case runs
``bklva.cli.main`` in-process (a traceback would escape it and fail the test) and then
compares every file under the sandbox, by content, with the snapshot taken before.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from bklva.cli import main

FETCH = Path(__file__).resolve().parents[1] / "src" / "bklva" / "data" / "problems" / "fetch"

# Lines a command may print on stderr besides its one message: warnings, the continuation
# lines of a message that lists details (indented), argparse's usage line, progress.
_EXTRA = ("bklva: warning:", "  ", "usage: ", "bklva: grounding", "bklva: grounded")


@dataclass
class Outcome:
    code: int
    out: str
    err: str

    @property
    def message_lines(self) -> list[str]:
        return [line for line in self.err.splitlines() if line and not line.startswith(_EXTRA)]


def _snapshot(root: Path) -> dict[str, str]:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath, name)
            rel = str(p.relative_to(root))
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            elif p.is_file():
                out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()
            elif p.is_dir():
                out[rel] = "dir"
            else:
                out[rel] = "special"
    return out


class Sandbox:
    def __init__(self, root: Path, capsys, monkeypatch):
        self.root = root
        self._capsys = capsys
        monkeypatch.chdir(root)
        monkeypatch.setenv("BKLVA_CACHE", str(root / "cache"))
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        monkeypatch.delenv("OPENAI_BASE_URL", raising=False)
        (root / "in").mkdir()
        for name in ("domain.pddl", "problem.pddl"):
            shutil.copy(FETCH / name, root / "in" / name)

    def write(self, rel: str, text: str | bytes) -> Path:
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            p.write_bytes(text)
        else:
            p.write_text(text)
        return p

    def run(self, *args, allowed: tuple[str, ...] = ()) -> Outcome:
        """Run ``bklva ARGS``; fail if anything changed under the sandbox outside ``allowed``
        (relative paths; a path allows everything under it; the model cache is always allowed)."""
        before = _snapshot(self.root)
        self._capsys.readouterr()
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse's own usage errors
            code = exc.code if isinstance(exc.code, int) else 2
        captured = self._capsys.readouterr()
        after = _snapshot(self.root)
        ok = tuple(allowed) + ("cache",)
        changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k)
                         and not any(k == a or k.startswith(a.rstrip("/") + "/") for a in ok))
        assert not changed, f"bklva {' '.join(map(str, args))} changed files outside {ok}: {changed}"
        assert "Traceback" not in captured.err and "Traceback" not in captured.out
        return Outcome(code, captured.out, captured.err)

    def expect_error(self, *args, match: str = "", code: int = 2, allowed: tuple[str, ...] = ()) -> Outcome:
        """Bad input: exit ``code``, exactly one message line, starting 'bklva: error:', containing ``match``."""
        r = self.run(*args, allowed=allowed)
        assert r.code == code, (args, r.code, r.err)
        lines = r.message_lines
        assert len(lines) == 1, (args, r.err)
        # "bklva: error: ..." from bklva, "bklva COMMAND: error: ..." from argparse's usage check
        assert re.match(r"bklva( [a-z]+)*: error: ", lines[0]), (args, lines[0])
        assert match.lower() in lines[0].lower(), (args, match, lines[0])
        return r
