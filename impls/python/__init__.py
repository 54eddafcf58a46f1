"""`python`: pure-Python reference implementation (always available)."""


def load():
    from .solver import PythonSolver
    return PythonSolver
