"""The physical range of every numeric option of the `snake` command: one table, used by the parser's type functions.

A value outside its option's range is refused at parse time, exit 2, naming the option (the engines' own checks
name internal fields, and values like ``--m0 1e308`` overflowed m g to inf and still "converged"). The ranges are
generous bounds on a wheeled snake that can be built and simulated, chosen so that every engine still runs at
both ends (checked: the hybrid model at omega 0.01 and 1000 rad/s, g 0.1 and 100 m/s^2, h and l 1 mm and 10 m,
masses 0.1 g and 1000 kg, mu 0.001 and 10) - not limits of validity of the model. The reasoning is each range's
``why``; docs/schema.md ("Input ranges") is this table (``python -m snake_mj.cli.ranges`` prints it; a test holds
the two equal).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

from analytic.robot import MAX_LINKS

PI = math.pi


@dataclass(frozen=True)
class Range:
    """Closed interval [lo, hi] of an option, in ``unit``; ``integer`` for a count."""

    lo: float
    hi: float
    unit: str
    why: str
    integer: bool = False

    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{_num(self.lo)} .. {_num(self.hi)}{unit}"


def _num(v: float) -> str:
    for name, x in (("pi", PI), ("2 pi", 2 * PI)):
        if abs(abs(v) - x) < 1e-12:
            return ("-" if v < 0 else "") + name
    return f"{v:g}"


_LENGTH = Range(1e-3, 10.0, "m", "a millimetre robot to a ten-metre one")
_MASS = Range(1e-4, 1e3, "kg", "0.1 g to a tonne; m g stays far from overflow")
_MU = Range(1e-3, 10.0, "", "an icy floor (0.001) to a sticky one (10)")
_OMEGA = Range(1e-2, 1e3, "rad/s", "a period of 10 minutes (quasi-static) to 160 Hz, beyond any servo")
_ANGLE = Range(-PI, PI, "rad", "a joint angle: at +-pi the links lie on each other")
_JOBS = Range(1, 1024, "", "workers at once", integer=True)
_TORQUE = Range(-10.0, 10.0, "N m", "200 times Appendix C's 0.05 N m")

#: Option -> its range (the flag as typed; --mI, --muI, --alphaJ for every link and joint).
RANGES: dict[str, Range] = {
    "--links": Range(2, MAX_LINKS, "", "links of the chain", integer=True),
    "--h": _LENGTH,
    "--l": _LENGTH,
    "--g": Range(0.1, 100.0, "m/s^2", "a small asteroid's 0.1 to 10 g"),
    "--mu": _MU,
    **{f"--m{i}": _MASS for i in range(MAX_LINKS)},
    **{f"--mu{i}": _MU for i in range(MAX_LINKS)},
    **{f"--alpha{j}": _ANGLE for j in range(1, MAX_LINKS)},
    "--beta1": _ANGLE,
    "--beta2": _ANGLE,
    "--beta": _ANGLE,
    "--lag": Range(-2 * PI, 2 * PI, "rad", "a phase, one turn either way"),
    "--omega": _OMEGA,
    "--omega-min": _OMEGA,
    "--omega-max": _OMEGA,
    # below 1e-9 rad/s the grid's own check (sweep.frange) names the results store's key resolution
    "--omega-step": Range(1e-12, 1e3, "rad/s", "a grid step; finer than 1e-9 the store cannot key it"),
    "--step": Range(1e-12, 8.0, "rad/s", "a step of the paper's 2 .. 10 rad/s grid"),
    "--slip-velocity": Range(1e-8, 1.0, "m/s", "the regularisation: far below the robot's speeds, at most 1 m/s"),
    "--cornering-stiffness": Range(1e-3, 1e6, "N/rad", "a soft tyre to a rigid blade"),
    "--steps-per-period": Range(8, 1 << 18, "", "the time stepper's grid (TimestepOptions' bounds)",
                                integer=True),
    "--converge-rtol": Range(1e-10, 0.1, "", "relative: above round-off, below 10 %"),
    "--com-height": Range(0.0, 1.0, "m", "on the ground to a metre above the axle"),
    "--wheel-pairs": Range(1e-3, 10.0, "m", "the track, as the link lengths"),
    "--wheel-radius": Range(1e-4, 1.0, "m", "0.1 mm to a metre"),
    "--wheel-mass": Range(1e-6, 100.0, "kg", "a milligram to 100 kg (and lighter than its link)"),
    "--servo-torque-limit": Range(1e-6, 1e4, "N m", "a micro servo to an industrial drive"),
    "--servo-bandwidth": Range(1e-2, 1e5, "rad/s", "as slow as the gait to far faster than MuJoCo's step"),
    "--jobs": _JOBS,
    "--budget": Range(1, 1_000_000, "", "objective evaluations", integer=True),
    "--starts": Range(1, 1000, "", "section states (each a fixed point of up to a second)", integer=True),
    "--seed": Range(0, 2**63 - 1, "", "numpy's seeds", integer=True),
    "--periods": Range(1e-2, 1e3, "", "gait periods shown"),
    "--fps": Range(1.0, 240.0, "1/s", "frames per second of a video"),
    "--speed": Range(1e-3, 100.0, "", "times real time (render.video.MAX_SPEED)"),
    "--width": Range(16, 7680, "px", "an even width up to 8K", integer=True),
    "--height": Range(16, 4320, "px", "an even height up to 8K", integer=True),
    "--tau1": _TORQUE,
    "--tau2": _TORQUE,
    "--amp1": _TORQUE,
    "--amp2": _TORQUE,
    "--phase1": Range(-2 * PI, 2 * PI, "rad", "a phase, one turn either way"),
    "--phase2": Range(-2 * PI, 2 * PI, "rad", "a phase, one turn either way"),
    "--t-end": Range(1e-6, 600.0, "s", "MuJoCo records every step: at most 10 minutes"),
    "--dt": Range(1e-7, 1e-3, "s", "MuJoCo's step: above 1 ms it does not resolve the run"),
    "--phi-max": Range(1e-3, PI - 1e-3, "rad", "an amplitude bound inside (0, pi)"),
    "--clearance": Range(0.0, 100.0, "", "abs(det W_b) / (h + l): a distance from the singular set"),
}


class RangedType:
    """argparse ``type=`` of an option with a range: the number, or ArgumentTypeError naming the range (argparse
    then names the option). ``range`` is read by the help formatter."""

    def __init__(self, flag: str) -> None:
        self.flag, self.range = flag, RANGES[flag]
        self.__name__ = "integer" if self.range.integer else "number"  # argparse's "invalid <name> value"

    def __call__(self, text: str) -> float | int:
        r = self.range
        try:
            v = int(text) if r.integer else float(text)
        except (TypeError, ValueError):
            raise argparse.ArgumentTypeError(f"must be {'an integer' if r.integer else 'a number'} in {r.text()}, "
                                             f"got {text!r}") from None
        if not (math.isfinite(v) and r.lo <= v <= r.hi):  # nan fails every comparison
            raise argparse.ArgumentTypeError(f"must be in {r.text()} ({r.why}), got {text}")
        return v


def ranged(flag: str) -> RangedType:
    """The type function of ``flag`` (a key of RANGES)."""
    return RangedType(flag)


#: A map axis (snake map --x NAME=START:STOP:STEP) -> the option whose range its values keep (eta = h / l has none:
#: RobotParams refuses what would overflow).
AXIS_OPTIONS = {"omega": "--omega", "mu": "--mu", "beta": "--beta", "beta1": "--beta1", "beta2": "--beta2",
                "lag": "--lag", **{f"alpha{j}": f"--alpha{j}" for j in range(1, MAX_LINKS)}}


def check_axis(flag: str, name: str, start: float, stop: float) -> None:
    """ValueError naming ``flag`` where a map axis' start or stop leaves its option's range."""
    option = AXIS_OPTIONS.get(name)
    if option is None:
        return
    r = RANGES[option]
    for v in (start, stop):
        if not (math.isfinite(v) and r.lo <= v <= r.hi):
            raise ValueError(f"{flag} {name}={start:g}:{stop:g}:...: {v:g} is outside {option}'s range {r.text()} "
                             f"({r.why})")


def markdown() -> str:
    """docs/schema.md's "Input ranges" table: one row per range (the per-link and per-joint options in one)."""
    rows, seen = [], set()
    for flag, r in RANGES.items():
        name = flag
        for prefix, first in (("--mu", 0), ("--m", 0), ("--alpha", 1)):
            if flag.startswith(prefix) and flag[len(prefix):].isdigit():
                name = f"`{prefix}{first}` .. `{prefix}{MAX_LINKS - 1}`"
                break
        else:
            name = f"`{flag}`"
        if name in seen:
            continue
        seen.add(name)
        kind = "integer" if r.integer else "number"
        rows.append(f"| {name} | {_num(r.lo)} | {_num(r.hi)} | {r.unit or '-'} | {kind} | {r.why} |")
    return "\n".join(["| option | min | max | unit | type | why |", "|---|---|---|---|---|---|", *rows])


if __name__ == "__main__":  # pragma: no cover
    print(markdown())
