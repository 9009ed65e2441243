"""Pure-Python components of the ANTSMC AUV target-tracking system.

Cao, Sun, Zhang, Jiao, Wang, Liu, "Target tracking control of underactuated AUV based on
adaptive nonsingular terminal sliding mode control", Int. J. Adv. Robotic Systems, 2020,
DOI 10.1177/1729881420919941; equations as corrected in ``docs/equations.md``
(summarised in ``docs/equations.md``).

Modules: :mod:`.plant` (WL-4 model (1)-(2)), :mod:`.target` (law (49) and other trajectories),
:mod:`.sensor` (tracking variables (3)-(7)), :mod:`.guidance` (virtual laws (9)-(14)),
:mod:`.rbf` (network (38)-(40), (47)), :mod:`.controller` (ANTSMC (18)-(47)),
:mod:`.integrators` (fixed-step RK schemes), :mod:`.variables` (declarations and checks),
:mod:`.state` (plain-data snapshots of a component's whole state: the FMU state).

Standard library only, relative imports only: the package is bundled, under a versioned name,
into each FMU's resources.
"""

__version__ = "0.1.0"

# the route of the compiled modules (components/native.py): chosen once, before any of them
# is imported
from . import native as _native  # noqa: E402

_native.install(__name__, __path__[0])
