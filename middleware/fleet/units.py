"""The constrained value types every zfleet schema uses: scenario, specs, wire messages, faults.

One vocabulary, so a bound is stated once and every decoder (TOML scenario, ``--set``, msgpack
on the wire, a runtime ChaosRequest) enforces it the same way.

**Finiteness.** msgspec's ``Meta`` has no ``allow_inf_nan``; but NaN fails every comparison and
+-inf fails a finite upper / lower bound, so each float type here carries *both* bounds: a
value that passes is finite. That keeps the check inside msgspec's decoder (no Python
post-check per field, no cost on the hot wire path beyond two comparisons).

Bounds are physical, generous, and documented in docs/SCENARIOS.md ("Bounds"): durations up to
a day, control periods 0.1 ms to 1 s, timeouts up to an hour, positions within 1,000 km.
Cross-field rules (``physics_dt <= dt``, weights summing to 1, names that exist) are code: the
scenario loader's checks (``launch/scenario.py``) and
:func:`zfleet.middleware.fleet.faults.check_fault`.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

DAY_S = 86_400.0  # longest run / fault / path time: one day of sim time
HOUR_S = 3_600.0  # longest timeout or wait (start-up, a step, a neighbour, a backoff)
BIG = 1e9  # magnitude bound of a generic finite float (wire state, commands)

# ---- floats (both bounds: finite by construction) ------------------------------------------
Finite = Annotated[float, msgspec.Meta(ge=-BIG, le=BIG)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=BIG)]
Positive = Annotated[float, msgspec.Meta(gt=0.0, le=BIG)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]  # probabilities, convex weights
# a mean squared distance, m^2: squares of distances a day of driving can reach (> BIG^2 / 1e-2)
MeanSquare = Annotated[float, msgspec.Meta(ge=0.0, le=1e20)]
# a position or offset, m: within 1,000 km of the origin
Meters = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
PositiveMeters = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]
NonNegativeMeters = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
# a sim time or duration, s
Seconds = Annotated[float, msgspec.Meta(ge=0.0, le=DAY_S)]
PositiveSeconds = Annotated[float, msgspec.Meta(gt=0.0, le=DAY_S)]
# how long something is waited for, s
# a Unix time stamp, s (time.time(): about 1.8e9 now, past BIG's bound in a few decades)
WallTime = Annotated[float, msgspec.Meta(ge=0.0, le=1e11)]
Timeout = Annotated[float, msgspec.Meta(gt=0.0, le=HOUR_S)]
# a control period: 0.1 ms (10 kHz) to 1 s; an RK4 sub-step may go down to 10 us
ControlPeriod = Annotated[float, msgspec.Meta(ge=1e-4, le=1.0)]
PhysicsStep = Annotated[float, msgspec.Meta(ge=1e-5, le=1.0)]
# an actuator delay, s (the paper's tau = 0.1 s)
Delay = Annotated[float, msgspec.Meta(ge=0.0, lt=5.0)]
Speed = Annotated[float, msgspec.Meta(ge=0.0, le=1e3)]  # m/s
PositiveSpeed = Annotated[float, msgspec.Meta(gt=0.0, le=1e3)]
PositiveAccel = Annotated[float, msgspec.Meta(gt=0.0, le=1e4)]  # m/s^2
Gain = Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]  # a non-negative gain or weight
PositiveGain = Annotated[float, msgspec.Meta(gt=0.0, le=1e6)]  # a feedback gain a law needs
# a ratio of the true plant's parameter to the nominal one (density, inertia)
Scale = Annotated[float, msgspec.Meta(ge=0.01, le=100.0)]

# ---- integers ------------------------------------------------------------------------------
Tick = Annotated[int, msgspec.Meta(ge=-1, le=2**53)]
Seed = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
Count = Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]

# ---- strings -------------------------------------------------------------------------------
# An id (vehicle, fleet, node): 1-64 characters; which characters is keys.NAME_CHARS, checked
# in code (docs/adr/0002-ids-checked-in-code.md).
ID_MAX = 64
Id = Annotated[str, msgspec.Meta(min_length=1, max_length=ID_MAX)]
ShortText = Annotated[str, msgspec.Meta(max_length=256)]  # a link pattern, a model name
Text = Annotated[str, msgspec.Meta(max_length=4096)]  # a description, a detail

Vec3 = tuple[Finite, Finite, Finite]
Point3 = tuple[Meters, Meters, Meters]
Velocity = Annotated[float, msgspec.Meta(ge=-1e3, le=1e3)]  # m/s, a wind or current
Velocity3 = tuple[Velocity, Velocity, Velocity]
