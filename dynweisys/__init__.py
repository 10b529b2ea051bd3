"""dynweisys: dynamic, continuous, CoG-independent weighing with a loader.

Implements the dissertation "Dynamic, Continuous, and Center of Gravity Independent
Weighing with a Loader" as a library (see README). SI units inside (m, rad, s, N, Pa, kg).
"""

__version__ = "0.1.0"
