"""JSON Schema of an EMPS case file (TOML), with units and allowed values.

Every case file in `cases/` is validated against CASE_SCHEMA on load (after
command-line overrides are applied), then by the semantic checks in
`harness.case` (lengths that depend on the dimension, water inside the tank,
end time >= dt, ...). Units are SI; lengths given "in spacings" are multiples
of geometry.spacing (l0).
"""

from __future__ import annotations

PRECISIONS = ("f64", "f32")
TERMS = ("viscosity", "gravity", "collision")
OBSERVABLES = ("front", "probes", "hydrostatic")
FRONT_REFERENCES = ("martin_moyce_1952_n2eq2", "none")
PROBE_REFERENCES = ("marin_kleefsman_2005", "none")
TOP_KINDS = ("open", "closed")
OBSTACLE_SHAPES = ("box",)

_num = {"type": "number"}


def _vec(desc: str, min_items: int = 1, max_items: int = 3) -> dict:
    return {"type": "array", "items": _num, "minItems": min_items, "maxItems": max_items,
            "description": desc}


def _pos(desc: str, exclusive: bool = True) -> dict:
    key = "exclusiveMinimum" if exclusive else "minimum"
    return {"type": "number", key: 0, "description": desc}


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
                "name": {"type": "string", "pattern": "^[a-z0-9_]+$",
                         "description": "case name: lower-case letters, digits, _"},
                "description": {"type": "string"},
                "source": {"type": "string", "description": "where the case comes from"},
            },
        },
        "physics": {
            "type": "object", "additionalProperties": False,
            "required": ["dimension", "sound_speed", "gravity"],
            "properties": {
                "dimension": {"enum": [2, 3], "description": "2 or 3"},
                "fluid_density": _pos("kg/m^3, > 0"),
                "wall_density": _pos("kg/m^3, > 0"),
                "kinematic_viscosity": _pos("m^2/s, >= 0", exclusive=False),
                "gravity": _vec("m/s^2, one component per dimension (vertical last)", 2, 3),
                "sound_speed": _pos("artificial sound speed c, m/s, > 0"),
                "influence_radius": {"type": "number", "exclusiveMinimum": 1.0, "maximum": 6.0,
                                     "description": "re / l0, in (1, 6]"},
                "restitution": {"type": "number", "minimum": 0.0, "maximum": 1.0,
                                "description": "collision restitution ratio e, in [0, 1]"},
                "collision_distance": {"type": "number", "exclusiveMinimum": 0.0, "maximum": 1.0,
                                       "description": "rlim / l0, in (0, 1]"},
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
                "spacing": _pos("initial particle spacing l0, m, > 0"),
                "wall_layers": {"type": "integer", "minimum": 1, "maximum": 10,
                                "description": "wall particle layers, 1..10"},
                "tank_inner": _vec("inner horizontal lengths of the tank, m (2D: [x]; 3D: [x, y])", 1, 2),
                "wall_top": _pos("height of the side walls' last row, m, > 0"),
                "top": {"enum": list(TOP_KINDS), "description": "open or closed (a lid of wall_layers rows)"},
                "fluid": {
                    "type": "array", "minItems": 1,
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "min", "max"],
                        "properties": {
                            "name": {"type": "string", "pattern": "^[a-z0-9_]+$"},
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
                            "name": {"type": "string", "pattern": "^[a-z0-9_]+$"},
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
                        "pad_min": _vec("in spacings, added below min", 2, 3),
                        "pad_max": _vec("in spacings, added above max", 2, 3),
                    },
                },
            },
        },
        "run": {
            "type": "object", "additionalProperties": False, "required": ["dt", "end_time"],
            "properties": {
                "dt": _pos("time step, s, > 0"),
                "end_time": _pos("simulated end time, s, >= dt"),
                "output_every": {"type": "integer", "minimum": 1,
                                 "description": "steps between outputs, >= 1"},
                "precision": {"enum": list(PRECISIONS), "description": "f64 or f32"},
                "stability": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "check_every": {"type": "integer", "minimum": 1,
                                        "description": "steps between blow-up checks, >= 1"},
                        "early_leak_time": _pos("s; a fluid particle leaving the domain before this is a blow-up", False),
                        "max_speed_over_c": _pos("a speed above this many sound speeds is a blow-up, > 0"),
                        "ke_growth_factor": {"type": "number", "exclusiveMinimum": 1.0,
                                             "description": "kinetic energy above this times the initial energy budget is a blow-up, > 1"},
                        "max_ghost_fraction": {"type": "number", "exclusiveMinimum": 0.0, "maximum": 1.0,
                                               "description": "more fluid than this fraction lost to ghosts is a blow-up, in (0, 1]"},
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
                        "fluid_block": {"type": "string", "description": "name of the collapsing fluid block"},
                        "reference": {"enum": list(FRONT_REFERENCES)},
                    },
                },
                "probes": {
                    "type": "array",
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "at"],
                        "properties": {
                            "name": {"type": "string", "pattern": "^[A-Za-z0-9_]+$"},
                            "at": _vec("horizontal position, m (2D: [x]; 3D: [x, y])", 1, 2),
                            "reference_column": {"type": "string"},
                        },
                    },
                },
                "probe_reference": {"enum": list(PROBE_REFERENCES)},
                "hydrostatic": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
                        "average_from": _pos("s; time-average the pressure profile from this time on", False),
                    },
                },
            },
        },
    },
}
