"""Where each key of a scenario's TOML text lives (one pass over the lines), and error lines.

Validation errors name a key path such as `faults.2.kind`; the index maps every path to its
line once, so reporting 10,000 errors costs one pass over the text plus one lookup each (not a
scan of the text per error). Arrays of tables count their headers: `faults.2` is the third
`[[faults]]`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from recordings.files import short

MAX_SHOWN_ERRORS = 20  # error lines printed; the rest are counted

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\]]+?)\s*\]\]?")
_PART = r"""(?:[A-Za-z0-9_-]+|"[^"]*"|'[^']*')"""
_KEY = re.compile(rf"^\s*({_PART}(?:\s*\.\s*{_PART})*)\s*=")
_INLINE_KEY = re.compile(r"[{,]\s*([A-Za-z0-9_-]+)\s*=")
Path = tuple[str, ...]


def _parts(dotted: str) -> list[str]:
    """`a."b.c".d` -> [a, b.c, d] in one pass (dots inside quotes do not split)."""
    parts, cur, quote = [], [], ""
    for ch in dotted:
        if quote:
            if ch == quote:
                quote = ""
            else:
                cur.append(ch)
        elif ch in "\"'":
            quote = ch
        elif ch == ".":
            parts.append("".join(cur).strip())
            cur = []
        else:
            cur.append(ch)
    parts.append("".join(cur).strip())
    return parts


class LineIndex:
    """Dotted key path (array indices as numbers) -> first line where it is written."""

    def __init__(self, text: str) -> None:
        self.lines: dict[Path, int] = {}
        arrays: dict[Path, int] = {}
        table: Path = ()
        in_string = ""
        for no, line in enumerate(text.splitlines(), start=1):
            if in_string:  # inside a multi-line string: no keys here
                if line.count(in_string) % 2 == 1:
                    in_string = ""
                continue
            header = _HEADER.match(line)
            if header:
                names = tuple(_parts(header.group(2)))
                if header.group(1) == "[[":
                    index = arrays.get(names, -1) + 1
                    arrays[names] = index
                    table = (*names, str(index))
                else:
                    table = names
                self._note(table, no)
                continue
            key = _KEY.match(line)
            if not key:
                continue
            path = (*table, *_parts(key.group(1)))
            self._note(path, no)
            rest = line[key.end():]
            for q in ('"""', "'''"):
                if rest.count(q) % 2 == 1:
                    in_string = q
            if "{" in rest:  # an inline table: its keys are on this line
                for inner in _INLINE_KEY.finditer(rest):
                    self.lines.setdefault((*path, inner.group(1)), no)

    def _note(self, path: Path, no: int) -> None:
        for i in range(1, len(path) + 1):
            self.lines.setdefault(path[:i], no)

    def line_of(self, loc: Sequence[int | str]) -> int | None:
        """The line of the longest prefix of `loc` that is written in the text."""
        path = tuple(str(p) for p in loc)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return None


def error_lines(where: str, errors: list[tuple[Sequence[int | str], str]], text: str) -> str:
    """One self-contained line per error (`where: line N: key: what`), at most
    MAX_SHOWN_ERRORS of them, every echoed value cut short."""
    index = LineIndex(text)
    out = []
    for loc, what in errors[:MAX_SHOWN_ERRORS]:
        key = short(".".join(str(p) for p in loc) or "<scenario>", 80)
        line = index.line_of(loc)
        at = f" (line {line})" if line else ""
        out.append(f"{where}: invalid scenario: {key}{at}: {short(what, 300)}")
    if len(errors) > MAX_SHOWN_ERRORS:
        out.append(f"{where}: invalid scenario: ... and {len(errors) - MAX_SHOWN_ERRORS} more "
                   "errors")
    return "\n".join(out)
