"""Slots of the small parameter and state fields that the Taichi kernels
(kernels_paper.py, kernels_tuned.py) read, and the solver (solver.py) writes.

Scalar parameters live in small fields, not compile-time constants, so the compiled
kernels, and Taichi's offline cache, serve every case (docs/EMPS-SPEC.md section 2
gives the parameters; no deviation).

GPU note (Taichi 1.7.4): a value computed in a kernel's serial part and read in its
parallel loops travels through a "global tmp" buffer that Taichi packs at 4-byte
offsets without aligning 8-byte values. An f64 at offset 4 is fine on x86 but is
CUDA_ERROR_MISALIGNED_ADDRESS on the GPU. So every kernel reads its float parameters
inside the parallel loops and only i32 loop bounds cross; tests/test_taichi.py checks
the compiled IR for misaligned 8-byte temporaries on the CPU.
"""

import taichi as ti

# float parameter slots (field cf) and integer slots (field ci)
(F_RE, F_RE2, F_RLIM2, F_A1, F_A2, F_A3, F_N0, F_DT, F_DT2, F_E1, F_RHOF, F_RHOW,
 F_GX, F_GY, F_GZ, F_MINX, F_MINY, F_MINZ, F_MAXX, F_MAXY, F_MAXZ, F_DB) = range(22)
(I_N, I_NBX, I_NBY, I_NBZ, I_NB, I_YD, I_VISC, I_COLL, I_NCHUNK) = range(9)
N_CF, N_CI = 24, 12
CHUNK = 32                        # fan-in of the tuned prefix sum's levels
TOPB = 64                         # slots per block of the CPU's rebuild test

# neighbour-loop modes
M_VISC, M_COLL, M_N, M_PMIN, M_GRAD = range(5)

# tuned variant: integer slots of its ci field (beyond the shared ones) and its
# scalar state field st
I_NW, I_NS, I_M, I_ALWAYS, I_CAP = 9, 10, 11, 12, 13
N_CI_T = 16
F_RL2, F_SKIN = 22, 23                      # (list radius)^2, the skin now (m)
S_FLAG, S_NLIVE, S_NACT, S_OVF, S_NREB, S_HELD, S_UPD, S_NTOP = range(8)
# tuned variant: its float state field sf (fp): the largest and second largest displacement
# since the build (being reduced), their sum at the last position update, the target steps
# between rebuilds (0: the fixed skin), the skin's range (m), re (m), the margin
SF_D1, SF_D2, SF_DSUM, SF_N, SF_MIN, SF_MAX, SF_RE, SF_MARGIN, SF_COST, SF_DIM = range(10)
N_SF = 10


def field_makers(fb, fp):
    """(vec(size), scal(dtype, size)): dense fields of 3-vectors of fp / of scalars, placed
    in the FieldsBuilder fb (one SNode tree per kernels object, destroyed on close)."""
    def vec(size):
        f = ti.Vector.field(3, fp)
        fb.dense(ti.i, size).place(f)
        return f

    def scal(dt, size):
        f = ti.field(dt)
        fb.dense(ti.i, size).place(f)
        return f
    return vec, scal


@ti.func
def inside_domain(cf: ti.template(), x):
    """x within [MIN, MAX] of the parameter field cf (False for a NaN)."""
    return (cf[F_MINX] <= x[0]) and (x[0] <= cf[F_MAXX]) and \
        (cf[F_MINY] <= x[1]) and (x[1] <= cf[F_MAXY]) and \
        (cf[F_MINZ] <= x[2]) and (x[2] <= cf[F_MAXZ])
