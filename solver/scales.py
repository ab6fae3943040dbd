"""Scales of the non-dimensional program variables (km, 100 m/s, 100 kN, 10 s).

In raw SI units Clarabel needs about three times the iterations.
"""

L0 = 1_000.0
"""Length scale (m)."""
V0 = 100.0
"""Speed scale (m/s)."""
F0 = 1e5
"""Force scale (N)."""
T0 = L0 / V0
"""Time scale (s)."""
E0 = F0 * L0
"""Energy scale (J)."""
MIN_TIME_ENERGY_WEIGHT = 1e-2
"""Weight of the energy in the minimum-time objective (scaled units): among the fastest runs, the
cheapest, which keeps `e` tight at a cost of < 0.1 s per 28 kWh. At 1e-3 the solver's gap
tolerance (1e-6 of a scaled time of ~200) left `e` up to 0.15 % above the energy of the forces,
and a delayed 40 km re-plan on very low adhesion stopped on insufficient progress."""
OVERSPEED_WEIGHT = 1e3
"""Objective weight of speed-limit excess (scaled b) when the limits are soft: dominates time."""
