"""Plain (non-JSON) output of the `snake` command: a short table, each value with its unit at a sensible precision.

The JSON output (--json) is the full-precision contract (docs/schema.md); this is for a reader: 6 significant
digits, lists of per-wheel values at 4, and the unit beside each value (docs/schema.md's units).
"""

from __future__ import annotations

#: Unit (or what a number is scaled by) of each key of `snake periodic --json`; a key missing here is printed
#: without one.
UNITS = {
    "omega": "rad/s", "delta_d_over_l": "l (per period)", "delta_theta": "rad (per period)",
    "slip_percent": "% of the period, per wheel", "d_p_over_l": "l (per period)", "gamma": "rad",
    "kappa": "1/l", "mean_speed": "m/s", "periods": "periods simulated", "wall_s": "s",
    "floquet": "multipliers (real, or [re, im])",
    "normal_force_ratio": "[min, max] of N_i / (m_i g), per wheel", "friction_usage": "max |lambda_i| / (mu_i N_i)",
    "slip_floor": "l omega", "slip_percent_common": "% at the common floor", "slip_percent_force": "% at the cone",
    "delta_d_error": "l", "slip_percent_error": "%", "shape_error": "rad", "steps_per_period": "steps",
}


def _fmt(v, digits: int = 6) -> str:
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return "null" if v is None else str(v)
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x, 4) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k}: {_fmt(x, 4)}" for k, x in v.items()) + "}"
    return str(v)


def plain_table(out: dict, units: dict[str, str] | None = None) -> str:
    """``out`` (e.g. a `snake periodic --json` object) as lines "key  value  unit", aligned; ``units`` adds to or
    overrides UNITS."""
    units = {**UNITS, **(units or {})}
    rows = [(k, _fmt(v), units.get(k, "")) for k, v in out.items()]
    wk = max(len(r[0]) for r in rows)
    wv = min(max(len(r[1]) for r in rows), 40)
    return "\n".join(f"{k:<{wk}}  {v:<{wv}}  {u}".rstrip() for k, v, u in rows)


#: The columns of `snake orbits`' plain table: (key of an orbit's JSON, heading with its unit).
ORBIT_COLUMNS = (("branch", "branch"), ("delta_d_over_l", "Delta d [l]"), ("delta_theta", "Delta theta [rad]"),
                 ("slip_percent", "slip [% of period, per wheel]"), ("basin", "basin [share of starts]"),
                 ("stable", "stable"))


def orbit_table(orbits: list[dict]) -> str:
    """`snake orbits`' orbits (their --json objects) as an aligned table, one row an orbit: a wheel's slip % that the
    engine could not resolve prints as null, as in the JSON."""
    rows = [[h for _, h in ORBIT_COLUMNS]] + [[_fmt(o.get(k)) for k, _ in ORBIT_COLUMNS] for o in orbits]
    widths = [max(len(r[j]) for r in rows) for j in range(len(ORBIT_COLUMNS))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows)
