/* The plant emulator's control period in C: H-bridge, mechanics, sensors and their faults, for the
 * compiled in-process loop (etv_hil.tools.runs.compiled). It mirrors, function by function and
 * operation by operation, plant_emulator/actuator.py, physics.py, sensors.py and the effects of
 * faults.py, and Python's random.Random (MT19937, random(), gauss()), so that a run gives the same
 * doubles as the Python plant: the Python plant is the reference, a test compares them.
 *
 * Bit-identical doubles need the same operations in the same order (no contraction into FMA: built
 * with -ffp-contract=off, never -ffast-math) and the same libm functions as Python's math module
 * (exp, atan, sqrt, log, cos, sin; built with -fno-builtin so that none is inlined or fused, e.g.
 * sin and cos into sincos). */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "etv_plant_fields.h" /* generated: the indices of the parameter, fault and sample vectors */

#define MT_N 624
#define MT_M 397

typedef struct {
    double p[ETV_PLANT_PARAMETERS];
    double angle_rad, speed_rad_s, current_a, motor_angle_rad, motor_speed_rad_s;
    uint32_t mt[MT_N];
    int32_t mt_index;
    int32_t has_gauss_next;
    double gauss_next;
} etv_plant;

size_t etv_plant_size(void);
size_t etv_plant_parameters(void);
void etv_plant_init(etv_plant *s, const double *parameters, const double *state, const uint32_t *mt,
                    int32_t mt_index, int32_t has_gauss_next, double gauss_next);
void etv_plant_random_state(const etv_plant *s, uint32_t *mt, int32_t *index, int32_t *has_gauss_next,
                            double *gauss_next);
void etv_plant_sample(etv_plant *s, const double *faults, double *out);
void etv_plant_advance(etv_plant *s, const double *faults, double duty_pct, int32_t enabled);

size_t etv_plant_size(void) { return sizeof(etv_plant); }

size_t etv_plant_parameters(void) { return ETV_PLANT_PARAMETERS; }

/* Python's min(a, b) and max(a, b): the first argument unless the second is strictly beyond it
 * (which decides -0.0 against 0.0 the same way). */
static double py_min(double a, double b) { return b < a ? b : a; }
static double py_max(double a, double b) { return b > a ? b : a; }

/* --- random.Random ------------------------------------------------------------------------------ */

static uint32_t genrand_uint32(etv_plant *s) {
    static const uint32_t mag01[2] = {0x0U, 0x9908b0dfU};
    uint32_t y;
    if (s->mt_index >= MT_N) {
        int kk;
        for (kk = 0; kk < MT_N - MT_M; kk++) {
            y = (s->mt[kk] & 0x80000000U) | (s->mt[kk + 1] & 0x7fffffffU);
            s->mt[kk] = s->mt[kk + MT_M] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        for (; kk < MT_N - 1; kk++) {
            y = (s->mt[kk] & 0x80000000U) | (s->mt[kk + 1] & 0x7fffffffU);
            s->mt[kk] = s->mt[kk + (MT_M - MT_N)] ^ (y >> 1) ^ mag01[y & 0x1U];
        }
        y = (s->mt[MT_N - 1] & 0x80000000U) | (s->mt[0] & 0x7fffffffU);
        s->mt[MT_N - 1] = s->mt[MT_M - 1] ^ (y >> 1) ^ mag01[y & 0x1U];
        s->mt_index = 0;
    }
    y = s->mt[s->mt_index++];
    y ^= (y >> 11);
    y ^= (y << 7) & 0x9d2c5680U;
    y ^= (y << 15) & 0xefc60000U;
    y ^= (y >> 18);
    return y;
}

static double random_random(etv_plant *s) {
    uint32_t a = genrand_uint32(s) >> 5, b = genrand_uint32(s) >> 6;
    return ((double)a * 67108864.0 + (double)b) * (1.0 / 9007199254740992.0);
}

static double gauss(etv_plant *s, double mu, double sigma) {
    double z;
    if (s->has_gauss_next) {
        z = s->gauss_next;
        s->has_gauss_next = 0;
    } else {
        double x2pi = random_random(s) * (2.0 * 3.141592653589793);
        double g2rad = sqrt(-2.0 * log(1.0 - random_random(s)));
        z = cos(x2pi) * g2rad;
        s->gauss_next = sin(x2pi) * g2rad;
        s->has_gauss_next = 1;
    }
    return mu + z * sigma;
}

void etv_plant_init(etv_plant *s, const double *parameters, const double *state, const uint32_t *mt,
                    int32_t mt_index, int32_t has_gauss_next, double gauss_next) {
    int i;
    for (i = 0; i < ETV_PLANT_PARAMETERS; i++) {
        s->p[i] = parameters[i];
    }
    s->angle_rad = state[0];
    s->speed_rad_s = state[1];
    s->current_a = state[2];
    s->motor_angle_rad = state[3];
    s->motor_speed_rad_s = state[4];
    for (i = 0; i < MT_N; i++) {
        s->mt[i] = mt[i];
    }
    s->mt_index = mt_index;
    s->has_gauss_next = has_gauss_next;
    s->gauss_next = gauss_next;
}

void etv_plant_random_state(const etv_plant *s, uint32_t *mt, int32_t *index, int32_t *has_gauss_next,
                            double *gauss_next) {
    int i;
    for (i = 0; i < MT_N; i++) {
        mt[i] = s->mt[i];
    }
    *index = s->mt_index;
    *has_gauss_next = s->has_gauss_next;
    *gauss_next = s->gauss_next;
}

/* --- sensors.py ------------------------------------------------------------------------------- */

/* ThrottleSensors._tps_counts: the input with the faults' offset, 0 counts when the line is open. */
static double tps_counts(etv_plant *s, int sensor, const double *f) {
    const double *p = s->p;
    double closed = p[ETV_P_TPS1_COUNTS_AT_CLOSED + sensor * ETV_P_TPS_STRIDE];
    double per_rad = p[ETV_P_TPS1_COUNTS_PER_RAD + sensor * ETV_P_TPS_STRIDE];
    double max_counts = p[ETV_P_TPS1_MAX_COUNTS + sensor * ETV_P_TPS_STRIDE];
    double counts = closed + per_rad * s->angle_rad;
    double rounded;
    if (f[ETV_F_TPS1_OFFSET_ON + sensor * ETV_F_TPS_STRIDE] != 0.0) {
        counts = counts + f[ETV_F_TPS1_OFFSET_COUNTS + sensor * ETV_F_TPS_STRIDE];
    }
    if (f[ETV_F_TPS1_OPEN + sensor * ETV_F_TPS_STRIDE] != 0.0) {
        return 0.0;
    }
    if (p[ETV_P_TPS_NOISE_COUNTS] != 0.0) {
        counts += gauss(s, 0.0, p[ETV_P_TPS_NOISE_COUNTS]);
    }
    rounded = nearbyint(counts); /* round(): half to even */
    return py_min(py_max(rounded, 0.0), max_counts);
}

/* ThrottleEmulator.sample's readings and truth: angle, speed, current, then what the sensors read. */
void etv_plant_sample(etv_plant *s, const double *faults, double *out) {
    double current = s->current_a;
    if (s->p[ETV_P_CURRENT_NOISE_A] != 0.0) {
        current += gauss(s, 0.0, s->p[ETV_P_CURRENT_NOISE_A]);
    }
    out[ETV_S_ANGLE_RAD] = s->angle_rad;
    out[ETV_S_SPEED_RAD_S] = s->speed_rad_s;
    out[ETV_S_CURRENT_A] = s->current_a;
    out[ETV_S_MOTOR_CURRENT_A] = current;
    out[ETV_S_TPS1_COUNTS] = tps_counts(s, 0, faults);
    out[ETV_S_TPS2_COUNTS] = tps_counts(s, 1, faults);
}

/* --- physics.py ------------------------------------------------------------------------------- */

static double spring_torque_nm(const etv_plant *s, double angle_rad) {
    const double *p = s->p;
    double offset = angle_rad - p[ETV_P_LIMP_HOME_ANGLE_RAD];
    double preload;
    if (p[ETV_P_SMOOTH] != 0.0) {
        preload = (2.0 / 3.141592653589793) * atan(p[ETV_P_SPRING_SMOOTHING_PER_RAD] * offset);
    } else {
        preload = py_min(py_max(offset / p[ETV_P_LIMP_HOME_TRANSITION_RAD], -1.0), 1.0);
    }
    return -p[ETV_P_SPRING_RATE_NM_PER_RAD] * offset - p[ETV_P_LIMP_HOME_PRELOAD_NM] * preload;
}

static double smooth_friction_torque_nm(const etv_plant *s, double speed_rad_s) {
    const double *p = s->p;
    return -p[ETV_P_COULOMB_FRICTION_NM] * (2.0 / 3.141592653589793) *
           atan(p[ETV_P_FRICTION_SMOOTHING_S_PER_RAD] * speed_rad_s);
}

/* terminal_voltage_v: 0 means an open bridge (``None``), else the voltage in *voltage. */
static int terminal_voltage_v(const etv_plant *s, const double *f, double duty_pct, int32_t enabled,
                              double *voltage) {
    const double *p = s->p;
    double duty, v;
    if (!enabled) {
        return 0;
    }
    duty = py_min(py_max(duty_pct, -p[ETV_P_DUTY_LIMIT_PCT]), p[ETV_P_DUTY_LIMIT_PCT]);
    duty = nearbyint(duty / p[ETV_P_DUTY_RESOLUTION_PCT]) * p[ETV_P_DUTY_RESOLUTION_PCT];
    /* ActiveFaults.terminal_voltage_v: the duty's faults, then the voltage's */
    if (f[ETV_F_EFFECTIVENESS_ON] != 0.0) {
        duty = (1.0 - f[ETV_F_EFFECTIVENESS_VALUE]) * duty;
    }
    v = duty / 100.0 * p[ETV_P_BRIDGE_SUPPLY_V];
    if (f[ETV_F_VOLTAGE_ON] != 0.0) {
        v = v + f[ETV_F_VOLTAGE_VALUE];
    }
    *voltage = v;
    return 1;
}

static void update_current(etv_plant *s, int bridge_on, double voltage_v, double decay) {
    const double *p = s->p;
    double back_emf = p[ETV_P_BACK_EMF_V_S_PER_RAD] * s->motor_speed_rad_s;
    double steady, clamp, updated;
    if (bridge_on) {
        steady = (voltage_v - back_emf) / p[ETV_P_RESISTANCE_OHM];
        s->current_a = steady + (s->current_a - steady) * decay;
        return;
    }
    if (s->current_a == 0.0) {
        return;
    }
    clamp = -copysign(p[ETV_P_SUPPLY_VOLTAGE_V], s->current_a);
    steady = (clamp - back_emf) / p[ETV_P_RESISTANCE_OHM];
    updated = steady + (s->current_a - steady) * decay;
    s->current_a = updated * s->current_a <= 0.0 ? 0.0 : updated;
}

/* _plate_acceleration: returns 1 when the plate stays stuck (stiction). */
static int plate_acceleration(const etv_plant *s, double applied_nm, double speed, double inertia,
                              double *acceleration) {
    const double *p = s->p;
    double friction;
    if (p[ETV_P_SMOOTH] != 0.0) {
        friction = smooth_friction_torque_nm(s, speed);
        *acceleration = (applied_nm - p[ETV_P_VISCOUS_DAMPING_NM_S_PER_RAD] * speed + friction) / inertia;
        return 0;
    }
    if (speed == 0.0) {
        if (fabs(applied_nm) <= p[ETV_P_BREAKAWAY_STATIC_NM]) {
            *acceleration = 0.0;
            return 1;
        }
        *acceleration = (applied_nm - copysign(p[ETV_P_COULOMB_FRICTION_NM], applied_nm)) / inertia;
        return 0;
    }
    friction = copysign(p[ETV_P_COULOMB_FRICTION_NM], speed);
    *acceleration = (applied_nm - p[ETV_P_VISCOUS_DAMPING_NM_S_PER_RAD] * speed - friction) / inertia;
    return 0;
}

static void integrate_plate(etv_plant *s, int held, double applied_nm, double h, double inertia) {
    const double *p = s->p;
    double speed, acceleration, new_speed, new_angle;
    if (held) {
        s->speed_rad_s = 0.0;
        return;
    }
    speed = s->speed_rad_s;
    if (plate_acceleration(s, applied_nm, speed, inertia, &acceleration)) {
        return;
    }
    new_speed = speed + h * acceleration;
    if (p[ETV_P_SMOOTH] == 0.0 && speed != 0.0 && new_speed * speed < 0.0) {
        new_speed = 0.0;
    }
    new_angle = s->angle_rad + h * new_speed;
    if (new_angle <= p[ETV_P_MIN_ANGLE_RAD]) {
        new_angle = p[ETV_P_MIN_ANGLE_RAD];
        new_speed = py_max(new_speed, 0.0);
    } else if (new_angle >= p[ETV_P_MAX_ANGLE_RAD]) {
        new_angle = p[ETV_P_MAX_ANGLE_RAD];
        new_speed = py_min(new_speed, 0.0);
    }
    s->angle_rad = new_angle;
    s->speed_rad_s = new_speed;
}

static void step_single_inertia(etv_plant *s, int held, double h) {
    double applied = s->p[ETV_P_TORQUE_CONSTANT_NM_PER_A] * s->current_a + spring_torque_nm(s, s->angle_rad);
    integrate_plate(s, held, applied, h, s->p[ETV_P_PLATE_INERTIA]);
    s->motor_angle_rad = s->angle_rad;
    s->motor_speed_rad_s = s->speed_rad_s;
}

static double gear_contact_torque_nm(const etv_plant *s) {
    const double *p = s->p;
    double half_gap = p[ETV_P_BACKLASH_RAD] / 2;
    double twist = s->motor_angle_rad - s->angle_rad;
    double penetration, torque;
    if (fabs(twist) <= half_gap) {
        return 0.0;
    }
    penetration = twist - copysign(half_gap, twist);
    torque = p[ETV_P_GEAR_CONTACT_STIFFNESS_NM_PER_RAD] * penetration +
             p[ETV_P_GEAR_CONTACT_DAMPING_NM_S_PER_RAD] * (s->motor_speed_rad_s - s->speed_rad_s);
    return torque * penetration > 0 ? torque : 0.0;
}

static void step_two_inertia(etv_plant *s, int held, double h) {
    const double *p = s->p;
    double contact = gear_contact_torque_nm(s);
    double motor_acceleration = (p[ETV_P_TORQUE_CONSTANT_NM_PER_A] * s->current_a - contact) / p[ETV_P_MOTOR_INERTIA];
    s->motor_speed_rad_s += h * motor_acceleration;
    s->motor_angle_rad += h * s->motor_speed_rad_s;
    integrate_plate(s, held, contact + spring_torque_nm(s, s->angle_rad), h, p[ETV_P_PLATE_INERTIA]);
}

/* ThrottleEmulator.advance: one control period of sub-steps under the faults active in it. */
void etv_plant_advance(etv_plant *s, const double *faults, double duty_pct, int32_t enabled) {
    const double *p = s->p;
    int32_t substeps = (int32_t)p[ETV_P_SUBSTEPS], i;
    double voltage = 0.0;
    int bridge_on = terminal_voltage_v(s, faults, duty_pct, enabled, &voltage);
    int held = faults[ETV_F_PLATE_HELD] != 0.0;
    double h = p[ETV_P_PERIOD_S] / substeps;
    double decay = exp(-h * p[ETV_P_RESISTANCE_OHM] / p[ETV_P_INDUCTANCE_H]);
    for (i = 0; i < substeps; i++) {
        update_current(s, bridge_on, voltage, decay);
        if (p[ETV_P_BACKLASH] != 0.0) {
            step_two_inertia(s, held, h);
        } else {
            step_single_inertia(s, held, h);
        }
    }
}
