"""Tactical safety layer: decentralised discrete-time CBF-QP filter.

``CBFFilter(CBFConfig(...))`` minimally modifies nominal (omega, a) commands so that no
pair of aircraft comes closer than ``separation_km`` (0.15 km), between steps included.
``MVPFilter(MVPConfig(...))`` is the classic baseline, BlueSky's modified voltage potential
conflict resolution with the same interface (:mod:`safety.mvp`).
See :mod:`safety.cbf_filter` (the filter), :mod:`safety.barriers` (symbolic dynamics and
barriers, casadi), :mod:`safety.constraint_rows` (each aircraft's QP rows from the barrier
terms), :mod:`safety.qp` (exact batched QP solver) and :mod:`safety.qp_reference` (the
cvxpy reference solver the tests check it against).
"""

from safety.barriers import BARRIERS, BarrierModel, check_control_affine, get_barrier_model
from safety.cbf_filter import CBFConfig, CBFFilter, input_box
from safety.mvp import MVPConfig, MVPFilter
from safety.qp import (
    STATUS_EVADE,
    STATUS_FALLBACK,
    STATUS_INACTIVE,
    STATUS_NOMINAL,
    STATUS_SLACK,
    STATUS_SOLVED,
    QPBatch,
    QPSolution,
    solve_batch,
)

__all__ = [
    "BARRIERS",
    "BarrierModel",
    "CBFConfig",
    "CBFFilter",
    "MVPConfig",
    "MVPFilter",
    "QPBatch",
    "QPSolution",
    "STATUS_EVADE",
    "STATUS_FALLBACK",
    "STATUS_INACTIVE",
    "STATUS_NOMINAL",
    "STATUS_SLACK",
    "STATUS_SOLVED",
    "check_control_affine",
    "get_barrier_model",
    "input_box",
    "solve_batch",
]
