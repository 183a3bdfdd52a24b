"""The matrix exponential in numpy alone, for the plant's exact discretisation.

Scaling and squaring with a diagonal Padé approximant (Higham, "The scaling and squaring
method for the matrix exponential revisited", SIAM J. Matrix Anal. Appl. 26, 2005): the
lowest degree m in {3, 5, 7, 9, 13} whose bound θ_m holds the 1-norm, else degree 13 on
A / 2^s. ``scipy.linalg.expm`` does the same job; importing it costs 0.3 s here and tens of
seconds in the emulated VM of the vcan suite, in every process that simulates. The two
agree to 1e-13 relative on the plant's matrices (tests/test_sim_expm.py).
"""

from __future__ import annotations

import math

import numpy as np

#: θ_m: the largest 1-norm for which degree m meets double precision (Higham 2005, table 2.3).
_THETA = {3: 1.495585217958292e-2, 5: 2.539398330063230e-1, 7: 9.504178996162932e-1,
          9: 2.097847961257068e0, 13: 5.371920351148152e0}

#: Coefficients of the degree-m Padé numerator, constant term first.
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
        110880.0, 3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
         129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
         40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}


def expm(a: np.ndarray) -> np.ndarray:
    """e^A of a square real matrix."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != a.shape[1]:
        raise ValueError(f"expm needs a square matrix, got shape {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("expm needs a finite matrix")
    norm = float(np.abs(a).sum(axis=0).max()) if a.size else 0.0
    for m in (3, 5, 7, 9):
        if norm <= _THETA[m]:
            return _pade(a, m)
    squarings = max(0, math.ceil(math.log2(norm / _THETA[13]))) if norm > 0 else 0
    e = _pade(a / 2.0**squarings, 13)
    for _ in range(squarings):
        e = e @ e
    return e


def _pade(a: np.ndarray, m: int) -> np.ndarray:
    """The degree-m Padé approximant r_m(A) = (V - U)^-1 (V + U), U odd and V even in A."""
    b = _PADE[m]
    eye = np.eye(len(a))
    a2 = a @ a
    if m < 13:
        powers = [eye, a2]
        while len(powers) < (m + 1) // 2:
            powers.append(powers[-1] @ a2)
        u = a @ sum(b[2 * k + 1] * p for k, p in enumerate(powers))
        v = sum(b[2 * k] * p for k, p in enumerate(powers))
    else:
        a4 = a2 @ a2
        a6 = a4 @ a2
        u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2)
                 + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
        v = (a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2)
             + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye)
    return np.linalg.solve(v - u, v + u)
