"""S-expressions with line numbers, the first stage of reading PDDL.

A reader of our own rather than a library parser: the contingent-planning
files we must read (the CLG benchmark set among them) use ``:observe``,
``oneof``, ``unknown`` and ``(:hidden ...)`` without declaring
``:contingent``, place ``(:constants ...)`` after ``(:predicates ...)`` and
leave out ``:parameters``; unified-planning's reader rejects several of them
as written and Fast Downward's parser knows no sensing at all. Keeping every
token's line lets each later error point at the place in the file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from bklva.errors import PDDLSyntaxError


@dataclass(frozen=True)
class Token:
    """One symbol, with the line it was read from."""

    text: str
    line: int

    def __str__(self) -> str:
        return self.text


@dataclass(frozen=True)
class SList:
    """A parenthesised list; ``line`` is the line of its opening parenthesis."""

    items: tuple["SExpr", ...]
    line: int

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index):
        return self.items[index]

    def head(self) -> str | None:
        """The first item's text when it is a symbol, else None."""
        if self.items and isinstance(self.items[0], Token):
            return self.items[0].text
        return None


SExpr = Token | SList


_TOKEN = re.compile(r"(\n)|;[^\n]*|([()])|([^\s();]+)")


def _tokens(text: str, path: str | None):
    """(token, line) pairs: '(' and ')', and symbols lowercased; comments and spaces skipped.

    One regular expression does the scanning (a loop over characters in Python reads a
    40 MB problem in tens of seconds; this reads it in a few)."""
    line = 1
    for m in _TOKEN.finditer(text):
        newline, paren, symbol = m.groups()
        if newline:
            line += 1
        elif paren:
            yield paren, line
        elif symbol:
            # PDDL names are case-insensitive; Fast Downward lowercases them too.
            yield symbol.lower(), line


# Forms nested deeper than this are refused with file and line. Every later stage (the
# reader, grounding, the translations) walks formulas recursively, one Python frame or a
# few per level; real domains nest a dozen levels, so the limit costs nothing and keeps a
# 10,000-deep (and ...) from ending in a RecursionError.
MAX_DEPTH = 100


def parse_sexprs(text: str, path: str | None = None) -> list[SList]:
    """Parse every top-level parenthesised form of ``text`` (nested at most MAX_DEPTH deep)."""
    stack: list[tuple[list[SExpr], int]] = []
    top: list[SList] = []
    for tok, line in _tokens(text, path):
        if tok == "(":
            if len(stack) >= MAX_DEPTH:
                raise PDDLSyntaxError(f"parentheses nested more than {MAX_DEPTH} deep; bklva reads formulas "
                                      f"up to {MAX_DEPTH} levels", path=path, line=line)
            stack.append(([], line))
        elif tok == ")":
            if not stack:
                raise PDDLSyntaxError("unexpected ')' with no matching '('", path=path, line=line)
            items, start = stack.pop()
            node = SList(tuple(items), start)
            if stack:
                stack[-1][0].append(node)
            else:
                top.append(node)
        else:
            if not stack:
                raise PDDLSyntaxError(
                    f"unexpected symbol {tok!r} outside any parenthesised form", path=path, line=line
                )
            stack[-1][0].append(Token(tok, line))
    if stack:
        raise PDDLSyntaxError(
            "missing ')': the form opened here is never closed", path=path, line=stack[-1][1]
        )
    return top


def balanced_end(text: str, start: int) -> int | None:
    """Index just past the parenthesis that closes the one at ``text[start]``; None if it never closes."""
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            depth -= 1
            if depth == 0:
                return i + 1
    return None
