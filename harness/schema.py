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
FRONT_REFERENCES = ("martin_moyce_1952_n2eq2", "martin_moyce_1952_n2eq1", "none")
PROBE_REFERENCES = ("marin_kleefsman_2005", "none")
# Experiment-like measurements (harness/measure.py). They change what is recorded, never
# the flow, so the case hash leaves them out (a record keeps their own hash instead).
MEASUREMENT_KEYS = ("gauges", "sensors", "column_height", "measurement")
HEIGHT_REFERENCES = ("martin_moyce_1952_n2eq2_height", "martin_moyce_1952_n2eq1_height", "none")
SERIES_REFERENCES = ("marin_spheric2", "marin_kleefsman_2005", "none")
GAUGE_METHODS = ("fluid_fraction", "highest_particle")
TOP_KINDS = ("open", "closed")
OBSTACLE_SHAPES = ("box",)

_num = {"type": "number"}
# finite numbers only (TOML allows inf and nan)
_fin = {"type": "number", "minimum": -1e12, "maximum": 1e12}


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
                "gauges": {
                    "type": "array",
                    "description": "water-height gauges: vertical lines, height above the floor face [m]",
                    "items": {
                        "type": "object", "additionalProperties": False, "required": ["name", "at"],
                        "properties": {
                            "name": {"type": "string", "pattern": "^[A-Za-z0-9_]+$"},
                            "at": {"type": "array", "items": _fin, "minItems": 1, "maxItems": 2,
                                   "description": "horizontal position, m (2D: [x]; 3D: [x, y])"},
                            "method": {"enum": list(GAUGE_METHODS),
                                       "description": "fluid_fraction (free surface where the "
                                                      "interpolated fluid fraction falls below 1/2) "
                                                      "or highest_particle"},
                            "reference": {"enum": list(SERIES_REFERENCES)},
                            "column": {"type": "string", "description": "reference column (default: the name)"},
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
                            "name": {"type": "string", "pattern": "^[A-Za-z0-9_]+$"},
                            "at": {"type": "array", "items": _fin, "minItems": 2, "maxItems": 3,
                                   "description": "m: horizontal position(s), then height above the floor face"},
                            "normal": {"type": "array", "items": _fin, "minItems": 2, "maxItems": 3,
                                       "description": "face normal into the fluid (any length > 0)"},
                            "include_walls": {"type": "boolean",
                                              "description": "average wall particles' pressure too (default false)"},
                            "reference": {"enum": list(SERIES_REFERENCES)},
                            "column": {"type": "string", "description": "reference column (default: the name)"},
                        },
                    },
                },
                "column_height": {
                    "type": "object", "additionalProperties": False, "required": ["fluid_block"],
                    "description": "residual column height at the back wall [m]",
                    "properties": {
                        "fluid_block": {"type": "string", "description": "name of the collapsing fluid block"},
                        "reference": {"enum": list(HEIGHT_REFERENCES)},
                    },
                },
                "measurement": {
                    "type": "object", "additionalProperties": False,
                    "properties": {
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
                        "average_from": _pos("s; time-average the pressure profile from this time on", False),
                    },
                },
            },
        },
    },
}
