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


def _tokens(text: str, path: str | None):
    line = 1
    i = 0
    n = len(text)
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            i += 1
        elif c.isspace():
            i += 1
        elif c == ";":
            while i < n and text[i] != "\n":
                i += 1
        elif c in "()":
            yield c, line
            i += 1
        else:
            j = i
            while j < n and not text[j].isspace() and text[j] not in "();":
                j += 1
            # PDDL names are case-insensitive; Fast Downward lowercases them too.
            yield text[i:j].lower(), line
            i = j


def parse_sexprs(text: str, path: str | None = None) -> list[SList]:
    """Parse every top-level parenthesised form of ``text``."""
    stack: list[tuple[list[SExpr], int]] = []
    top: list[SList] = []
    for tok, line in _tokens(text, path):
        if tok == "(":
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
