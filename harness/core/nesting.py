"""How deeply a text nests brackets: the guard in front of recursive parsers (tomllib), so that
a hostile file is refused with a message instead of a RecursionError."""

from __future__ import annotations


def nesting_depth(text: str) -> int:
    """The deepest nesting of [ and { outside strings and comments (an upper bound on what
    the TOML parser recurses into; table headers count one level)."""
    depth = best = 0
    quote = None
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote or (c == "\n" and quote in ("'", '"')):
                quote = None
        elif c in "\"'":
            quote = c
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth = max(0, depth - 1)
        elif c == "\n" and depth and text[i + 1:i + 2] == "[":
            depth = 0
        i += 1
    return best
