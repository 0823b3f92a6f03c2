"""Takagi-Sugeno model of the throttle (paper section 2.3), built correctly by sector nonlinearity.

The reduced second-order model (paper eq. 10, inductance neglected) with the sign functions
smoothed as in eq. (12), ``sgn(x) ~ (2/pi) arctan(varpi x)``, is eq. (13). In the shifted state
``x = [z1, z2] = [theta - theta0, theta_dot]`` it reads

    z1' = z2
    z2' = a21 z1 - (2 lambda / pi) arctan(w1 z1) + a22e z2 - (2 mu / pi) arctan(w2 z2) + b u

with ``a22e = a22 - a23 a32 / a33`` (viscous plus back-EMF damping) and ``b = -a23 / a33`` (eq. 11),
seed-form coefficients in the sign convention of eq. (8) (``ThrottleModel.seed_form``), from the
ECU's own model of its throttle (``ecu.model.throttle``), never from the plant.
The premise variables are the sector functions

    xi1 = arctan(w1 z1) / z1,    xi2 = arctan(w2 z2) / z2     (both w at 0),

so that ``A(xi) = [[0, 1], [a21 - (2 lambda/pi) xi1, a22e - (2 mu/pi) xi2]]`` (eq. 16/19) is exact.
Each ``xi_k`` lies in ``[min over the region, w_k]`` and is split into two weights (eq. 17-18); the
four rules are the products (eq. 21-22, 26-27). Rule order: ``(xi1, xi2) = (max, max), (max, min),
(min, max), (min, min)``, matching ``mu_1 .. mu_4`` of eq. (21).

The paper's eq. (24) instead puts ``a21 +- lambda`` and ``a32 +- mu`` into the vertex matrices: it
folds constant sign terms into a state matrix, which is not a sector bound of anything (with
Table 2 two of its vertices are unstable). ``paper_vertices`` reproduces eq. (24) literally, for the
record; nothing else uses it.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass

import numpy as np
from etv_hil.ecu.model.throttle import ThrottleModel
from scipy.linalg import expm

RULES = 4
C_OUTPUT = np.array([[1.0, 0.0]])
"""The measured output: the plate angle (from the TPS)."""


def _contact_area(z: float, w: float) -> float:
    """``integral_0^z clip(s / w, -1, 1) ds``."""
    return z * z / (2.0 * w) if abs(z) <= w else abs(z) - w / 2.0


def sector_function(x: float, varpi: float) -> float:
    """``arctan(varpi x) / x`` with its limit ``varpi`` at 0: the premise of eq. (17)-(18)."""
    return varpi if abs(x) < 1e-12 else math.atan(varpi * x) / x


ANGLE_PARTITION_OF_RULE = (0, 0, 1, 1)
"""Which angle zone (upper, lower) each rule of ``rule_weights`` belongs to."""
SPEED_VERTEX_RULES = ((0, 2), (1, 3))
"""The rules at each speed vertex (upper, lower), in angle order: one angle-only T-S model each."""


def rule_weights(e1, e2, one=1.0, multiply=operator.mul):
    """``mu_1 .. mu_4`` of eq. (26) from the two upper partition weights, in this module's rule
    order. ``one`` and ``multiply`` let the fixed-point law use the same rule order in integers."""
    return (
        multiply(e1, e2),
        multiply(e1, one - e2),
        multiply(one - e1, e2),
        multiply(one - e1, one - e2),
    )


@dataclass(frozen=True)
class TSModel:
    """The 4-rule continuous-time T-S model of eq. (25) on an operating region."""

    a21: float
    a22_effective: float
    input_gain: float
    spring_preload: float
    """lambda of eq. (10): D / J."""
    friction: float
    """mu of eq. (10): Fs / J."""
    varpi_angle: float
    varpi_speed: float
    preload_contact_rad: float
    """The ECU's model of the preload's real contact (``ThrottleModel.limp_home_contact_rad``)."""
    theta0_rad: float
    angle_range_rad: tuple[float, float]
    speed_limit_rad_s: float
    xi1_bounds: tuple[float, float]
    xi2_bounds: tuple[float, float]

    @classmethod
    def from_parameters(
        cls,
        parameters: ThrottleModel,
        speed_limit_rad_s: float = 80.0,
        angle_range_rad: tuple[float, float] | None = None,
    ) -> TSModel:
        """The T-S model of the ECU's throttle model on ``angle_range`` (default its travel) x
        ``|speed| < limit``."""
        seed = parameters.seed_form()
        low, high = angle_range_rad or (parameters.min_angle_rad, parameters.max_angle_rad)
        theta0 = parameters.limp_home_angle_rad
        w1 = parameters.spring_smoothing_per_rad
        w2 = parameters.friction_smoothing_s_per_rad
        # arctan(w z)/z is even and decreasing in |z|: its minimum is at the farthest edge.
        farthest = max(abs(low - theta0), abs(high - theta0))
        return cls(
            a21=seed["a21"],
            a22_effective=seed["a22"] - seed["a23"] * seed["a32"] / seed["a33"],
            input_gain=-seed["a23"] / seed["a33"],
            spring_preload=seed["lambda"],
            friction=seed["mu"],
            varpi_angle=w1,
            varpi_speed=w2,
            preload_contact_rad=parameters.limp_home_contact_rad,
            theta0_rad=theta0,
            angle_range_rad=(low, high),
            speed_limit_rad_s=speed_limit_rad_s,
            xi1_bounds=(sector_function(farthest, w1), w1),
            xi2_bounds=(sector_function(speed_limit_rad_s, w2), w2),
        )

    @property
    def B(self) -> np.ndarray:  # noqa: N802 - the paper's name
        return np.array([[0.0], [self.input_gain]])

    def state_matrix(self, xi1: float, xi2: float) -> np.ndarray:
        """``A(xi1, xi2)`` of eq. (19)."""
        k = 2.0 / math.pi
        return np.array(
            [
                [0.0, 1.0],
                [self.a21 - k * self.spring_preload * xi1, self.a22_effective - k * self.friction * xi2],
            ]
        )

    def vertices(self) -> list[np.ndarray]:
        """``A_1 .. A_4`` (eq. 22), at the corners of the premise box."""
        (xi1_min, xi1_max), (xi2_min, xi2_max) = self.xi1_bounds, self.xi2_bounds
        corners = [(xi1_max, xi2_max), (xi1_max, xi2_min), (xi1_min, xi2_max), (xi1_min, xi2_min)]
        return [self.state_matrix(a, b) for a, b in corners]

    def angle_partition(self, z1: float) -> float:
        """The upper weight of the angle's two-zone partition, eq. (17): ``(xi1 - min)/(max - min)``,
        clipped to [0, 1] outside the region so that the weights stay a convex combination."""
        low, high = self.xi1_bounds
        return min(max((sector_function(z1, self.varpi_angle) - low) / (high - low), 0.0), 1.0)

    def speed_partition(self, z2: float) -> float:
        """The upper weight of the speed's two-zone partition, eq. (18), clipped likewise."""
        low, high = self.xi2_bounds
        return min(max((sector_function(z2, self.varpi_speed) - low) / (high - low), 0.0), 1.0)

    def partitions(self, z1: float, z2: float) -> tuple[float, float]:
        return self.angle_partition(z1), self.speed_partition(z2)

    def motion_voltage_v(self, speed_rad_s: float, acceleration_rad_s2: float) -> float:
        """What the smoothed model (13) needs beyond ``u_ss`` to move at ``speed`` with
        ``acceleration``: ``(a - a22e v + (2 mu / pi) arctan(w2 v)) / b`` (its damping, back-EMF and
        friction at that speed, and the inertia)."""
        k = 2.0 / math.pi
        friction = k * self.friction * math.atan(self.varpi_speed * speed_rad_s)
        return (acceleration_rad_s2 - self.a22_effective * speed_rad_s + friction) / self.input_gain

    def holding_voltage_v(self, z1: float) -> float:
        """``u_ss``: the voltage that holds the smoothed model (13) at rest at ``z1 = theta - theta0``."""
        k = 2.0 / math.pi
        return (-self.a21 * z1 + k * self.spring_preload * math.atan(self.varpi_angle * z1)) / self.input_gain

    def preload_contact_share(self, z1: float, travel_rad: float = 0.0) -> float:
        """The ECU's model of the real preload's sign term: ``clip(z1 / w, -1, 1)``, or its mean over
        the plate's path ``[z1, z1 + travel]`` in a period. The mean is what acts over the period:
        at 2 ms a closing slew crosses the 6 mrad contact in well under a period, and the value at
        the sample alone would read as a period-long torque step."""
        w = self.preload_contact_rad
        if abs(travel_rad) < 1e-3 * w:
            return min(max(z1 / w, -1.0), 1.0)
        return (_contact_area(z1 + travel_rad, w) - _contact_area(z1, w)) / travel_rad

    def preload_correction_v(self, z1: float, travel_rad: float = 0.0) -> float:
        """The voltage the preload's real contact needs beyond the smoothed model's, at ``z1``:
        ``lambda (clip(z1 / w) - (2 / pi) arctan(varpi z1)) / b``, the clip averaged over the
        period's ``travel`` (``preload_contact_share``). The T-S arctan reaches 38 % of
        the preload 13 mrad from th0, where the contact already pushes with all of it. The law
        adds it at the measured angle, and the mechanical observer takes it as a known input, so
        that its disturbance estimate is left with what the ECU does not know."""
        smoothed = 2.0 / math.pi * math.atan(self.varpi_angle * z1)
        return self.preload_voltage_v * (self.preload_contact_share(z1, travel_rad) - smoothed)

    @property
    def preload_voltage_v(self) -> float:
        """The voltage that balances the whole preload ``D``: ``lambda / b``."""
        return self.spring_preload / self.input_gain

    def memberships(self, z1: float, z2: float) -> tuple[float, float, float, float]:
        """``mu_1 .. mu_4`` of eq. (26): products of the partitions of eq. (17)-(18)."""
        return rule_weights(*self.partitions(z1, z2))

    def blended(self, state: np.ndarray) -> np.ndarray:
        """``sum_i mu_i A_i``."""
        mu = self.memberships(float(state[0]), float(state[1]))
        return sum(m * a for m, a in zip(mu, self.vertices(), strict=True))

    def smoothed_derivative(self, state: np.ndarray, voltage_v: float) -> np.ndarray:
        """The smoothed nonlinear model, eq. (13), in the shifted state."""
        z1, z2 = float(state[0]), float(state[1])
        k = 2.0 / math.pi
        acceleration = (
            self.a21 * z1
            - k * self.spring_preload * math.atan(self.varpi_angle * z1)
            + self.a22_effective * z2
            - k * self.friction * math.atan(self.varpi_speed * z2)
            + self.input_gain * voltage_v
        )
        return np.array([z2, acceleration])

    def ts_derivative(self, state: np.ndarray, voltage_v: float) -> np.ndarray:
        """The T-S model, eq. (25): ``sum_i mu_i (A_i x + B u)``."""
        return self.blended(state) @ np.asarray(state, dtype=float) + self.B[:, 0] * voltage_v


def discretize(a: np.ndarray, b: np.ndarray, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of one rule: ``expm([[A, B], [0, 0]] Ts)``."""
    n, m = a.shape[0], b.shape[1]
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    exponential = expm(block * period_s)
    return exponential[:n, :n], exponential[:n, n:]


def discrete_rules(model: TSModel, period_s: float) -> list[np.ndarray]:
    """``[Ad_i Bd_i]`` of each rule of ``model``: its vertex discretised (ZOH) at ``period_s``."""
    return [np.hstack(discretize(a, model.B, period_s)) for a in model.vertices()]


@dataclass(frozen=True)
class DiscreteTSModel:
    """Rule models discretised (ZOH) at the ECU period: ``x+ = sum_i mu_i (Ad_i x + Bd_i u)``.

    The blend of discrete rules approximates the discretised blend, because the weights are frozen
    over a sample. ``blend_error_bound`` is the largest ``||sum mu_i [Ad_i Bd_i] - ZOH(sum mu_i
    [A_i B])||_2`` found over the vertices and random points of the membership simplex; it is
    O(Ts^2 ||A_i - A_j||^2).
    """

    continuous: TSModel
    period_s: float
    A: tuple[np.ndarray, ...]
    B: tuple[np.ndarray, ...]
    blend_error_bound: float

    @classmethod
    def from_model(
        cls, model: TSModel, period_s: float, samples: int = 400, seed: int = 0
    ) -> DiscreteTSModel:
        vertices = model.vertices()
        rules = discrete_rules(model, period_s)
        rng = np.random.default_rng(seed)
        weights = np.vstack([np.eye(RULES), rng.dirichlet(np.ones(RULES), size=samples)])
        worst = 0.0
        for mu in weights:
            blended_rules = sum(m * r for m, r in zip(mu, rules, strict=True))
            blended_a = sum(m * a for m, a in zip(mu, vertices, strict=True))
            exact = np.hstack(discretize(blended_a, model.B, period_s))
            worst = max(worst, float(np.linalg.norm(blended_rules - exact, 2)))
        return cls(model, period_s, tuple(r[:, :2] for r in rules), tuple(r[:, 2:] for r in rules), worst)


def paper_vertices(seed: dict[str, float]) -> tuple[list[np.ndarray], np.ndarray]:
    """The vertex matrices exactly as printed in eq. (24), for seed-form coefficients."""
    a21, a22, a23, a32, a33 = seed["a21"], seed["a22"], seed["a23"], seed["a32"], seed["a33"]
    lam, mu = seed["lambda"], seed["mu"]
    vertices = [
        np.array([[0.0, 1.0], [a21 + lam, a22 - a23 * (a32 + mu) / a33]]),
        np.array([[0.0, 1.0], [a21 - lam, a22 - a23 * (a32 + mu) / a33]]),
        np.array([[0.0, 1.0], [a21 + lam, a22 - a23 * (a32 - mu) / a33]]),
        np.array([[0.0, 1.0], [a21 - lam, a22 - a23 * (a32 - mu) / a33]]),
    ]
    return vertices, np.array([[0.0], [-a23 / a33]])


def paper_table2_seed() -> dict[str, float]:
    """Table 2 of the paper, as printed (its own sign convention: a21 = +1/18, a23 < 0)."""
    return {
        "a21": 1 / 18,
        "a22": -1.6801e3,
        "a23": -32.9820,
        "a32": -0.0245,
        "a33": -1.0980,
        "mu": 4.7438e2,
        "lambda": 2.1073e3,
    }


# --- the observers' models ------------------------------------------------------------------------
#
# The current-based observer is a cascade of two observers (ecu/DESIGN.md, "The fault observer"):
# the mechanics driven by the *measured* motor current, with an unknown disturbance torque d
# (friction, spring and preload errors, in the volts that would cancel it), and the armature driven
# by the applied voltage, with the unknown actuator fault f at its terminals. The fault then enters
# only the electrical part and the friction only the mechanical part: f is estimated from the
# current, never from the angle, so friction cannot pass for a fault.


def mechanical_rules(
    model: TSModel, throttle: ThrottleModel, period_s: float
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per rule, ``x+ = A_i x + B_i i`` for ``x = [z1, z2, d]``: eq. (8)'s mechanics with the current
    ``i`` as input (torque ``Kt i``), the sector premises of the reduced model (eq. 16-22, with the
    mechanical damping ``B/J`` only: the back-EMF acts through the measured current), the
    disturbance ``d`` entering as ``Kt/(R J) d`` (a voltage's worth of torque) and held constant
    (ZOH of ``[A, [B, E]]`` over the period)."""
    k = 2.0 / math.pi
    inertia = throttle.inertia_kg_m2
    damping = -throttle.viscous_damping_nm_s_per_rad / inertia
    current_gain = throttle.torque_constant_nm_per_a / inertia
    (xi1_min, xi1_max), (xi2_min, xi2_max) = model.xi1_bounds, model.xi2_bounds
    corners = [(xi1_max, xi2_max), (xi1_max, xi2_min), (xi1_min, xi2_max), (xi1_min, xi2_min)]
    a_rules, b_rules = [], []
    for xi1, xi2 in corners:
        a = np.array(
            [[0.0, 1.0], [model.a21 - k * model.spring_preload * xi1, damping - k * model.friction * xi2]]
        )
        inputs = np.array([[0.0, 0.0], [current_gain, model.input_gain]])
        ad, bd = discretize(a, inputs, period_s)
        a_rules.append(np.block([[ad, bd[:, 1:2]], [np.zeros((1, 2)), np.ones((1, 1))]]))
        b_rules.append(np.vstack([bd[:, 0:1], np.zeros((1, 1))]))
    return a_rules, b_rules


def linear_model(throttle: ThrottleModel, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``x+ = A x + B v`` for ``x = [theta - theta_rest, theta_dot, i]``: the linear part of eq.
    (1)-(2) of ``ecu.model.throttle`` (inertia, damping, spring, armature with its back-EMF) held
    over a period (ZOH), without the friction, the preload and the stops, which shift or bound a
    loop but do not stabilise it: the model a linear law is designed and checked on."""
    t = throttle
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [
                -t.spring_rate_nm_per_rad / t.inertia_kg_m2,
                -t.viscous_damping_nm_s_per_rad / t.inertia_kg_m2,
                t.torque_constant_nm_per_a / t.inertia_kg_m2,
            ],
            [0.0, -t.back_emf_v_s_per_rad / t.inductance_h, -t.resistance_ohm / t.inductance_h],
        ]
    )
    return discretize(a, np.array([[0.0], [0.0], [1.0 / t.inductance_h]]), period_s)


def electrical_model(throttle: ThrottleModel, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``x+ = A x + B v`` for ``x = [i, f]``: eq. (8)'s armature ``L i' = -R i + v + f`` exact over a
    period of constant ``v = u - Kv w`` (the applied voltage less the back-EMF), ``f`` held constant."""
    decay = math.exp(-throttle.resistance_ohm * period_s / throttle.inductance_h)
    gain = (1.0 - decay) / throttle.resistance_ohm
    return np.array([[decay, gain], [0.0, 1.0]]), np.array([[gain], [0.0]])


def back_emf_speed_share(throttle: ThrottleModel, period_s: float) -> float:
    """Where in the period the speed of the back-EMF ``Kv w`` is taken for ``electrical_model``.

    Over a period in which the speed moves linearly from ``w0`` to ``w1``, the armature's exact
    solution equals the constant-input (ZOH) one at ``w0 + s (w1 - w0)`` with, for ``a = R Ts / L``,
    ``s = 1 - (1 - a e^-a / (1 - e^-a)) / a``: the convolution's weight on the late part of the
    period (s = 0.58 at 1 ms, 0.66 at 2 ms for loh2013). Taking the speed at the period's start
    instead reads ``Kv s dw`` as a fault: 0.46 V at the start of a slew at 2 ms."""
    ratio = throttle.resistance_ohm * period_s / throttle.inductance_h
    decay = math.exp(-ratio)
    return 1.0 - (1.0 - ratio * decay / (1.0 - decay)) / ratio


C_MECHANICAL = np.array([[1.0, 0.0, 0.0]])
"""The mechanical observer measures the angle."""
C_ELECTRICAL = np.array([[1.0, 0.0]])
"""The electrical observer measures the current."""
