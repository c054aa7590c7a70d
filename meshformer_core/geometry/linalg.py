"""Sparse symmetric positive definite solves every stage shares: Jacobi-preconditioned conjugate
gradients (the Nehab enhancement, the silhouette fit, the depth maps of firmly anchored rounds).
"""

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import cg


def solve_spd(matrix, rhs: np.ndarray, x0=None, rtol: float = 1e-6, maxiter: int = 2000):
    """Solve matrix x = rhs, matrix (n, n) sparse symmetric positive definite with a positive
    diagonal, by conjugate gradients preconditioned with the inverse diagonal, from x0 (n,)
    (None: zeros) to a residual under rtol |rhs|. Returns x (n,) and whether it converged within
    maxiter iterations (if not, x is the last iterate: still a descent from x0)."""
    x, info = cg(matrix, rhs, x0=x0, rtol=rtol, atol=0.0, maxiter=maxiter,
                 M=sp.diags(1.0 / matrix.diagonal()))
    return x, info == 0
