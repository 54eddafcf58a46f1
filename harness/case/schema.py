"""JSON Schema of an EMPS case file (TOML), with units and allowed values.

Every case file in `cases/` is validated against CASE_SCHEMA on load (after
command-line overrides are applied), then by the semantic checks in
`harness.case.case` (lengths that depend on the dimension, water inside the tank,
end time >= dt, ...). Units are SI; lengths given "in spacings" are multiples
of geometry.spacing (l0).
"""

from __future__ import annotations

PRECISIONS = ("f64", "f32")
TERMS = ("viscosity", "gravity", "collision")
OBSERVABLES = ("front", "probes", "hydrostatic")
FRONT_REFERENCES = ("martin_moyce_1952_n2eq2", "martin_moyce_1952_n2eq1", "none")
PROBE_REFERENCES = ("marin_kleefsman_2005", "none")
# Experiment-like measurements (harness/run/measure.py). They change what is recorded, never
# the flow, so the case hash leaves them out (a record keeps their own hash instead).
MEASUREMENT_KEYS = ("gauges", "sensors", "column_height", "measurement")
HEIGHT_REFERENCES = ("martin_moyce_1952_n2eq2_height", "martin_moyce_1952_n2eq1_height", "none")
SERIES_REFERENCES = ("marin_spheric2", "marin_kleefsman_2005", "none")
GAUGE_METHODS = ("fluid_fraction", "highest_particle")
LATTICES = ("vertex", "cell_centred")
REFERENCE_MAX = 1000          # characters of a reference (a built-in name or a file path)


def _reference(builtins: tuple) -> dict:
    """A reference data set: a built-in name, a .csv / .csv.gz file (a path relative to the
    case file, with its own header: harness/case/datafile.py) or none; the semantic pass
    (harness.case.case) loads it and checks that its kind fits the observable."""
    return {"type": "string", "minLength": 1, "maxLength": REFERENCE_MAX,
            "description": f"a built-in data set ({', '.join(builtins)}), a path to a .csv or "
                           ".csv.gz data set relative to the case file, or none"}
TOP_KINDS = ("open", "closed")
OBSTACLE_SHAPES = ("box",)

# Every number of a case has a stated range: JSON Schema bounds alone let NaN through
# (every comparison with NaN is false) and say nothing of magnitudes that overflow what
# is derived from them (cell counts, step counts, c^2), so each range is finite and the
# semantic pass in harness.case.case rejects non-finite values first, naming the field.
LENGTH_MAX_M = 1.0e4          # any coordinate or length of a case, m
PAD_MAX = 1.0e4               # domain padding, spacings
SPACING_RANGE = (1.0e-6, 100.0)
DT_RANGE = (1.0e-9, 10.0)
END_TIME_MAX_S = 1.0e6
INT_MAX_STEPS = 10**9         # steps of one run (case end_time / dt, or --steps)
NAME_PATTERN = r"[a-z0-9_]{1,64}"          # case, fluid block and obstacle names (full match)
PROBE_NAME_PATTERN = r"[A-Za-z0-9_]{1,64}"  # probe names, reference columns (full match)
TEXT_MAX = 2000               # description, source

# Command-line numbers, checked by the same helper as the case (harness.case.case.check_number):
# option -> (low, high, integer). Threads beyond the machine's logical cores are accepted with a
# warning (recorded: impl.oversubscribed) up to THREADS_MAX.
THREADS_MAX = 256
OPTION_LIMITS: dict = {
    "--steps": (0, INT_MAX_STEPS, True),
    "--threads": (1, THREADS_MAX, True),
    "--repeat": (1, 1000, True),
    "--wait-timeout": (0, 7 * 86400, False),     # s a plan waits for a results folder in use
    "--warmup": (0, 10**6, True),
    "--threshold": (0.0, 1.0e6, False),
    "--end-time": (1.0e-9, END_TIME_MAX_S, False),
    "--check-every": (1, INT_MAX_STEPS, True),
    "--switch-steps": (0, INT_MAX_STEPS, True),
    "--switch-repeat": (1, 1000, True),
    "--slice-end": (1.0e-9, END_TIME_MAX_S, False),
    "--threads3d": (1, THREADS_MAX, True),
    "--min-bytes": (0, 10**9, True),             # a live shard's size (emps results archive)
}


def _fmt(x: float) -> str:
    return f"{x:g}"


def range_text(lo: float, hi: float, lo_excl: bool = False, hi_excl: bool = False) -> str:
    return f"{'(' if lo_excl else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_excl else ']'}"


def _num(desc: str, lo: float, hi: float, lo_excl: bool = False, integer: bool = False) -> dict:
    """A finite number in a stated range; the range is part of the description."""
    d = {"type": "integer" if integer else "number",
         "exclusiveMinimum" if lo_excl else "minimum": lo, "maximum": hi,
         "description": f"{desc}, in {range_text(lo, hi, lo_excl)}"}
    return d


def _vec(desc: str, min_items: int = 1, max_items: int = 3, lo: float = -LENGTH_MAX_M,
         hi: float = LENGTH_MAX_M, lo_excl: bool = False) -> dict:
    return {"type": "array", "items": _num(desc, lo, hi, lo_excl), "minItems": min_items,
            "maxItems": max_items, "description": f"{desc}, each in {range_text(lo, hi, lo_excl)}"}


def _pos(desc: str, hi: float, exclusive: bool = True) -> dict:
    return _num(desc, 0, hi, lo_excl=exclusive)


def _name(desc: str, pattern: str = NAME_PATTERN) -> dict:
    return {"type": "string", "pattern": f"^{pattern}$", "maxLength": 64,
            "description": f"{desc} (full match of {pattern})"}


def _text() -> dict:
    return {"type": "string", "maxLength": TEXT_MAX}


CASE_SCHEMA: dict = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "EMPS case",
    "type": "object",
    "additionalProperties": False,
    "required": ["schema_version", "case", "physics", "geometry", "run"],
    "properties": {
        "schema_version": {"const": 1, "description": "case file format version (1)"},
        "case": {
            "type": "object", "additionalProperties": False, "required": ["name"],
            "properties": {
                "name": _name("case name: lower-case letters, digits, _, at most 64"),
                "description": _text(),
                "source": _text(),
            },
        },
        "physics": {
            "type": "object", "additionalProperties": False,
            "required": ["dimension", "sound_speed", "gravity"],
            "properties": {
                "dimension": {"enum": [2, 3], "description": "2 or 3"},
                "fluid_density": _pos("kg/m^3", 1.0e5),
                "wall_density": _pos("kg/m^3", 1.0e5),
                "kinematic_viscosity": _pos("m^2/s", 10.0, exclusive=False),
                "gravity": _vec("m/s^2, one component per dimension (vertical last)", 2, 3, -1.0e3, 1.0e3),
                "sound_speed": _pos("artificial sound speed c, m/s", 1.0e4),
                "influence_radius": _num("re / l0", 1.0, 6.0, lo_excl=True),
                "restitution": _num("collision restitution ratio e", 0.0, 1.0),
                "collision_distance": _num("rlim / l0", 0.0, 1.0, lo_excl=True),
                "terms": {
                    "type": "object", "additionalProperties": False,
                    "properties": {t: {"type": "boolean"} for t in TERMS},
                    "description": "physics switches; a term that is off costs no work",
                },
            },
        },
        "geometry": {
            "type": "object", "additionalProperties": False,
            "required": ["spacing", "tank_inner", "wall_top", "fluid", "domain"],
            "properties": {
                "spacing": _num("initial particle spacing l0, m", *SPACING_RANGE),
                "wall_layers": _num("wall particle layers", 1, 10, integer=True),
                "tank_inner": _vec("inner horizontal lengths of the tank, m (2D: [x]; 3D: [x, y])", 1, 2,
                                   0.0, LENGTH_MAX_M, lo_excl=True),
                "wall_top": _pos("height of the side walls' last row, m", LENGTH_MAX_M),
                "top": {"enum": list(TOP_KINDS), "description": "open or closed (a lid of wall_layers rows)"},
                "lattice": {"enum": list(LATTICES),
                            "description": "vertex (default: sites at i l0, inclusive bounds) or "
                                           "cell_centred (particle centres at (i + 1/2) l0, one "
                                           "cell per particle inside each block and the tank)"},
                "fluid": {
                    "type": "array", "minItems": 1,
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "min", "max"],
                        "properties": {
                            "name": _name("block name"),
                            "min": _vec("m, one component per dimension", 2, 3),
                            "max": _vec("m, one component per dimension", 2, 3),
                        },
                    },
                },
                "obstacles": {
                    "type": "array",
                    "items": {
                        "type": "object", "additionalProperties": False,
                        "required": ["name", "shape", "min", "max"],
                        "properties": {
                            "name": _name("block name"),
                            "shape": {"enum": list(OBSTACLE_SHAPES)},
                            "min": _vec("m", 2, 3),
                            "max": _vec("m", 2, 3),
                        },
                    },
                },
                "domain": {
                    "type": "object", "additionalProperties": False, "required": ["min", "max"],
                    "description": "particles outside [min - pad_min l0, max + pad_max l0] become ghosts",
                    "properties": {
                        "min": _vec("m", 2, 3),
                        "max": _vec("m", 2, 3),
                        "pad_min": _vec("in spacings, added below min", 2, 3, 0.0, PAD_MAX),
                        "pad_max": _vec("in spacings, added above max", 2, 3, 0.0, PAD_MAX),
                    },
                },
            },
        },
        "run": {
            "type": "object", "additionalProperties": False, "required": ["dt", "end_time"],
            "properties": {
                "dt": _num("time step, s", *DT_RANGE),
                "end_time": _pos("simulated end time, s, >= dt", END_TIME_MAX_S),
                "output_every": _num("steps between outputs", 1, INT_MAX_STEPS, integer=True),
                "precision": {"enum": list(PRECISIONS), "description": "f64 or f32"},
                "stability": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "check_every": _num("steps between blow-up checks", 1, INT_MAX_STEPS, integer=True),
                        "early_leak_time": _pos("s; a fluid particle leaving the domain before this is a blow-up",
                                                END_TIME_MAX_S, False),
                        "max_speed_over_c": _pos("a speed above this many sound speeds is a blow-up", 1.0e3),
                        "ke_growth_factor": _num("kinetic energy above this times the initial energy budget "
                                                 "is a blow-up", 1.0, 1.0e12, lo_excl=True),
                        "max_ghost_fraction": _num("more fluid than this fraction lost to ghosts is a blow-up",
                                                   0.0, 1.0, lo_excl=True),
                    },
                },
            },
        },
        "observables": {
            "type": "object", "additionalProperties": False,
            "properties": {
                "record": {"type": "array", "items": {"enum": list(OBSERVABLES)}, "uniqueItems": True,
                           "description": "optional observables: " + ", ".join(OBSERVABLES)},
                "front": {
                    "type": "object", "additionalProperties": False, "required": ["fluid_block"],
                    "properties": {
                        "fluid_block": _name("name of the collapsing fluid block"),
                        "reference": _reference(FRONT_REFERENCES),
                    },
                },
                "probes": {
                    "type": "array",
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "at"],
                        "properties": {
                            "name": _name("probe name", PROBE_NAME_PATTERN),
                            "at": _vec("horizontal position, m (2D: [x]; 3D: [x, y])", 1, 2),
                            "reference_column": _name("column of the reference data", PROBE_NAME_PATTERN),
                        },
                    },
                },
                "probe_reference": {"enum": list(PROBE_REFERENCES)},
                "gauges": {
                    "type": "array",
                    "description": "water-height gauges: vertical lines, height above the floor face [m]",
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "at"],
                        "properties": {
                            "name": _name("gauge name", PROBE_NAME_PATTERN),
                            "at": _vec("horizontal position, m (2D: [x]; 3D: [x, y])", 1, 2),
                            "method": {"enum": list(GAUGE_METHODS),
                                       "description": "fluid_fraction (free surface where the "
                                                      "interpolated fluid fraction falls below 1/2) "
                                                      "or highest_particle"},
                            "reference": _reference(SERIES_REFERENCES),
                            "column": _name("reference column (default: the name)", PROBE_NAME_PATTERN),
                        },
                    },
                },
                "sensors": {
                    "type": "array",
                    "description": "pressure sensors on a wall or obstacle face [Pa]",
                    "items": {
                        "type": "object", "additionalProperties": False,
                        "required": ["name", "at", "normal"],
                        "properties": {
                            "name": _name("sensor name", PROBE_NAME_PATTERN),
                            "at": _vec("m: horizontal position(s), then height above the floor face", 2, 3),
                            "normal": _vec("face normal into the fluid (any length > 0)", 2, 3, -1e3, 1e3),
                            "include_walls": {"type": "boolean",
                                              "description": "average wall particles' pressure too (default false)"},
                            "source": {"enum": ["fluid", "fluid_and_walls", "wall_face"],
                                       "description": "particles averaged: fluid (default), fluid_and_walls, "
                                                      "or wall_face (the face layer of wall particles)"},
                            "reference": _reference(SERIES_REFERENCES),
                            "column": _name("reference column (default: the name)", PROBE_NAME_PATTERN),
                        },
                    },
                },
                "column_height": {
                    "type": "object", "additionalProperties": False, "required": ["fluid_block"],
                    "description": "residual column height at the back wall [m]",
                    "properties": {
                        "fluid_block": _name("name of the collapsing fluid block"),
                        "reference": _reference(HEIGHT_REFERENCES),
                    },
                },
                "measurement": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "sample_in_runs": {"type": "boolean",
                                           "description": "emps run and emps bench sample the sensors every "
                                                          "sample_every steps too, in an untimed measurement "
                                                          "pass before the timed repeats (emps validate "
                                                          "always does)"},
                        "sample_every": {"type": "integer", "minimum": 1, "maximum": 100000,
                                         "description": "steps between pressure-sensor samples, >= 1"},
                        "filter_window": {"type": "number", "exclusiveMinimum": 0, "maximum": 10.0,
                                          "description": "s; centred moving-average window of the sensors, in (0, 10]"},
                        "kernel_support": {"type": "number", "minimum": 1.5, "maximum": 4.0,
                                           "description": "gauge/sensor kernel support radius in spacings, [1.5, 4]"},
                        "front_height": {"type": "number", "exclusiveMinimum": 0, "maximum": 10.0,
                                         "description": "m; also record the front of the fluid within this "
                                                        "height of the floor face (front_Z_fixed), a "
                                                        "threshold fixed in metres, in (0, 10]"},
                    },
                },
                "hydrostatic": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "average_from": _pos("s; time-average the pressure profile from this time on", END_TIME_MAX_S, False),
                    },
                },
            },
        },
    },
}
