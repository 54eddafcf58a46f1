"""numba-cuda import shim (no numerics here).

numba-cuda 0.30.x (the version on the GPU machine's image) registers an overload
of ``np.row_stack`` at import, and numpy 2.5 removed ``np.row_stack`` (deprecated
since 2.0 in favour of its exact alias ``np.vstack``): ``import numba.cuda`` then
fails with ``AttributeError: module 'numpy' has no attribute 'row_stack'``.
Restoring the alias before the import lets that numba-cuda load; nothing in this
project calls np.row_stack. With a numpy that still has it this does nothing.
"""

import numpy as np


def restore_numpy_aliases() -> list:
    """Put back numpy aliases that numba-cuda 0.30 expects; return what was added."""
    added = []
    if not hasattr(np, "row_stack"):
        np.row_stack = np.vstack
        added.append("row_stack")
    return added
