"""LMI synthesis of the FFTC gains (cvxpy + Clarabel), certified by an independent check.

What is solved (discrete time at the ECU period; every LMI built by ``ecu.model.lmi``):

1. PDC gains ``F_i`` of the nominal reference model, eq. (25) with ``u = -sum_j mu_j F_j x``:
   Tuan-relaxed disk conditions (poles of every vertex pair ``A_i - B_i F_j`` in the blend inside
   ``|z - c| < r``) and ``|u| <= u_max`` on the invariant ellipsoid that holds the operating region.
2. FTC gains ``G_j`` of the tracking-error loop, eq. (33): the same problem on the tracking region.
   ``S_j`` solves ``B_i S_j = E_i``; with the fault at the actuator input ``E_i = B_i``, so ``S_j = 1``.
3. PI observer gains ``K_i, L_i`` of eq. (30) from the augmented state ``[x; f]`` with
   ``A_ai = [[Ad_i, Bd_i], [0, 1]]``, ``C_a = [C, 0]`` and a full Lyapunov matrix ``P``.

Each problem is normalised (for the state feedbacks, the ellipsoid that must hold the region and
the input bound fix the scale of ``X``; for the observer ``I <= P <= kappa I``) and maximises a
margin: the state feedbacks the decay rate (the smallest disk radius, by bisection), then the
smallest eigenvalue margin ``eps`` of their LMIs at a slightly backed-off radius; the observer
``eps`` in its disk. After solving, every LMI is rebuilt from the returned numbers with numpy and checked with
``eigvalsh``; the vertex loops are checked for spectral radius < 1.

Why the whole FFTC error system (34)-(36) is then stable: its matrix is block triangular. The
estimation errors ``(e_x, e_f)`` evolve on their own (eq. 31, certified by the observer's common
``P``; the premises use the measured angle and the estimated speed, so this holds where the speed
estimate has converged), and the tracking error ``e`` (eq. 33) is a certified loop (common ``X``)
driven by ``-E e_f``. A stable system driven by a signal that decays geometrically decays too: the
cascade of the two certified blocks is stable, with no need for one Lyapunov matrix for both,
which is exactly where the paper's LMI (37) fails.

``paper_lmi_37`` writes the paper's LMI literally. It cannot be feasible: its (3,3) block is 0 while
its (1,3) block is ``-E_i``; a negative semidefinite matrix with a zero diagonal block has zero
off-diagonal blocks in that row and column, so no data with ``E_i != 0`` satisfies it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
from etv_hil.ecu.model import lmi
from etv_hil.ecu.model.lmi import C_AUGMENTED, ObserverCertificate, StateFeedbackCertificate, augmented
from etv_hil.ecu.model.throttle import ThrottleModel
from etv_hil.ecu.model.ts_model import (
    ANGLE_PARTITION_OF_RULE,
    C_ELECTRICAL,
    C_MECHANICAL,
    RULES,
    SPEED_VERTEX_RULES,
    DiscreteTSModel,
    TSModel,
    electrical_model,
    mechanical_rules,
    paper_table2_seed,
    paper_vertices,
)
from etv_hil.tools.runtime.timing import DEFAULT_CONTROL_PERIOD_S

SOLVER = cp.CLARABEL
MIN_MARGIN = 1e-7
BISECTION_STEPS = 14
LOOSEST_RADIUS = 0.9999
LOOSEST_DECAY_PER_S = 0.01
HARDEST_DECAY_PER_S = 2000.0
OBSERVER_CONDITION_BOUND = 1e4


class DesignError(RuntimeError):
    """A synthesis problem the solver could not solve; the message names it and the status."""


@dataclass(frozen=True)
class DesignSettings:
    period_s: float = DEFAULT_CONTROL_PERIOD_S
    observer_center: float = 0.5
    observer_radius: float = 0.48
    """The paper's PI observer: poles in ``|z - 0.5| < 0.48``: decay >= 20 1/s (faster than the loops
    it serves), and kept away from 0 so that the gains do not turn the 1-count TPS noise into volts
    of fault estimate (a disk at 0 of radius 0.95 gives 5x the fault gain and 5x the noise, measured)."""
    mechanical_center: float = 0.5
    mechanical_radius: float = 0.45
    """The mechanical observer of the cascade: poles in ``|z - 0.5| < 0.45`` (decay >= 51 1/s). It
    must see the plate stick within a few ms: at 0.48 (decay >= 20 1/s) its speed estimate stayed
    at 0.2 rad/s through 50 ms of stiction on a 0.18 rad/s ramp, the law did not push, and the plate
    stick-slipped (ramp RMS 0.102 deg vs 0.066 at 0.45, PID 0.091; measured). Its noise no longer
    reaches the fault estimate, which the electrical observer makes."""
    electrical_center: float = 0.3
    electrical_radius: float = 0.28
    """The electrical observer: its poles are where the fault estimate settles. It reads the current,
    whose noise is small, so it can be faster than the mechanical one: with the disk at 0.5/0.48 the
    error after a -3 V fault edge peaks at 0.244 deg (suite limit 0.238), at 0.3/0.28 at 0.10 deg with
    detection in 2-3 ms, while the fault estimate under 4x sensor noise rises from 0.13 to 0.25 V
    (limit 0.3); 0.2/0.18 buys little more (0.077 deg) for more noise (0.27 V)."""
    speed_limit_rad_s: float = 80.0
    """Speed bound of the T-S region (the paper's 80 rad/s)."""
    reference_angle_rad: float = 0.05
    reference_speed_rad_s: float = 10.0
    """The region around the target where the reference model's PDC, eq. (25), takes over, certified
    with the input bound. Beyond it the reference model slews near time-optimally (ecu/DESIGN.md,
    "The reference model"): over the full travel the 12 V bound certifies only about 2 1/s of decay
    (``full_travel`` in the report), over 0.25 rad / 40 rad/s 5.7 1/s, over this region 55 1/s."""
    tracking_angle_rad: float = 0.2
    tracking_speed_rad_s: float = 20.0
    """Largest tracking error ``x - x_f`` the FTC loop, eq. (33), must handle without saturating."""


@dataclass
class StateFeedbackDesign:
    """Gains ``F_j`` (1 x 2 each, volts per state) of one PDC problem, with their certificate."""

    name: str
    gains: list[np.ndarray]
    lyapunov_x: np.ndarray
    """``X = P^-1`` in physical units."""
    region: float
    """Discrete: the certified disk radius (poles in ``|z| < region``); continuous: the decay rate
    ``alpha`` in 1/s (poles left of ``-alpha``)."""
    continuous: bool
    period_s: float
    u_max_v: float
    region_points: list[np.ndarray]
    margin: float
    solve_time_s: float
    certificate: StateFeedbackCertificate
    schedule: str = "rules"
    """``lmi.SCHEDULES``: on all four memberships, or on the angle only."""
    design_region: float | None = None
    """Angle schedule: the disk radius the gains were designed for on the sliding plate's rules
    (``region`` is then the robust certificate's, over both speed vertices)."""

    @property
    def decay_rate_per_s(self) -> float:
        return self.region if self.continuous else -math.log(self.region) / self.period_s


@dataclass
class ObserverDesign:
    gains: list[np.ndarray]
    """``[K_i; L_i]``: 3 x 1 per rule, the state rows then the fault row."""
    lyapunov_p: np.ndarray
    center: float
    radius: float
    margin: float
    solve_time_s: float
    certificate: ObserverCertificate


def _region_points(angle_rad: float, speed_rad_s: float) -> list[np.ndarray]:
    """Vertices of the diamond ``|angle| / angle_rad + |speed| / speed_rad_s <= 1``."""
    return [
        np.array([angle_rad, 0.0]),
        np.array([-angle_rad, 0.0]),
        np.array([0.0, speed_rad_s]),
        np.array([0.0, -speed_rad_s]),
    ]


def _bisect(solve_at: Callable[[float], float], feasible_end: float, hard_end: float, name: str) -> float:
    """The value closest to ``hard_end`` at which ``solve_at`` still returns a positive margin."""
    if solve_at(feasible_end) <= MIN_MARGIN:
        raise DesignError(f"{name}: infeasible even for the loosest region ({feasible_end:g})")
    good, bad = feasible_end, hard_end
    for _ in range(BISECTION_STEPS):
        middle = 0.5 * (good + bad)
        if solve_at(middle) > MIN_MARGIN:
            good = middle
        else:
            bad = middle
    return good


def _fastest_pdc(
    name: str,
    a: list[np.ndarray],
    b: list[np.ndarray],
    u_max_v: float,
    points: list[np.ndarray],
    continuous: bool,
    backoff: float,
) -> tuple[list[np.ndarray], np.ndarray, float, float]:
    """Gains, ``X``, region and margin of the fastest PDC over the rules ``a, b`` (scaled units)."""
    build = lmi.continuous_pdc_conditions if continuous else lmi.discrete_pdc_conditions
    x = cp.Variable((2, 2), symmetric=True)
    m = [cp.Variable((1, 2)) for _ in a]
    eps = cp.Variable()
    region = cp.Parameter(nonneg=True)
    # No X <= I here: the ellipsoid must hold the region and the input bound caps M X^-1 M^T, which
    # fixes the scale of X; a fixed shape (X ~ I) would forbid the Lyapunov functions stiff vertices need.
    problem = _margin_problem(eps, build(a, b, x, m, region, cp.bmat), x, m, u_max_v, points)
    loosest, hardest = (LOOSEST_DECAY_PER_S, HARDEST_DECAY_PER_S) if continuous else (LOOSEST_RADIUS, 0.0)
    chosen, margin = _bisect_and_back_off(problem, region, eps, loosest, hardest, backoff, name)
    inverse = np.linalg.inv(x.value)
    return [mi.value @ inverse for mi in m], np.array(x.value), chosen, margin


def _robust_certificate(
    name: str,
    a: list[np.ndarray],
    b: list[np.ndarray],
    gains: list[np.ndarray],
    u_max_v: float,
    points: list[np.ndarray],
    backoff: float,
) -> tuple[np.ndarray, float, float]:
    """``X``, radius and margin certifying fixed angle-scheduled ``gains`` (scaled units) for any mix
    of the speed vertices: with the gains fixed, ``M_j = F_j X`` is linear in ``X``."""
    x = cp.Variable((2, 2), symmetric=True)
    m = [gain @ x for gain in gains]
    eps = cp.Variable()
    region = cp.Parameter(nonneg=True)
    conditions = lmi.angle_scheduled_conditions(a, b, x, m, 0.0, region, cp.bmat)
    problem = _margin_problem(eps, conditions, x, m, u_max_v, points)
    chosen, margin = _bisect_and_back_off(
        problem, region, eps, LOOSEST_RADIUS, 0.0, backoff, f"{name} (any mix of the speed vertices)"
    )
    return np.array(x.value), chosen, margin


def _margin_problem(
    eps: cp.Variable, conditions: list, x: cp.Variable, m: list, u_max_v: float, points: list[np.ndarray]
) -> cp.Problem:
    """Maximise the margin ``eps <= 1`` by which every condition is positive definite (each one
    ``>> eps I``), within the region's bounds (``_bounds``)."""
    constraints = [eps <= 1.0]
    for _, condition in conditions:
        constraints.append(lmi.symmetric(condition) >> eps * np.eye(condition.shape[0]))
    constraints += _bounds(x, m, u_max_v, points)
    return cp.Problem(cp.Maximize(eps), constraints)


def _bounds(x: cp.Variable, m: list, u_max_v: float, points: list[np.ndarray]) -> list:
    """The invariant ellipsoid holds the region's vertices, and ``|F_j x| <= u_max`` on it."""
    constraints = [lmi.symmetric(lmi.ellipsoid_contains(x, point, cp.bmat)) >> 0 for point in points]
    constraints += [lmi.symmetric(lmi.input_bound(x, mi, u_max_v, cp.bmat)) >> 0 for mi in m]
    return constraints


def _bisect_and_back_off(
    problem: cp.Problem,
    region: cp.Parameter,
    eps: cp.Variable,
    loosest: float,
    hardest: float,
    backoff: float,
    name: str,
) -> tuple[float, float]:
    """The tightest feasible region by bisection, then ``backoff`` of the way back to the loosest,
    solved there (the variables keep that solution); returns that region and its margin."""

    def margin_at(value: float) -> float:
        region.value = value
        try:
            problem.solve(solver=SOLVER)
        except cp.error.SolverError:
            return -np.inf
        return float(eps.value) if problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) else -np.inf

    tightest = _bisect(margin_at, loosest, hardest, name)
    chosen = tightest + backoff * (loosest - tightest)
    margin = margin_at(chosen)
    if margin <= MIN_MARGIN:
        raise DesignError(f"{name}: no margin at the backed-off region {chosen:g}")
    return chosen, margin


def synthesize_state_feedback(
    name: str,
    a: list[np.ndarray],
    b: list[np.ndarray],
    u_max_v: float,
    region_points: list[np.ndarray],
    scale: np.ndarray,
    period_s: float,
    continuous: bool = False,
    backoff: float = 0.1,
    schedule: str = "rules",
) -> StateFeedbackDesign:
    """The fastest certifiable PDC: bisect the decay, then back off and maximise the margin.

    Discrete: the disk ``|z| < r`` with the smallest feasible ``r`` (the largest decay rate the input
    bound allows); continuous: the largest decay rate ``alpha``. The design is then solved
    ``backoff`` of the way back towards the loosest region, maximising the LMI margin there, so the
    certificate has room to spare. Solved in coordinates scaled by ``scale``.

    ``schedule="angle"`` (ecu/DESIGN.md, "Tracking gains scheduled on the angle"): one gain per
    angle zone, designed on the sliding plate's rules (the speed vertex without the smoothed
    friction's damping) and then certified, by a common ``X`` of its own, for any mix of both speed
    vertices: ``region`` and ``lyapunov_x`` are that robust certificate's, ``design_region`` the
    decay the sliding plate gets.
    """
    t = np.diag(scale)
    t_inv = np.diag(1.0 / scale)
    a_s = [t_inv @ ai @ t for ai in a]
    b_s = [t_inv @ bi for bi in b]
    started = time.perf_counter()
    rules = list(SPEED_VERTEX_RULES[1]) if schedule == "angle" else list(range(len(a)))
    points = [t_inv @ point for point in region_points]
    gains_s, x_s, design_region, margin = _fastest_pdc(
        name, [a_s[i] for i in rules], [b_s[i] for i in rules], u_max_v, points, continuous, backoff
    )
    region = design_region
    if schedule == "angle":
        gains_s = [gains_s[zone] for zone in ANGLE_PARTITION_OF_RULE]
        x_s, region, margin = _robust_certificate(name, a_s, b_s, gains_s, u_max_v, points, backoff)
    gains = [g @ t_inv for g in gains_s]
    lyapunov_x = t @ x_s @ t
    return StateFeedbackDesign(
        name=name,
        gains=gains,
        lyapunov_x=lyapunov_x,
        region=region,
        continuous=continuous,
        period_s=period_s,
        u_max_v=u_max_v,
        region_points=region_points,
        margin=margin,
        solve_time_s=time.perf_counter() - started,
        certificate=lmi.state_feedback_certificate(
            a, b, gains, lyapunov_x, region, continuous, u_max_v, region_points, schedule
        ),
        schedule=schedule,
        design_region=design_region,
    )


def synthesize_observer(
    name: str,
    rules: list[np.ndarray],
    c: np.ndarray,
    center: float,
    radius: float,
    scale: np.ndarray,
) -> ObserverDesign:
    """Observer gains ``L_i`` for the (augmented) rule matrices ``rules`` and the measurement ``c``,
    with a full common ``P``, maximising the margin of the disk LMIs ``|z - center| < radius``."""
    n, outputs = rules[0].shape[0], c.shape[0]
    t = np.diag(scale)
    t_inv = np.diag(1.0 / scale)
    scaled = [t_inv @ rule @ t for rule in rules]
    c_scaled = c @ t
    p = cp.Variable((n, n), symmetric=True)
    w = [cp.Variable((n, outputs)) for _ in rules]
    eps = cp.Variable()
    constraints = [p >> np.eye(n), p << OBSERVER_CONDITION_BOUND * np.eye(n)]
    for ai, wi in zip(scaled, w, strict=True):
        condition = lmi.observer_disk(p, ai, wi, c_scaled, center, radius, cp.bmat)
        constraints.append(lmi.symmetric(condition) >> eps * np.eye(2 * n))
    problem = cp.Problem(cp.Maximize(eps), constraints)
    started = time.perf_counter()
    try:
        problem.solve(solver=SOLVER)
    except cp.error.SolverError as exc:
        raise DesignError(f"{name}: solver failed: {exc}") from None
    if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or eps.value <= MIN_MARGIN:
        raise DesignError(f"{name}: solver status {problem.status}, margin {eps.value}")
    # Scaled gains L_s = P_s^-1 W_s act on the scaled output error; in physical units L = T L_s.
    gains = [t @ np.linalg.solve(p.value, wi.value) for wi in w]
    lyapunov_p = t_inv @ p.value @ t_inv
    return ObserverDesign(
        gains=gains,
        lyapunov_p=lyapunov_p,
        center=center,
        radius=radius,
        margin=float(eps.value),
        solve_time_s=time.perf_counter() - started,
        certificate=lmi.observer_certificate(rules, c, gains, lyapunov_p, center, radius),
    )


def paper_lmi_37(vertices: list[np.ndarray], b: np.ndarray, margin: float = 1e-6) -> dict[str, object]:
    """The paper's Theorem, LMI (37), for all 16 (i, j) pairs, exactly as printed (continuous time).

    Variables: X, P2 symmetric positive definite (P3 = I), H1_i, H2_i, G_j; E_i = B_i, C_i = [1 0].
    """
    c = np.array([[1.0, 0.0]])
    e = b
    x = cp.Variable((2, 2), symmetric=True)
    p2 = cp.Variable((2, 2), symmetric=True)
    h1 = [cp.Variable((2, 1)) for _ in range(RULES)]
    h2 = [cp.Variable((1, 1)) for _ in range(RULES)]
    g = [cp.Variable((1, 2)) for _ in range(RULES)]
    z21, z22, z12 = np.zeros((2, 1)), np.zeros((2, 2)), np.zeros((1, 2))
    constraints = [x >> margin * np.eye(2), p2 >> margin * np.eye(2)]
    for i, ai in enumerate(vertices):
        for j in range(RULES):
            bg = -b @ g[j]
            matrix = cp.bmat(
                [
                    [ai @ x + x @ ai.T, z22, -e, bg, x],
                    [z22, ai.T @ p2 - c.T @ h1[i].T + p2 @ ai - h1[i] @ c, -c.T @ h2[i].T - p2 @ e, z22, z22],
                    [-e.T, -e.T @ p2 - h2[i] @ c, np.zeros((1, 1)), z12, z12],
                    [bg.T, z22, z21, -np.eye(2), z22],
                    [x, z22, z21, z22, -np.eye(2)],
                ]
            )
            constraints.append(lmi.symmetric(matrix) << 0)
    problem = cp.Problem(cp.Minimize(0), constraints)
    started = time.perf_counter()
    try:
        problem.solve(solver=SOLVER)
        status = str(problem.status)
    except cp.error.SolverError:
        status = "solver_error"
    return {
        "status": status,
        "solve_time_s": time.perf_counter() - started,
        "reason": (
            "block (3,3) of LMI (37) is 0 while block (1,3) is -E_i with max |E_i| = "
            f"{float(np.max(np.abs(e))):.4g}: a negative semidefinite matrix with a zero diagonal block "
            "must have zero off-diagonal blocks in that row, so (37) has no solution whenever E_i != 0"
        ),
    }


@dataclass
class Design:
    throttle: ThrottleModel
    designed_for: str
    model: TSModel
    discrete: DiscreteTSModel
    settings: DesignSettings
    controller: StateFeedbackDesign
    tracking: StateFeedbackDesign
    observer: ObserverDesign
    """The paper's angle-only PI observer (the ``fftc-paper`` variant)."""
    mechanical: ObserverDesign
    mechanical_rules: tuple[list[np.ndarray], list[np.ndarray]]
    electrical: ObserverDesign
    electrical_model: tuple[np.ndarray, np.ndarray]
    continuous: StateFeedbackDesign
    full_travel: StateFeedbackDesign
    paper_lmi: dict[str, object]
    paper_form_corrected_model: dict[str, object]
    solve_time_s: float


def design_fftc(
    throttle: ThrottleModel, settings: DesignSettings | None = None, designed_for: str = ""
) -> Design:
    """The whole FFTC design for the ECU's model of one throttle (see the module docstring)."""
    settings = settings or DesignSettings()
    started = time.perf_counter()
    model = TSModel.from_parameters(throttle, settings.speed_limit_rad_s)
    discrete = DiscreteTSModel.from_model(model, settings.period_s)
    a, b = list(discrete.A), list(discrete.B)
    u_max = throttle.supply_voltage_v
    period = settings.period_s
    scale = np.array([np.pi / 2, settings.speed_limit_rad_s])
    reference = _region_points(settings.reference_angle_rad, settings.reference_speed_rad_s)
    controller = synthesize_state_feedback(
        "nominal PDC F_i",
        a,
        b,
        u_max,
        reference,
        np.array([settings.reference_angle_rad, settings.reference_speed_rad_s]),
        period,
    )
    tracking = synthesize_state_feedback(
        "FTC tracking G_j",
        a,
        b,
        u_max,
        _region_points(settings.tracking_angle_rad, settings.tracking_speed_rad_s),
        np.array([settings.tracking_angle_rad, settings.tracking_speed_rad_s]),
        period,
        schedule="angle",
    )
    observer = synthesize_observer(
        "paper observer K_i, L_i",
        [augmented(ai, bi) for ai, bi in zip(a, b, strict=True)],
        C_AUGMENTED,
        settings.observer_center,
        settings.observer_radius,
        np.array([np.pi / 2, settings.speed_limit_rad_s, u_max]),
    )
    mechanical_a, mechanical_b = mechanical_rules(model, throttle, period)
    mechanical = synthesize_observer(
        "mechanical observer",
        mechanical_a,
        C_MECHANICAL,
        settings.mechanical_center,
        settings.mechanical_radius,
        np.array([np.pi / 2, settings.speed_limit_rad_s, u_max]),
    )
    electrical_a, electrical_b = electrical_model(throttle, period)
    electrical = synthesize_observer(
        "electrical observer",
        [electrical_a],
        C_ELECTRICAL,
        settings.electrical_center,
        settings.electrical_radius,
        np.array([u_max / throttle.resistance_ohm, u_max]),
    )
    continuous = synthesize_state_feedback(
        "continuous PDC F_i",
        model.vertices(),
        [model.B] * RULES,
        u_max,
        reference,
        scale,
        period,
        continuous=True,
    )
    travel = model.angle_range_rad[1] - model.angle_range_rad[0]
    full_travel = synthesize_state_feedback(
        "full-travel PDC", a, b, u_max, _region_points(travel, settings.speed_limit_rad_s), scale, period
    )
    paper_a, paper_b = paper_vertices(paper_table2_seed())
    return Design(
        throttle=throttle,
        designed_for=designed_for,
        model=model,
        discrete=discrete,
        settings=settings,
        controller=controller,
        tracking=tracking,
        observer=observer,
        mechanical=mechanical,
        mechanical_rules=(mechanical_a, mechanical_b),
        electrical=electrical,
        electrical_model=(electrical_a, electrical_b),
        continuous=continuous,
        full_travel=full_travel,
        paper_lmi=paper_lmi_37(paper_a, paper_b),
        paper_form_corrected_model=paper_lmi_37(model.vertices(), model.B),
        solve_time_s=time.perf_counter() - started,
    )
