"""Throttle body parameter profiles: the one source of plant data for the emulator and the ECU design.

All quantities are referred to the throttle plate (the gear ratio folded in), in SI units, as in the
third-order model of the paper, eq. (8):

    J th'' = -B th' - Fs sgn(th') - Ks (th - th0) - D sgn(th - th0) + Kt i
    L i'   = -Kv th' - R i + u

Profiles:

* ``loh2013`` (default): Bosch DV-E5 identified by Loh et al., Engineering 5 (2013) 587-600.
  The limp-home angle is not part of that set; 6.5 deg is taken from the production range
  (6-7 deg, rusEFI / Bosch data) and stated here as an assumption.
* ``griffiths2002``: UC Berkeley ETC model, Griffiths MS thesis 2002, given normalised by the
  inertia; J = 5e-5 kg m^2 is assumed to de-normalise it. Its spring has no limp-home kink: it pulls
  towards -0.25 rad, i.e. against the closed stop.
* ``seed-table2``: the paper's Table 2, converted with J = 1 (the table only fixes ratios). It is
  NOT physical: break-away needs (lambda + mu) / gain = 86 V, the spring is destabilising
  (a21 = +1/18) and a22 = -1680 1/s is a 0.6 ms mechanical time constant. Kept so that the paper can
  be reproduced as printed; see ``PHYSICS.md``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ThrottleParameters:
    """Physical parameters of one throttle body (plate side) and its emulation settings."""

    name: str
    inertia_kg_m2: float
    viscous_damping_nm_s_per_rad: float
    torque_constant_nm_per_a: float
    back_emf_v_s_per_rad: float
    resistance_ohm: float
    inductance_h: float
    spring_rate_nm_per_rad: float
    limp_home_preload_nm: float
    coulomb_friction_nm: float
    limp_home_angle_rad: float
    static_friction_nm: float | None = None
    """Break-away friction of the stiction model; None means equal to the Coulomb friction."""
    min_angle_rad: float = 0.0
    max_angle_rad: float = math.pi / 2
    supply_voltage_v: float = 12.0
    friction_smoothing_s_per_rad: float = 5.0
    """varpi of the paper's eq. (12) for sgn(th'), in the ``smooth`` model and the T-S design.

    The paper gives no value. 5 s/rad keeps the friction's slope at zero speed, (2 mu / pi) varpi,
    below 0.5 / Ts at 1 ms, so that the discrete T-S rule blend stays accurate; a real throttle's
    friction switches far more sharply, which is why ``stiction`` is the default plant model."""
    spring_smoothing_per_rad: float = 50.0
    """varpi of eq. (12) for sgn(th - th0), in the ``smooth`` model and the T-S design (same reason)."""
    limp_home_transition_rad: float = 1e-3
    """Half width of the stiff preload contact at th0 in the ``stiction`` model (finite stiffness)."""
    backlash_rad: float = 0.0
    """Total gear backlash referred to the plate; 0 disables the two-inertia gear model."""
    motor_inertia_share: float = 0.5
    """Share of the total inertia on the motor side of the backlash (only with backlash)."""
    gear_contact_stiffness_nm_per_rad: float = 200.0
    gear_contact_damping_nm_s_per_rad: float = 0.05
    physical: bool = True
    notes: str = field(default="", compare=False)

    @property
    def breakaway_static_nm(self) -> float:
        return self.coulomb_friction_nm if self.static_friction_nm is None else self.static_friction_nm


PROFILES: dict[str, ThrottleParameters] = {
    "loh2013": ThrottleParameters(
        name="loh2013",
        inertia_kg_m2=0.0021,
        viscous_damping_nm_s_per_rad=0.0088,
        torque_constant_nm_per_a=0.383,
        back_emf_v_s_per_rad=0.383,
        resistance_ohm=1.5,
        inductance_h=1.5e-3,
        spring_rate_nm_per_rad=0.087,
        limp_home_preload_nm=0.396,
        coulomb_friction_nm=0.284,
        limp_home_angle_rad=math.radians(6.5),
        notes="Bosch DV-E5, Loh et al. 2013; limp-home 6.5 deg assumed from production data",
    ),
    "griffiths2002": ThrottleParameters(
        name="griffiths2002",
        inertia_kg_m2=5e-5,
        viscous_damping_nm_s_per_rad=0.1 * 5e-5,
        torque_constant_nm_per_a=140 * 1.7 * 5e-5,
        back_emf_v_s_per_rad=140 * 1.7 * 5e-5,
        resistance_ohm=1.7,
        inductance_h=1.5e-3,
        spring_rate_nm_per_rad=390 * 5e-5,
        limp_home_preload_nm=0.0,
        coulomb_friction_nm=140 * 5e-5,
        limp_home_angle_rad=-0.25,
        notes="Griffiths 2002, normalised by J; J = 5e-5 kg m^2 assumed; spring rests at -0.25 rad",
    ),
    "seed-table2": ThrottleParameters(
        name="seed-table2",
        inertia_kg_m2=1.0,
        viscous_damping_nm_s_per_rad=1680.1,
        torque_constant_nm_per_a=32.982,
        back_emf_v_s_per_rad=0.0245,
        resistance_ohm=1.098,
        inductance_h=1.5e-3,
        spring_rate_nm_per_rad=-1 / 18,
        limp_home_preload_nm=2107.3,
        coulomb_friction_nm=474.38,
        limp_home_angle_rad=0.1,
        physical=False,
        notes="paper Table 2 with J = 1 and L assumed 1.5 mH; NOT physical (86 V break-away, "
        "destabilising spring)",
    ),
}

DEFAULT_PROFILE = "loh2013"


class ProfileError(ValueError):
    """An unknown profile or a bad parameter override; the message names it."""


def get_profile(name: str = DEFAULT_PROFILE) -> ThrottleParameters:
    try:
        return PROFILES[name]
    except KeyError:
        raise ProfileError(
            f"unknown plant profile {name!r}; expected one of {', '.join(sorted(PROFILES))}"
        ) from None


def overridable_parameters() -> tuple[str, ...]:
    """Names of the numeric parameters a scenario may override."""
    return tuple(
        f.name for f in dataclasses.fields(ThrottleParameters) if f.name not in {"name", "physical", "notes"}
    )


def with_overrides(parameters: ThrottleParameters, overrides: dict[str, object]) -> ThrottleParameters:
    """A copy of a profile with some parameters replaced; unknown or non-numeric values are errors."""
    allowed = overridable_parameters()
    changes: dict[str, float] = {}
    for key, value in overrides.items():
        if key not in allowed:
            raise ProfileError(
                f"unknown plant parameter {key!r}; expected one of {', '.join(sorted(allowed))}"
            )
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ProfileError(f"plant parameter {key!r} must be a finite number, got {value!r}")
        changes[key] = float(value)
    result = dataclasses.replace(parameters, **changes)
    _check(result)
    return result


def _check(parameters: ThrottleParameters) -> None:
    positive = (
        "inertia_kg_m2",
        "resistance_ohm",
        "inductance_h",
        "supply_voltage_v",
        "torque_constant_nm_per_a",
        "friction_smoothing_s_per_rad",
        "spring_smoothing_per_rad",
        "limp_home_transition_rad",
        "gear_contact_stiffness_nm_per_rad",
    )
    for name in positive:
        if not getattr(parameters, name) > 0:
            raise ProfileError(f"plant parameter {name!r} must be > 0, got {getattr(parameters, name)}")
    non_negative = (
        "viscous_damping_nm_s_per_rad",
        "back_emf_v_s_per_rad",
        "coulomb_friction_nm",
        "limp_home_preload_nm",
        "backlash_rad",
        "gear_contact_damping_nm_s_per_rad",
    )
    for name in non_negative:
        if getattr(parameters, name) < 0:
            raise ProfileError(f"plant parameter {name!r} must be >= 0, got {getattr(parameters, name)}")
    if (
        parameters.static_friction_nm is not None
        and parameters.static_friction_nm < parameters.coulomb_friction_nm
    ):
        raise ProfileError("plant parameter 'static_friction_nm' must be >= 'coulomb_friction_nm'")
    if not parameters.min_angle_rad < parameters.max_angle_rad:
        raise ProfileError("plant parameter 'min_angle_rad' must be below 'max_angle_rad'")
    if not 0 < parameters.motor_inertia_share < 1:
        raise ProfileError("plant parameter 'motor_inertia_share' must be in (0, 1)")
