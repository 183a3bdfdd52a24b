"""Physical constants and unit factors shared by every module (one definition each)."""

import math

#: Standard gravity [m/s²] (ISO 80000-3).
GRAVITY_MPS2 = 9.80665
KMH_PER_MPS = 3.6
DEG_PER_RAD = 180.0 / math.pi
