# Cython declarations augmenting guidance.py (compiled route only; components/native.py):
# math.cos, sin, tan of guidance.py are C's, the functions CPython's math module calls.
from libc cimport math
