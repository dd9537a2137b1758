"""The part of RON (Rusty Object Notation) servod's files use, read into Python values and
written back: structs `(key: value, …)` as dicts (an optional struct name before the
bracket is ignored), tuples `(a, b)` and lists `[a, b]` as lists, numbers, strings, `true`,
`false`, `Some(x)` as x and `None`; `//` and `/* */` comments are skipped. Enough for the
board and camera files, which servod's serde types also read.
"""

import json
import math
import re


class RonError(ValueError):
    """Text that is not of the RON subset, with the offset where reading stopped."""


_TOKEN = re.compile(
    r"""\s+|//[^\n]*|/\*.*?\*/
    |(?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)
    |(?P<str>"(?:[^"\\]|\\.)*")
    |(?P<ident>[A-Za-z_][A-Za-z0-9_]*)
    |(?P<punct>[()\[\]:,])""",
    re.S | re.X,
)


def _tokens(text: str) -> list[tuple[str, str, int]]:
    out, i = [], 0
    while i < len(text):
        m = _TOKEN.match(text, i)
        if not m:
            raise RonError(f"offset {i}: cannot read {text[i : i + 20]!r}")
        kind = m.lastgroup
        if kind:
            out.append((kind, m.group(kind), i))
        i = m.end()
    return out


def loads(text: str):
    """The value the RON text writes."""
    toks = _tokens(text)
    pos = 0

    def peek(k: int = 0):
        return toks[pos + k] if pos + k < len(toks) else ("end", "", len(text))

    def take(value: str | None = None):
        nonlocal pos
        t = peek()
        if value is not None and t[1] != value:
            raise RonError(f"offset {t[2]}: expected {value!r}, found {t[1] or 'the end'!r}")
        pos += 1
        return t

    def value():
        kind, tok, at = peek()
        if kind == "num":
            take()
            return float(tok) if any(c in tok for c in ".eE") else int(tok)
        if kind == "str":
            take()
            return json.loads(tok)  # RON's escapes are JSON's
        if kind == "ident":
            take()
            if tok in ("true", "false"):
                return tok == "true"
            if tok == "None":
                return None
            if tok in ("inf", "NaN"):
                return math.inf if tok == "inf" else math.nan
            if tok == "Some":
                take("(")
                v = value()
                take(")")
                return v
            if peek()[1] != "(":
                return tok  # a unit enum variant
            return value()  # a named struct or tuple: the name is not kept
        if tok == "[":
            return sequence("[", "]")
        if tok == "(":
            # A struct if its first item is `name:`, else a tuple.
            if peek(1)[0] == "ident" and peek(2)[1] == ":":
                take("(")
                out = {}
                while peek()[1] != ")":
                    key = take()
                    if key[0] != "ident":
                        raise RonError(f"offset {key[2]}: expected a field name, found {key[1]!r}")
                    take(":")
                    if key[1] in out:
                        raise RonError(f"offset {key[2]}: field {key[1]!r} appears twice")
                    out[key[1]] = value()
                    if peek()[1] != ")":
                        take(",")
                take(")")
                return out
            return sequence("(", ")")
        raise RonError(f"offset {at}: expected a value, found {tok or 'the end'!r}")

    def sequence(open_: str, close: str) -> list:
        take(open_)
        out = []
        while peek()[1] != close:
            out.append(value())
            if peek()[1] != close:
                take(",")
        take(close)
        return out

    v = value()
    if pos != len(toks):
        raise RonError(f"offset {peek()[2]}: unexpected {peek()[1]!r} after the value")
    return v


def load_file(path: str, error: type[Exception]):
    """The value of the RON file at `path`; `error` with the file's name and the reason when
    it cannot be read or is not RON."""
    try:
        text = open(path, encoding="utf-8").read()
    except OSError as e:
        raise error(f"{path}: {e.strerror}") from None
    try:
        return loads(text)
    except RonError as e:
        raise error(f"{path}: not RON ({e})") from None


def dumps(v, indent: int = 0) -> str:
    """RON text of a value: dicts as structs, lists as lists, tuples as tuples, None as
    `None`. Floats are written so that they read back exactly."""
    pad = "    " * (indent + 1)
    if v is None:
        return "None"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{v} has no RON number")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, dict) and indent > 0 and all(not isinstance(x, dict | list | tuple) for x in v.values()):
        return "(" + ", ".join(f"{k}: {dumps(x)}" for k, x in v.items()) + ")"  # a record: one line
    if isinstance(v, dict):
        items = [f"{pad}{k}: {dumps(x, indent + 1)}," for k, x in v.items()]
        return "(\n" + "\n".join(items) + "\n" + "    " * indent + ")"
    if isinstance(v, tuple):
        return "(" + ", ".join(dumps(x, indent) for x in v) + ")"
    if isinstance(v, list):
        if all(not isinstance(x, dict | list) for x in v):
            return "[" + ", ".join(dumps(x, indent) for x in v) + "]"
        return "[\n" + "\n".join(f"{pad}{dumps(x, indent + 1)}," for x in v) + "\n" + "    " * indent + "]"
    raise TypeError(f"no RON for {type(v).__name__}")
