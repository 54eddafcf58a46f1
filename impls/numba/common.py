"""Shared host-side setup of the Numba solvers (`numba`, `numba-cuda`): the
parameter vectors and cell-grid geometry, laid out as the python reference
(2D as 3D with y = 0, cells of width re, one spare cell each side)."""

from __future__ import annotations

import numpy as np

from emps_bench.impls.base import FLUID, GHOST, WALL, BucketGrid  # noqa: F401 (the kernels' particle types)

# float parameter slots (cf) and integer slots (ci)
(F_RE, F_RE2, F_RLIM2, F_A1, F_A2, F_A3, F_N0, F_DT, F_DT2, F_E1, F_RHOF, F_RHOW,
 F_GX, F_GY, F_GZ, F_MINX, F_MINY, F_MINZ, F_MAXX, F_MAXY, F_MAXZ, F_DB,
 F_ZERO, F_ONE) = range(24)
(I_N, I_NBX, I_NBY, I_NBZ, I_NB, I_YD, I_VISC, I_COLL) = range(8)
N_CF, N_CI = 24, 8


Geometry = BucketGrid   # 3-component parameters and the bucket grid (impls/base.py)


def param_vectors(p, geo: Geometry, n: int, fp):
    cf = np.zeros(N_CF, dtype=np.float64)
    cf[F_RE], cf[F_RE2], cf[F_RLIM2] = p.re, p.re * p.re, p.rlim * p.rlim
    cf[F_A1], cf[F_A2], cf[F_A3], cf[F_N0] = p.A1, p.A2, p.A3, p.n0
    cf[F_DT], cf[F_DT2], cf[F_E1] = p.dt, p.dt * p.dt, 1.0 + p.restitution
    cf[F_RHOF], cf[F_RHOW] = p.rho_fluid, p.rho_wall
    cf[F_GX:F_GZ + 1] = geo.g
    cf[F_MINX:F_MINZ + 1] = geo.dmin
    cf[F_MAXX:F_MAXZ + 1] = geo.dmax
    cf[F_DB] = geo.db
    cf[F_ZERO], cf[F_ONE] = 0.0, 1.0
    ci = np.zeros(N_CI, dtype=np.int64)
    ci[I_N], ci[I_NBX], ci[I_NBY], ci[I_NBZ], ci[I_NB] = n, geo.nbx, geo.nby, geo.nbz, geo.nb
    ci[I_YD] = 1 if p.dim == 3 else 0
    ci[I_VISC], ci[I_COLL] = int(bool(p.viscosity)), int(bool(p.collision))
    return cf.astype(fp), ci


def to3(state_arr: np.ndarray, dim: int, fp) -> np.ndarray:
    a = np.asarray(state_arr, dtype=np.float64)
    if dim == 2:
        a = np.column_stack([a[:, 0], np.zeros(a.shape[0]), a[:, 1]])
    return np.ascontiguousarray(a, dtype=fp)


def from3(a: np.ndarray, dim: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return np.ascontiguousarray(a[:, [0, 2]] if dim == 2 else a)
