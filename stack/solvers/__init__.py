"""Solver backends for the two per-tick problems of the controller.

- the gait LP (paper eq. 8), a :class:`LinearProgram`, solved by an :class:`LPSolver`;
- the contact-force QP (paper eq. 12), a :class:`BoxQP`, solved by a :class:`QPSolver`.

Backends are registered by name (``"exact"``, ``"proxsuite"``, ``"piqp"``) and built with
:func:`make_lp_solver` / :func:`make_qp_solver`; keyword settings go to the backend
constructor (each backend documents its settings and their accurate defaults)::

    lp = make_lp_solver("proxsuite", max_iter=200)
    for tick in ...:
        sol = lp.solve(problem)      # persistent object: warm-started every tick
"""

from __future__ import annotations

from .base import LPSolver, QPSolver
from .exact import ExactLP, ExactQP
from .piqp_backend import PiqpLP, PiqpQP
from .problems import BoxQP, LinearProgram, ProblemError, Solution
from .proxsuite_backend import ProxsuiteLP, ProxsuiteQP

__all__ = [
    "LP_BACKENDS",
    "QP_BACKENDS",
    "BoxQP",
    "LPSolver",
    "LinearProgram",
    "ProblemError",
    "QPSolver",
    "Solution",
    "UnknownSettingError",
    "UnknownSolverError",
    "available_solvers",
    "make_lp_solver",
    "make_qp_solver",
    "solver_libraries",
]

#: LP backends (paper eq. 8) by name.
LP_BACKENDS: dict[str, type[LPSolver]] = {
    "exact": ExactLP,
    "proxsuite": ProxsuiteLP,
    "piqp": PiqpLP,
}

#: QP backends (paper eq. 12) by name.
QP_BACKENDS: dict[str, type[QPSolver]] = {
    "exact": ExactQP,
    "proxsuite": ProxsuiteQP,
    "piqp": PiqpQP,
}


class UnknownSolverError(ValueError):
    """The requested backend name is not registered."""


class UnknownSettingError(TypeError):
    """A keyword setting is not accepted by the requested backend."""


def solver_libraries(name: str) -> dict[str, str]:
    """What solves the LP and the QP of backend ``name``: ``{"lp": ..., "qp": ...}``, each
    the library, its version and the build loaded (see ``_Backend.library``).

    Raises:
        UnknownSolverError: ``name`` is not a registered backend (message lists them).
    """
    return {"lp": _backend("LP", LP_BACKENDS, name).library, "qp": _backend("QP", QP_BACKENDS, name).library}


def available_solvers() -> dict[str, list[str]]:
    """Registered backend names: ``{"lp": [...], "qp": [...]}``."""
    return {"lp": list(LP_BACKENDS), "qp": list(QP_BACKENDS)}


def _backend(kind: str, registry: dict, name: str):
    """The backend class registered as ``name``, or :class:`UnknownSolverError` listing the
    valid names."""
    try:
        return registry[name]
    except (KeyError, TypeError):  # TypeError: unhashable name
        valid = ", ".join(repr(k) for k in registry)
        raise UnknownSolverError(
            f"unknown {kind} solver {name!r}; valid names: {valid}"
        ) from None


def _make(kind: str, registry: dict, name: str, settings: dict):
    cls = _backend(kind, registry, name)
    accepted = cls.setting_names()
    unknown = [k for k in settings if k not in accepted]
    if unknown:
        raise UnknownSettingError(
            f"{kind} solver {name!r} ({cls.__name__}) got unknown setting(s) "
            f"{', '.join(repr(k) for k in unknown)}; accepted: "
            f"{', '.join(accepted) if accepted else '(none)'}"
        )
    return cls(**settings)


def make_lp_solver(name: str, **settings) -> LPSolver:
    """Build a persistent backend for the gait LP (paper eq. 8).

    Raises:
        UnknownSolverError: ``name`` not in :data:`LP_BACKENDS` (message lists them).
        UnknownSettingError: a keyword not accepted by that backend (message names it).
    """
    return _make("LP", LP_BACKENDS, name, settings)


def make_qp_solver(name: str, **settings) -> QPSolver:
    """Build a persistent backend for the contact-force QP (paper eq. 12).

    Raises:
        UnknownSolverError: ``name`` not in :data:`QP_BACKENDS` (message lists them).
        UnknownSettingError: a keyword not accepted by that backend (message names it).
    """
    return _make("QP", QP_BACKENDS, name, settings)
