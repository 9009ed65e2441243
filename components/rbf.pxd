# Cython declarations augmenting rbf.py (compiled route only; components/native.py):
# math.exp and math.sqrt of rbf.py are C's exp() and sqrt(), the functions CPython's math
# module calls, without a Python call around each.
from libc cimport math
