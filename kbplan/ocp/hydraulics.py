"""The default bound on the force rates, from the pressure build-up of a valve-fed cylinder.

A cylinder's force can only change as fast as its valve can build up (or release) pressure in
the compressed oil. The pressure build-up of a chamber of volume V fed with the flow Q is
(the bulk-modulus definition; P. Nachtwey, "Modeling Pressure Changes in Hydraulic Systems",
Hydraulics & Pneumatics, 2021)::

    dp/dt = B / V (Q - dV/dt)

so at rest (dV/dt = 0) the force rate of a piston of area A is dF/dt = A B Q / V. For the
default crane's cylinders (200 mm bores, ``kbplan/crane/presets/default.yaml``):

* A = pi 0.1^2 = 0.0314 m^2;
* V = 0.036 m^3: the chamber at mid-stroke (1 m of A) plus 5 l of hose and valve volume;
* B = 1.6 GPa: mineral hydraulic oil (about 1.4-1.8 GPa; entrained air and hoses lower the
  effective value, which would lower the rate too);
* Q = 86 l/min (1.43e-3 m^3/s): a proportional valve section of a large loader crane
  (60-150 l/min per section).

dF/dt = 0.0314 * 1.6e9 * 1.43e-3 / 0.036 = 2.0e6 N/s: the full force range of +-1 MN is
crossed in 1 s, a step of 1 MN (the paper's plans on the default crane) takes 0.5 s. The valve
spool itself (time constants of tens of ms) is faster than this and is not modelled. The slew
drive and the extension get the same figure (N m/s and N/s), a stated choice: the paper gives
neither drive.
"""

from __future__ import annotations

import math

AREA_M2 = math.pi * 0.1**2
VOLUME_M3 = 0.036
BULK_MODULUS_PA = 1.6e9
VALVE_FLOW_M3_S = 86e-3 / 60


def cylinder_force_rate(area: float = AREA_M2, volume: float = VOLUME_M3,
                        bulk_modulus: float = BULK_MODULUS_PA,
                        flow: float = VALVE_FLOW_M3_S) -> float:
    """dF/dt = A B Q / V, N/s: the force rate the valve's flow can build up at rest."""
    return area * bulk_modulus * flow / volume


#: bounds.u_rate_max: "valve" (slew N m/s, extension, inner, outer cylinder N/s): the rate
#: above, to 0.1 MN/s (2.0014e6 -> 2.0e6 N/s), the same figure for all four drives
VALVE_RATE_MAX = (round(cylinder_force_rate(), -5),) * 4
