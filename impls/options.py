"""Solver options (`options.extra`) as data: each implementation's registry entry declares
the options it takes, and the harness validates a run's options against that schema once,
before anything is built, with the same clear error for every implementation (the option,
the value, what is allowed). Solvers may still check their own inputs."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Opt:
    kind: str                 # "bool" | "int" | "float" | "choice" | "str"
    help: str = ""
    min: float | None = None  # int / float bounds (inclusive)
    max: float | None = None
    choices: tuple = ()       # "choice": the allowed values
    pattern: str | None = None  # "str": a full-match regular expression

    def allowed(self) -> str:
        if self.kind == "bool":
            return "true or false"
        if self.kind in ("int", "float"):
            what = "an integer" if self.kind == "int" else "a finite number"
            return f"{what} in [{self.min:g}, {self.max:g}]"
        if self.kind == "choice":
            return "one of " + ", ".join(map(str, self.choices))
        return f"a string matching {self.pattern}" if self.pattern else "a string"

    def check(self, value: Any) -> Any:
        """The value, normalised, or ValueError (message without the option's name)."""
        k = self.kind
        if k in ("int", "float") and isinstance(value, str):     # from a command line
            try:
                value = float(value) if k == "float" or not value.strip().lstrip("+-").isdigit() \
                    else int(value)
            except ValueError:
                raise ValueError(f"got {value!r}; allowed: {self.allowed()}") from None
        if k == "bool":
            if isinstance(value, bool):
                return value
            if isinstance(value, (int, float)) and value in (0, 1):
                return bool(value)
            if isinstance(value, str) and value.lower() in ("true", "false", "0", "1"):
                return value.lower() in ("true", "1")
        elif k == "int":
            if isinstance(value, bool):
                pass
            elif isinstance(value, (int, float)) and math.isfinite(value) and float(value).is_integer():
                v = int(value)
                if self.min <= v <= self.max:
                    return v
        elif k == "float":
            if isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and math.isfinite(value) and self.min <= value <= self.max:
                return float(value)
        elif k == "choice":
            for c in self.choices:
                if value == c and type(value) is type(c):
                    return c
            if isinstance(value, str):        # "16" from a command line for an int choice
                for c in self.choices:
                    if str(c) == value:
                        return c
        elif k == "str":
            if isinstance(value, str) and len(value) <= 64 and (
                    self.pattern is None or re.fullmatch(self.pattern, value)):
                return value
        raise ValueError(f"got {value!r}; allowed: {self.allowed()}")


PHASE_TIMING = {"phase_timing": Opt("bool", "time each phase of the step (phase_times())")}


def validate(name: str, schema: dict, extra: dict | None) -> dict:
    """`extra` checked against `schema`; raises ValueError naming the option."""
    out = {}
    for key, value in (extra or {}).items():
        if key not in schema:
            allowed = ", ".join(sorted(schema)) or "none"
            raise ValueError(f"option '{key}': {name} does not take it; allowed options: {allowed}")
        try:
            out[key] = schema[key].check(value)
        except ValueError as exc:
            raise ValueError(f"option '{key}' of {name}: {exc}") from None
    return out
