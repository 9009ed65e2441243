# Cython declarations augmenting plant.py (compiled route only; components/native.py):
# math.sin, cos, atan, copysign, isfinite of plant.py are C's, the functions CPython's math
# module calls (pi, radians, degrees are imported from Python's math).
from libc cimport math
