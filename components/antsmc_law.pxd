# Cython declarations augmenting antsmc_law.py (compiled route only; components/native.py):
# math.tanh and math.sqrt of antsmc_law.py are C's, the functions CPython's math module calls.
from libc cimport math
