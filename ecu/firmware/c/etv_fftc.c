/* The FFTC control task: see etv_fftc.h. Each function names the method of
 * etv_hil.ecu.laws.fftc_fixed it mirrors, or of etv_hil.ecu.laws.fftc_logic for the decisions the
 * float and the integer law share; the equations are documented there and in ecu.laws.fftc. */
#include "etv_fftc.h"

#define ETV_ONE ((int64_t)1 << ETV_MU)
#define ETV_INT32_MIN (-2147483647 - 1)
#define ETV_INT32_MAX 2147483647
#define ETV_INT64_MAX ((int64_t)0x7FFFFFFFFFFFFFFF)

static const etv_fftc_calibration *const cal = &etv_fftc_calibration_table;

/* The slew's radicand lead^2 + 2 a |e| is in Q(2 ETV_W) when a is in Q(ETV_ACC) and e in Q(ETV_Z). */
typedef char etv_radicand_needs_no_shift[(ETV_ACC + ETV_Z == 2 * ETV_W) ? 1 : -1];

/* --- exact wide arithmetic --------------------------------------------------------------------
 * The Python model's integers are unbounded: a product of a 33-bit difference and a 32-bit gain, or
 * a left shift into a finer accumulator, can leave 64 bits before it is rounded and saturated. A
 * sign and a 128-bit magnitude hold every such intermediate exactly, and shift_round rounds the
 * magnitude (halves away from zero) so the sign-magnitude form makes it one unsigned operation. */
typedef struct {
    int negative;
    uint64_t hi, lo;
} wide;

static uint64_t magnitude(int64_t v) { return v < 0 ? (uint64_t)0 - (uint64_t)v : (uint64_t)v; }

static int64_t signed_of(int negative, uint64_t m) {
    /* m <= 2^63 when negative, < 2^63 otherwise (callers saturate first) */
    return negative ? (m == (uint64_t)1 << 63 ? -ETV_INT64_MAX - 1 : -(int64_t)m) : (int64_t)m;
}

static wide wide_of(int64_t v) {
    wide w;
    w.negative = v < 0;
    w.hi = 0;
    w.lo = magnitude(v);
    return w;
}

static wide wide_mul(int64_t a, int64_t b) {
    const uint64_t x = magnitude(a), y = magnitude(b);
    const uint64_t x0 = x & 0xFFFFFFFFu, x1 = x >> 32, y0 = y & 0xFFFFFFFFu, y1 = y >> 32;
    const uint64_t p00 = x0 * y0, p01 = x0 * y1, p10 = x1 * y0, p11 = x1 * y1;
    const uint64_t middle = (p00 >> 32) + (p01 & 0xFFFFFFFFu) + (p10 & 0xFFFFFFFFu);
    wide w;
    w.lo = (middle << 32) | (p00 & 0xFFFFFFFFu);
    w.hi = p11 + (p01 >> 32) + (p10 >> 32) + (middle >> 32);
    w.negative = ((a < 0) != (b < 0)) && (w.hi | w.lo) != 0;
    return w;
}

static int magnitude_less(wide a, wide b) { return a.hi < b.hi || (a.hi == b.hi && a.lo < b.lo); }

static wide wide_add(wide a, wide b) {
    wide w;
    if (a.negative == b.negative) {
        w.lo = a.lo + b.lo;
        w.hi = a.hi + b.hi + (w.lo < a.lo);
        w.negative = a.negative;
        return w;
    }
    if (magnitude_less(a, b)) {
        wide t = a;
        a = b;
        b = t;
    }
    w.lo = a.lo - b.lo;
    w.hi = a.hi - b.hi - (a.lo < b.lo);
    w.negative = a.negative && (w.hi | w.lo) != 0;
    return w;
}

/* fixed_point.shift_round: value / 2^shift rounded to nearest, halves away from zero; a negative
 * shift multiplies. A left shift that would leave 126 bits is clamped there: every caller saturates
 * to 64 or 32 bits next, where any magnitude beyond 2^65 gives the same result. */
static wide wide_shift_round(wide v, int32_t shift) {
    if (shift > 0) {
        if (shift >= 128) {
            v.hi = v.lo = 0;
        } else {
            const int32_t s = shift - 1; /* add 2^(shift-1) */
            uint64_t add_hi = s >= 64 ? (uint64_t)1 << (s - 64) : 0;
            uint64_t add_lo = s < 64 ? (uint64_t)1 << s : 0;
            uint64_t lo = v.lo + add_lo;
            v.hi = v.hi + add_hi + (lo < v.lo);
            v.lo = lo;
            if (shift >= 64) {
                v.lo = v.hi >> (shift - 64);
                v.hi = 0;
            } else {
                v.lo = (v.lo >> shift) | (v.hi << (64 - shift));
                v.hi >>= shift;
            }
        }
    } else if (shift < 0) {
        const int32_t k = -shift;
        const int fits = k < 62 && (v.hi >> (62 - k)) == 0;
        if (!fits) {
            if (v.hi | v.lo) {
                v.hi = (uint64_t)1 << 62;
                v.lo = 0;
            }
        } else {
            v.hi = (v.hi << k) | (v.lo >> (64 - k));
            v.lo <<= k;
        }
    }
    v.negative = v.negative && (v.hi | v.lo) != 0;
    return v;
}

static int64_t wide_saturate64(wide v) {
    if (v.hi != 0 || v.lo > (uint64_t)ETV_INT64_MAX + (uint64_t)v.negative) {
        return v.negative ? -ETV_INT64_MAX - 1 : ETV_INT64_MAX;
    }
    return signed_of(v.negative, v.lo);
}

static int32_t saturate32(int64_t v) {
    return v < ETV_INT32_MIN ? ETV_INT32_MIN : v > ETV_INT32_MAX ? ETV_INT32_MAX : (int32_t)v;
}

static int32_t wide_saturate32(wide v) { return saturate32(wide_saturate64(v)); }

/* fixed_point.shift_round on 64 bits (shift > 0), for sums the caller has bounded. */
static int64_t shift_round64(int64_t v, int32_t shift) {
    const uint64_t m = (magnitude(v) + ((uint64_t)1 << (shift - 1))) >> shift;
    return signed_of(v < 0, m);
}

/* fixed_point.product: a * b in Q(out_frac), exact product, one rounding, saturated to 32 bits. */
static int32_t product(int64_t a, int32_t a_frac, int64_t b, int32_t b_frac, int32_t out_frac) {
    const int32_t shift = a_frac + b_frac - out_frac;
    const uint64_t x = magnitude(a), y = magnitude(b);
    if (x < ((uint64_t)1 << 31) && y <= ((uint64_t)1 << 31) && shift > 0 && shift < 63) {
        /* the common case, exact in 64 bits: |a b| <= 2^62 */
        const uint64_t m = (x * y + ((uint64_t)1 << (shift - 1))) >> shift;
        const int negative = (a < 0) != (b < 0);
        if (m > (uint64_t)ETV_INT32_MAX + (uint64_t)negative) {
            return negative ? ETV_INT32_MIN : ETV_INT32_MAX;
        }
        return (int32_t)signed_of(negative, m);
    }
    return wide_saturate32(wide_shift_round(wide_mul(a, b), shift));
}

static int32_t product_q(int64_t a, int32_t a_frac, etv_q c, int32_t out_frac) {
    return product(a, a_frac, c.raw, c.frac, out_frac);
}

typedef struct {
    int64_t a;
    int32_t a_frac;
    int64_t b;
    int32_t b_frac;
} term;

/* fixed_point.mac: sum a_i b_i accumulated in 64 bits at Q(accumulator_frac), saturating at every
 * addition, rounded once into Q(out_frac). */
static int32_t mac(const term *terms, int n, int32_t out_frac, int32_t accumulator_frac) {
    int64_t total = 0;
    int i;
    for (i = 0; i < n; ++i) {
        const int32_t shift = terms[i].a_frac + terms[i].b_frac - accumulator_frac;
        const uint64_t x = magnitude(terms[i].a), y = magnitude(terms[i].b);
        if (x < ((uint64_t)1 << 31) && y <= ((uint64_t)1 << 31) && shift > 0 && shift < 63) {
            /* the common case: |a b| <= 2^62 is exact in 64 bits, the sum saturates */
            const uint64_t m = (x * y + ((uint64_t)1 << (shift - 1))) >> shift;
            const int64_t p = ((terms[i].a < 0) != (terms[i].b < 0)) ? -(int64_t)m : (int64_t)m;
            if (p > 0 && total > ETV_INT64_MAX - p) {
                total = ETV_INT64_MAX;
            } else if (p < 0 && total < -ETV_INT64_MAX - 1 - p) {
                total = -ETV_INT64_MAX - 1;
            } else {
                total += p;
            }
        } else {
            const wide p = wide_shift_round(wide_mul(terms[i].a, terms[i].b), shift);
            total = wide_saturate64(wide_add(wide_of(total), p));
        }
    }
    if (accumulator_frac > out_frac) {
        return saturate32(shift_round64(total, accumulator_frac - out_frac));
    }
    return wide_saturate32(wide_shift_round(wide_of(total), accumulator_frac - out_frac));
}

#define MAC(out, ...) mac((const term[]){__VA_ARGS__}, (int)(sizeof((const term[]){__VA_ARGS__}) / sizeof(term)), (out), ETV_MAC_FRAC)
#define T(a, af, c) {(a), (af), (c).raw, (c).frac}

/* fixed_point.divide: integer division rounded to nearest, halves away from zero. */
static int64_t divide(int64_t numerator, int64_t denominator) {
    const uint64_t n = magnitude(numerator), d = magnitude(denominator);
    uint64_t q = n / d;
    const uint64_t r = n % d;
    if (r >= d - r) {
        ++q;
    }
    return ((numerator >= 0) == (denominator > 0)) ? (int64_t)q : -(int64_t)q;
}

/* A period counter. Python's integers never overflow; a 32-bit counter would after 2^31 periods
 * (24.8 days at 1 kHz), so it stops there (and only there differs from the Python): the counters
 * are compared with debounce lengths and divide a step of the target, to the same effect there. */
static int32_t count_up(int32_t periods) { return periods < ETV_INT32_MAX ? periods + 1 : periods; }

static int64_t abs64(int64_t v) { return v < 0 ? -v : v; }
static int64_t min64(int64_t a, int64_t b) { return a < b ? a : b; }
static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }
static int64_t clamp64(int64_t v, int64_t low, int64_t high) { return min64(max64(v, low), high); }
static int sign64(int64_t v) { return v > 0 ? 1 : v < 0 ? -1 : 0; }

/* math.isqrt: the floor of the square root, bit by bit. */
static uint64_t isqrt64(uint64_t n) {
    uint64_t root = 0, bit = (uint64_t)1 << 62;
    while (bit > n) {
        bit >>= 2;
    }
    while (bit != 0) {
        if (n >= root + bit) {
            n -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    return root;
}

/* --- calibration curves and rule blending ----------------------------------------------------- */

/* fftc_fixed.Curve.__call__ */
static int64_t curve(const etv_curve *c, int64_t x) {
    int32_t low = 0, high = c->points - 1, k;
    int32_t fraction;
    if (x <= c->axis[0]) {
        return c->values[0];
    }
    if (x >= c->axis[high]) {
        return c->values[high];
    }
    /* bisect_right - 1: the last point at or before x (axis[low] <= x < axis[high]) */
    while (high - low > 1) {
        const int32_t middle = low + (high - low) / 2;
        if (c->axis[middle] <= x) {
            low = middle;
        } else {
            high = middle;
        }
    }
    k = low;
    fraction = product_q(x - c->axis[k], c->in_frac, c->inverse_widths[k], ETV_MU);
    return (int64_t)c->values[k] +
           product((int64_t)c->values[k + 1] - c->values[k], c->out_frac, fraction, ETV_MU, c->out_frac);
}

typedef struct {
    int32_t mu[ETV_FFTC_RULES];
} memberships;

/* fftc_fixed._RuleEntry.blend: sum_i mu_i M_i. The weights are in [0, 1] and sum to one (plus
 * rounding), so the sum stays below 2^62 and 64 bits hold it exactly. */
static etv_q blend(const etv_rule_entry *entry, const memberships *m) {
    etv_q q;
    int64_t total = 0;
    int i;
    for (i = 0; i < ETV_FFTC_RULES; ++i) {
        total += (int64_t)m->mu[i] * entry->raw[i];
    }
    q.raw = saturate32(shift_round64(total, ETV_MU));
    q.frac = entry->frac;
    return q;
}

static void blend_all(const etv_rule_entry *entries, int n, const memberships *m, etv_q *out) {
    int i;
    for (i = 0; i < n; ++i) {
        out[i] = blend(&entries[i], m);
    }
}

/* fftc_fixed.FixedPointFftcController.memberships: mu_1 .. mu_4 (eq. 17-18, 26), in the rule
 * order of ts_model.rule_weights. */
static memberships rule_weights(int64_t z1, int64_t z2) {
    memberships m;
    const int64_t e1 = curve(&cal->upper_weight_angle, abs64(z1));
    const int64_t e2 = curve(&cal->upper_weight_speed, abs64(z2));
    m.mu[0] = product(e1, ETV_MU, e2, ETV_MU, ETV_MU);
    m.mu[1] = product(e1, ETV_MU, ETV_ONE - e2, ETV_MU, ETV_MU);
    m.mu[2] = product(ETV_ONE - e1, ETV_MU, e2, ETV_MU, ETV_MU);
    m.mu[3] = product(ETV_ONE - e1, ETV_MU, ETV_ONE - e2, ETV_MU, ETV_MU);
    return m;
}

/* fftc_fixed.FixedPointFftcController._advance: sum_i mu_i (Ad_i x + Bd_i u) (eq. 25). */
static void advance(const memberships *m, int64_t x0, int64_t x1, int64_t u, int32_t *next) {
    etv_q a[4], b[2];
    blend_all(cal->a, 4, m, a);
    blend_all(cal->b, 2, m, b);
    next[0] = MAC(ETV_Z, T(x0, ETV_Z, a[0]), T(x1, ETV_W, a[1]), T(u, ETV_V, b[0]));
    next[1] = MAC(ETV_W, T(x0, ETV_Z, a[2]), T(x1, ETV_W, a[3]), T(u, ETV_V, b[1]));
}

/* --- target predictor (fftc_logic.TargetPredictor in fftc_fixed's integers) ----------------------- */

static void predict_target(etv_fftc_state *s, int64_t z_setpoint, int fresh, int64_t *out) {
    int64_t ahead, position;
    if (!s->has_setpoint) {
        s->has_setpoint = 1;
        s->setpoint = z_setpoint;
        s->since_frame = 0;
    } else if (fresh) {
        const int64_t rate =
            divide(product_q(z_setpoint - s->setpoint, ETV_Z, cal->per_period_hz, ETV_W), s->since_frame);
        const int64_t last = s->last_rate;
        const int agree = sign64(rate) * sign64(last) > 0 && 2 * abs64(rate - last) <= max64(abs64(rate), abs64(last));
        int64_t speed = 0, acceleration = 0;
        if (!(abs64(rate) > cal->step_speed_rad_s || !agree)) {
            speed = rate;
            acceleration = divide(product_q(rate - last, ETV_W, cal->per_period_hz, ETV_ACC), s->since_frame);
        }
        s->last_rate = (int32_t)(abs64(rate) > cal->step_speed_rad_s ? 0 : rate);
        s->target_speed = (int32_t)speed;
        s->target_acceleration = saturate32(acceleration);
        s->setpoint = z_setpoint;
        s->since_frame = 0;
    }
    ahead = min64(s->since_frame, cal->prediction_periods);
    s->since_frame = count_up(s->since_frame);
    position = saturate32(s->setpoint + ahead * product_q(s->target_speed, ETV_W, cal->period_s, ETV_Z));
    out[0] = position;
    out[1] = ahead >= cal->prediction_periods ? 0 : s->target_speed;
    out[2] = ahead >= cal->prediction_periods ? 0 : s->target_acceleration;
}

/* --- effectiveness fit (fftc_fixed._Fit) ------------------------------------------------------ */

static void fit_reset(etv_fftc_state *s) {
    s->mean_u = s->mean_f = s->mean_uu = s->mean_uf = s->mean_ff = 0;
    s->fit_started = 0;
}

static int32_t towards(int32_t mean, int32_t sample, int32_t frac) {
    return saturate32(mean + (int64_t)product_q((int64_t)sample - mean, frac, cal->fit_weight, frac));
}

static void fit_update(etv_fftc_state *s, int32_t u, int32_t f) {
    const int32_t uu = product(u, ETV_V, u, ETV_V, ETV_M2);
    const int32_t uf = product(u, ETV_V, f, ETV_V, ETV_M2);
    const int32_t ff = product(f, ETV_V, f, ETV_V, ETV_M2);
    if (!s->fit_started) {
        s->mean_u = u;
        s->mean_f = f;
        s->mean_uu = uu;
        s->mean_uf = uf;
        s->mean_ff = ff;
        s->fit_started = 1;
        return;
    }
    s->mean_u = towards(s->mean_u, u, ETV_V);
    s->mean_f = towards(s->mean_f, f, ETV_V);
    s->mean_uu = towards(s->mean_uu, uu, ETV_M2);
    s->mean_uf = towards(s->mean_uf, uf, ETV_M2);
    s->mean_ff = towards(s->mean_ff, ff, ETV_M2);
}

static int64_t fit_variance(const etv_fftc_state *s) {
    return max64((int64_t)s->mean_uu - product(s->mean_u, ETV_V, s->mean_u, ETV_V, ETV_M2), 0);
}

static int64_t fit_covariance(const etv_fftc_state *s) {
    return (int64_t)s->mean_uf - product(s->mean_u, ETV_V, s->mean_f, ETV_V, ETV_M2);
}

/* cov / var in Q30; |cov| < 2^32, so cov 2^30 fits 64 bits */
static int32_t fit_slope(const etv_fftc_state *s) {
    return saturate32(divide(fit_covariance(s) * ETV_ONE, fit_variance(s)));
}

/* corr(f, u)^2 >= share, without dividing: cov^2 >= share var var_f (a 95-bit product) */
static int fit_explains(const etv_fftc_state *s, etv_q share) {
    const int64_t residual = max64((int64_t)s->mean_ff - product(s->mean_f, ETV_V, s->mean_f, ETV_V, ETV_M2), 1);
    const int64_t covariance = fit_covariance(s);
    const wide bound = wide_shift_round(wide_mul(fit_variance(s) * residual, share.raw), share.frac);
    const wide square = wide_mul(covariance, covariance);
    if (bound.negative) {
        return 1;
    }
    return !magnitude_less(square, bound);
}

/* --- the control step ------------------------------------------------------------------------- */

void etv_fftc_reset(etv_fftc_state *s, etv_variant variant, int32_t angle_rad) {
    const int32_t z = (int32_t)((int64_t)angle_rad - cal->theta0_rad);
    etv_fftc_state zero = {0};
    *s = zero;
    s->compensate = variant != ETV_PDC;
    s->paper_observer = variant == ETV_FFTC_PAPER;
    s->reference[0] = s->estimate[0] = z;
    s->effectiveness = (int32_t)ETV_ONE;
    s->fault_kind = ETV_FAULT_NONE;
}

/* fault_detection.HysteresisDetector.update */
static int detector_update(etv_fftc_state *s, int64_t magnitude_v, int64_t allowance_v, int64_t steady_allowance_v) {
    if (!s->detected) {
        s->detector_count = magnitude_v - allowance_v > cal->detect_on_v ? s->detector_count + 1 : 0;
        if (s->detector_count >= cal->detect_on_periods) {
            s->detected = 1;
            s->detector_count = 0;
        }
    } else {
        s->detector_count = magnitude_v - steady_allowance_v < cal->detect_off_v ? s->detector_count + 1 : 0;
        if (s->detector_count >= cal->detect_off_periods) {
            s->detected = 0;
            s->detector_count = 0;
        }
    }
    return s->detected;
}

static int32_t measured_angle(int32_t tps1_counts, int32_t tps2_counts) {
    return MAC(ETV_Z, T((int64_t)tps1_counts - cal->tps_closed_counts[0], 0, cal->tps_rad_per_count_half[0]),
               T((int64_t)tps2_counts - cal->tps_closed_counts[1], 0, cal->tps_rad_per_count_half[1]));
}

/* fftc_fixed._reference_voltage: the reference model's input, linear (eq. 27) near the target,
 * a time-optimal slew beyond the handover ellipsoid. */
static int32_t reference_voltage(const etv_fftc_state *s, const int64_t *target, int32_t low_v, int32_t high_v,
                                 memberships *mu) {
    const int64_t z_t = target[0], v_t = target[1], a_t = target[2];
    const int32_t *xr = s->reference;
    const int64_t feed_forward = saturate32(curve(&cal->holding_voltage, z_t) + curve(&cal->motion_voltage, v_t) +
                                            product_q(a_t, ETV_ACC, cal->inverse_gain, ETV_V));
    const int64_t d1 = (int64_t)xr[0] - z_t, d2 = (int64_t)xr[1] - v_t;
    const etv_q *x = cal->x_inverse;
    int32_t first, second, level;
    int64_t u_r;
    *mu = rule_weights(xr[0], xr[1]);
    /* x^T X^-1 x in Q30: (x0 d1 + 2 x1 d2) d1 + x2 d2 d2 */
    first = MAC(ETV_Z, T(d1, ETV_Z, x[0]), {d2, ETV_W, 2 * (int64_t)x[1].raw, x[1].frac});
    second = product_q(d2, ETV_W, x[2], ETV_W);
    level = mac((const term[]){{first, ETV_Z, d1, ETV_Z}, {second, ETV_W, d2, ETV_W}}, 2, ETV_MU, ETV_MU);
    if (level <= cal->handover_level) {
        etv_q f[2];
        blend_all(cal->f, 2, mu, f);
        u_r = feed_forward - MAC(ETV_V, T(d1, ETV_Z, f[0]), T(d2, ETV_W, f[1]));
    } else {
        const int64_t error = z_t - xr[0];
        const int sign = error > 0 ? 1 : -1;
        const int64_t braking_v = sign > 0 ? -(int64_t)low_v : (int64_t)high_v;
        const int32_t held = saturate32(braking_v + sign * curve(&cal->holding_voltage, z_t));
        int64_t deceleration, lead, root, bend, acceleration;
        uint64_t radicand;
        deceleration = product_q(saturate32((int64_t)product_q(held, ETV_V, cal->input_gain, ETV_ACC) +
                                            cal->friction_rad_s2),
                                 ETV_ACC, cal->braking_share, ETV_ACC);
        deceleration = max64(deceleration, cal->friction_rad_s2);
        lead = product_q(deceleration, ETV_ACC, cal->delay_s, ETV_W);
        /* root = sqrt(lead^2 + 2 a |e|) in Q20, the radicand in Q40: lead < 2^31 and the generator
         * checked that 2 a |e| stays below 2^62 over the calibrated travel, so 64 bits hold it. */
        radicand = (uint64_t)(lead * lead) + (uint64_t)(2 * deceleration * abs64(error));
        root = max64((int64_t)isqrt64(radicand), 1);
        bend = root - lead;
        acceleration = -sign * divide(deceleration * bend, root);
        u_r = saturate32(feed_forward + product_q(acceleration, ETV_ACC, cal->inverse_gain, ETV_V) +
                         product_q(saturate32(v_t + sign * bend - xr[1]), ETV_W, cal->velocity_gain, ETV_V));
    }
    return (int32_t)clamp64(u_r, low_v, high_v);
}

/* fftc_fixed._contact_area: integral_0^z clip(s / w) ds in Q(ETV_Z) */
static int64_t contact_area(int64_t z) {
    if (abs64(z) <= cal->contact_width_rad) {
        return product_q(product(z, ETV_Z, z, ETV_Z, ETV_Z), ETV_Z, cal->contact_curvature, ETV_Z);
    }
    return abs64(z) - cal->contact_half_width_rad;
}

/* fftc_fixed._contact_share: clip(z / w), or its mean over [z, z + travel], in Q(ETV_MU) */
static int64_t contact_share(int64_t z, int64_t travel) {
    if (abs64(travel) < cal->small_travel_rad) {
        return clamp64(divide(z * ETV_ONE, cal->contact_width_rad), -ETV_ONE, ETV_ONE);
    }
    return divide((contact_area(z + travel) - contact_area(z)) * ETV_ONE, travel);
}

/* fftc_logic.stop_pressed */
static int pressed(int64_t y, int64_t predicted) {
    if (y <= (int64_t)cal->travel_low_rad + cal->stop_zone_rad && predicted < cal->travel_low_rad) {
        return -1;
    }
    if (y >= (int64_t)cal->travel_high_rad - cal->stop_zone_rad && predicted > cal->travel_high_rad) {
        return 1;
    }
    return 0;
}

/* fftc_fixed._cascade: the mechanical observer on the mean driving current, then the electrical
 * observer of the current and the additive fault. */
/* fftc_fixed._Threshold.update: the observer's fault channel on the error bound; the filter's
 * state is the current under the bound, the observer's current and fault. */
static int32_t threshold_update(int32_t *current, int32_t *current_estimate, int32_t *fault, int32_t bound) {
    const int32_t ih = *current_estimate, fh = *fault;
    int32_t innovation;
    *current = MAC(ETV_I, T(*current, ETV_I, cal->ea[0]), T(bound, ETV_V, cal->ea[1]));
    innovation = saturate32((int64_t)*current - ih);
    *current_estimate = MAC(ETV_I, T(ih, ETV_I, cal->ea[0]), T(fh, ETV_V, cal->ea[1]), T(innovation, ETV_I, cal->el[0]));
    *fault = MAC(ETV_V, T(ih, ETV_I, cal->ea[2]), T(fh, ETV_V, cal->ea[3]), T(innovation, ETV_I, cal->el[1]));
    return *fault;
}

/* fftc_fixed._Identification.update: normalised LMS of the fault estimate on [1, i, Kv w]. */
static void identification_update(etv_fftc_state *s, int32_t fault, int32_t current, int32_t emf) {
    const int32_t error = saturate32((int64_t)fault - s->offset);
    const int32_t current_squared = product(current, ETV_I, current, ETV_I, ETV_M2);
    const int32_t emf_squared = product(emf, ETV_V, emf, ETV_V, ETV_M2);
    const int64_t norm = max64((int64_t)cal->offset_weight_squared + current_squared + emf_squared, 1);
    const int32_t gain = saturate32(
        divide((int64_t)product_q(error, ETV_V, cal->identification_step, ETV_V) * ((int64_t)1 << ETV_M2), norm));
    /* an identified parameter follows the part at the tracking step */
    const int32_t slow = product_q(gain, ETV_V, cal->tracking_share, ETV_V);
    const int32_t resistance_gain = s->excitation_current >= cal->current_amount ? slow : gain;
    const int32_t constant_gain = s->excitation_speed >= cal->speed_amount ? slow : gain;
    s->resistance_error =
        (int32_t)clamp64((int64_t)s->resistance_error - product(resistance_gain, ETV_V, current, ETV_I, ETV_R),
                         cal->resistance_error_min, cal->resistance_error_max);
    s->constant_error = (int32_t)clamp64((int64_t)s->constant_error - product(constant_gain, ETV_V, emf, ETV_V, ETV_MU),
                                         cal->constant_error_min, cal->constant_error_max);
    s->offset = (int32_t)clamp64((int64_t)s->offset + product_q(resistance_gain, ETV_V, cal->offset_share, ETV_V),
                                 -(int64_t)cal->offset_limit_v, cal->offset_limit_v);
    /* the contraction of each error: step i^2 / norm, step (Kv w)^2 / norm */
    s->excitation_current = (int32_t)min64(
        (int64_t)s->excitation_current +
            product_q(divide((int64_t)current_squared * ((int64_t)1 << ETV_X), norm), ETV_X, cal->identification_step,
                      ETV_X),
        cal->current_amount);
    s->excitation_speed = (int32_t)min64(
        (int64_t)s->excitation_speed +
            product_q(divide((int64_t)emf_squared * ((int64_t)1 << ETV_X), norm), ETV_X, cal->identification_step,
                      ETV_X),
        cal->speed_amount);
}

/* fftc_logic.BacklashCrossing.speed: the motor's speed beyond the plate's while it may cross the
 * gear's backlash (Q(ETV_W)). */
static int32_t backlash_speed(etv_fftc_state *s, int32_t current) {
    int32_t acceleration;
    if (!s->crossing) {
        return 0;
    }
    acceleration = product_q(abs64(current), ETV_I, cal->backlash_acceleration, ETV_ACC);
    s->excess_speed = saturate32((int64_t)s->excess_speed + product_q(acceleration, ETV_ACC, cal->period_s, ETV_W));
    s->excess_travel = saturate32((int64_t)s->excess_travel + product_q(s->excess_speed, ETV_W, cal->period_s, ETV_Z));
    if (s->excess_travel > cal->backlash_travel_rad) {
        s->crossing = 0;
        return 0;
    }
    if (s->excess_travel <= cal->backlash_rad) {
        return s->excess_speed;
    }
    return saturate32(divide((int64_t)s->excess_speed * cal->backlash_rad, s->excess_travel));
}

/* fftc_fixed._speed_error: a bound of the speed estimate's error (Q(ETV_W)). */
static int32_t speed_error(etv_fftc_state *s, int32_t z2, int32_t current) {
    const int64_t error = product_q(abs64((int64_t)z2 - s->slow_speed), ETV_W, cal->inertia_share, ETV_W);
    s->slow_speed =
        saturate32((int64_t)s->slow_speed + product_q((int64_t)z2 - s->slow_speed, ETV_W, cal->speed_weight, ETV_W));
    return saturate32(error + backlash_speed(s, current));
}

/* fftc_fixed._update_threshold: the error bound of the period that has just ended into the
 * threshold; returns its part that no identification removes (Q(ETV_V)). */
static int32_t update_threshold(etv_fftc_state *s, int32_t current) {
    const int32_t limit = cal->reversal_current_a;
    const int sign = current > limit ? 1 : current < -limit ? -1 : 0;
    int32_t unidentified, steady;
    etv_q resistance, constant;
    if (sign && sign != s->current_sign) {
        s->crossing = cal->backlash_rad > 0;
        s->excess_speed = 0;
        s->excess_travel = 0;
        s->current_sign = sign;
    }
    unidentified = MAC(ETV_V, T(abs64((int64_t)current - s->last_current), ETV_I, cal->inductive_ohm),
                       T(s->last_speed_error, ETV_W, cal->constant_max));
    resistance = s->excitation_current >= cal->current_amount ? cal->identified_resistance_ohm
                                                              : cal->resistance_tolerance_ohm;
    constant = s->excitation_speed >= cal->speed_amount ? cal->identified_constant : cal->constant_tolerance;
    steady = MAC(ETV_V, T(abs64(s->last_current), ETV_I, resistance), T(abs64(s->last_speed), ETV_W, constant));
    s->steady_threshold_v = threshold_update(&s->steady_current, &s->steady_current_estimate, &s->steady_fault, steady);
    s->threshold_v = saturate32(
        (int64_t)threshold_update(&s->threshold_current, &s->threshold_current_estimate, &s->threshold_fault,
                                  unidentified) +
        s->steady_threshold_v);
    return unidentified;
}

/* current: the measured current, Q(ETV_I) */
static void cascade(etv_fftc_state *s, const memberships *mu, int64_t y, int32_t current, int64_t applied,
                    int32_t correction) {
    const int32_t z1 = s->estimate[0], z2 = s->estimate[1], d = s->disturbance, i_hat = s->current,
                  f = s->additive;
    const int32_t resistive = product(s->resistance_error, ETV_R, current, ETV_I, ETV_V);
    const int64_t constant = ETV_ONE + (int64_t)s->constant_error;
    int32_t back_emf = product(constant, ETV_MU, product_q(z2, ETV_W, cal->back_emf_v_s_per_rad, ETV_V), ETV_V, ETV_V);
    int32_t driven =
        saturate32((int64_t)product(s->effectiveness, ETV_MU, applied, ETV_V, ETV_V) - back_emf - resistive);
    const int32_t steady = product_q(saturate32((int64_t)driven + f), ETV_V, cal->conductance_s, ETV_I);
    const int32_t mean_current =
        saturate32((int64_t)steady + product_q((int64_t)current - steady, ETV_I, cal->current_average, ETV_I));
    const int32_t contact = product_q(correction, ETV_V, cal->conductance_s, ETV_I);
    const int32_t driving_current =
        saturate32((int64_t)product(constant, ETV_MU, mean_current, ETV_I, ETV_I) - contact);
    const int64_t innovation = y - z1;
    const int64_t current_innovation = (int64_t)current - i_hat;
    const int32_t outs[3] = {ETV_Z, ETV_W, ETV_V};
    int32_t rows[3], next_current, next_fault, speed, loss, unidentified;
    etv_q a[9], b[3], gain[3];
    int row, side;
    blend_all(cal->ma, 9, mu, a);
    blend_all(cal->mb, 3, mu, b);
    blend_all(cal->ml, 3, mu, gain);
    for (row = 0; row < 3; ++row) {
        rows[row] = MAC(outs[row], T(z1, ETV_Z, a[3 * row]), T(z2, ETV_W, a[3 * row + 1]),
                        T(d, ETV_V, a[3 * row + 2]), T(driving_current, ETV_I, b[row]),
                        T(innovation, ETV_Z, gain[row]));
    }
    /* the back-EMF at the speed a share of the way through the period */
    speed = saturate32((int64_t)z2 + product_q((int64_t)rows[1] - z2, ETV_W, cal->speed_share, ETV_W));
    back_emf = product(constant, ETV_MU, product_q(speed, ETV_W, cal->back_emf_v_s_per_rad, ETV_V), ETV_V, ETV_V);
    driven = saturate32((int64_t)product(s->effectiveness, ETV_MU, applied, ETV_V, ETV_V) - back_emf - resistive);
    next_current = MAC(ETV_I, T(i_hat, ETV_I, cal->ea[0]), T(f, ETV_V, cal->ea[1]), T(driven, ETV_V, cal->eb[0]),
                       T(current_innovation, ETV_I, cal->el[0]));
    next_fault = MAC(ETV_V, T(i_hat, ETV_I, cal->ea[2]), T(f, ETV_V, cal->ea[3]), T(driven, ETV_V, cal->eb[1]),
                     T(current_innovation, ETV_I, cal->el[1]));
    side = pressed(y, rows[0]);
    if (side) {
        /* at a stop the plate does not move: the estimate sits on it and the disturbance and
         * fault estimates hold */
        rows[0] = side < 0 ? cal->travel_low_rad : cal->travel_high_rad;
        rows[1] = side < 0 ? (int32_t)max64(rows[1], 0) : (int32_t)min64(rows[1], 0);
        rows[2] = d;
        next_fault = f;
    }
    s->estimate[0] = rows[0];
    s->estimate[1] = rows[1];
    s->disturbance = rows[2];
    s->current = next_current;
    s->additive = next_fault;
    loss = product((int64_t)s->effectiveness - ETV_ONE, ETV_MU, applied, ETV_V, ETV_V);
    s->fault = saturate32((int64_t)next_fault + loss);
    unidentified = update_threshold(s, current);
    if (!(side || s->detected) && unidentified < cal->clean_v) {
        identification_update(s, next_fault, s->last_current,
                              product_q(s->last_speed, ETV_W, cal->back_emf_v_s_per_rad, ETV_V));
    }
    s->last_current = current;
    s->last_speed = speed;
    s->last_speed_error = speed_error(s, z2, current);
    s->residual = saturate32(abs64(s->fault) - s->threshold_v);
}

/* fftc_logic.FrictionCompensation.update: the disturbance compensated in motion; at rest, nothing
 * inside the deadband, a ramped break-away push outside it. */
static void friction_compensation(etv_fftc_state *s, int64_t z_t, int64_t v_t) {
    const int32_t z1 = s->estimate[0], z2 = s->estimate[1];
    const int32_t *xr = s->reference;
    /* the reference model rests at the target: a hold, whatever the plate does */
    const int holding =
        v_t == 0 && abs64(xr[1]) < cal->rest_speed_rad_s && abs64((int64_t)xr[0] - z_t) < cal->hold_deadband_rad;
    const int at_rest = holding && abs64(z2) < cal->rest_speed_rad_s;
    int64_t error, push;
    int sign;
    if (!at_rest) {
        /* low-passed while the motor may be crossing the gear's backlash */
        s->compensation = holding && s->crossing ? saturate32((int64_t)s->compensation +
                                                   product_q((int64_t)s->disturbance - s->compensation, ETV_V,
                                                             cal->crossing_weight, ETV_V))
                                      : s->disturbance;
        s->stuck_periods = 0;
        s->breaking_away = 0;
        return;
    }
    error = z_t - z1;
    s->stuck_periods = abs64(error) > cal->hold_deadband_rad ? count_up(s->stuck_periods) : 0;
    if (s->stuck_periods >= cal->breakaway_debounce_periods) {
        s->breaking_away = 1;
    } else if (2 * abs64(error) < cal->hold_deadband_rad) {
        s->breaking_away = 0;
    }
    if (!s->breaking_away) {
        s->compensation = 0;
        return;
    }
    sign = error > 0 ? 1 : -1;
    push = max64(-sign * (int64_t)s->compensation, cal->coulomb_v);
    push = min64(push + cal->breakaway_ramp_v, cal->push_limit_v);
    s->compensation = (int32_t)(-sign * push);
}

/* fftc_logic.FaultClassifier.update: tell an additive fault from a loss of effectiveness by the fit of the fault
 * estimate on the demand. */
static void classify_fault(etv_fftc_state *s, int detected, int32_t demand) {
    int64_t slope, effectiveness, loss;
    if (!detected) {
        s->fault_kind = ETV_FAULT_NONE;
        s->effectiveness = (int32_t)ETV_ONE;
        return;
    }
    if (s->fault_kind == ETV_FAULT_NONE) {
        fit_reset(s);
        s->fault_kind = ETV_FAULT_UNDETERMINED;
        s->since_detection = 0;
    }
    s->since_detection = count_up(s->since_detection);
    if (s->since_detection <= cal->fit_settle_periods) {
        return;
    }
    fit_update(s, demand, s->fault);
    if (fit_variance(s) < cal->excitation_v2) {
        return;
    }
    slope = fit_slope(s);
    effectiveness = slope < 0 ? divide(ETV_ONE * ETV_ONE, ETV_ONE - slope) : ETV_ONE;
    loss = ETV_ONE - effectiveness;
    if (loss > cal->effectiveness_threshold && fit_explains(s, cal->explained_share)) {
        s->fault_kind = ETV_FAULT_EFFECTIVENESS;
        s->effectiveness = (int32_t)max64(effectiveness, cal->min_effectiveness);
    } else if (s->fault_kind != ETV_FAULT_EFFECTIVENESS &&
               (2 * loss < cal->effectiveness_threshold || !fit_explains(s, cal->unexplained_share))) {
        s->fault_kind = ETV_FAULT_ADDITIVE;
        s->effectiveness = (int32_t)ETV_ONE;
    }
}

/* fftc_fixed._update_residual: the paper variant's current residual, low-passed. */
static void update_residual(etv_fftc_state *s, int32_t current_raw, int64_t applied, int32_t speed) {
    if (s->has_previous) {
        const int32_t residual = saturate32(
            (int64_t)MAC(ETV_V, T(current_raw, 0, cal->current_now), T(s->previous_current, 0, cal->current_before),
                         T(s->previous_speed, ETV_W, cal->back_emf_v_s_per_rad)) -
            s->previous_voltage);
        s->residual = saturate32((int64_t)s->residual +
                                 product_q((int64_t)residual - s->residual, ETV_V, cal->residual_weight, ETV_V));
    }
    s->has_previous = 1;
    s->previous_current = current_raw;
    s->previous_voltage = applied;
    s->previous_speed = speed;
}

/* fftc_fixed._paper_observer: the paper's PI observer on the angle (eq. 30). */
static void paper_observer(etv_fftc_state *s, const memberships *mu, int64_t y, int64_t applied, int32_t current_raw) {
    const int32_t speed_before = s->estimate[1];
    const int64_t innovation = y - s->estimate[0];
    etv_q k[2], gain;
    int32_t next[2];
    int side;
    blend_all(cal->k, 2, mu, k);
    gain = blend(&cal->l[0], mu);
    advance(mu, s->estimate[0], s->estimate[1], saturate32(applied + s->fault), next);
    next[0] = saturate32((int64_t)next[0] + product_q(innovation, ETV_Z, k[0], ETV_Z));
    next[1] = saturate32((int64_t)next[1] + product_q(innovation, ETV_Z, k[1], ETV_W));
    side = pressed(y, next[0]);
    if (side) {
        next[0] = side < 0 ? cal->travel_low_rad : cal->travel_high_rad;
        next[1] = side < 0 ? (int32_t)max64(next[1], 0) : (int32_t)min64(next[1], 0);
    } else {
        s->fault = saturate32((int64_t)s->fault + product_q(innovation, ETV_Z, gain, ETV_V));
    }
    s->estimate[0] = next[0];
    s->estimate[1] = next[1];
    s->additive = s->fault;
    update_residual(s, current_raw, applied, speed_before);
}

/* fftc_fixed.FixedPointFftcController.step_raw and step: one control period. */
void etv_fftc_step(etv_fftc_state *s, const etv_fftc_inputs *in, etv_fftc_outputs *out) {
    const int32_t supply =
        (int32_t)max64(product_q(in->supply_raw, 0, cal->supply_lsb_v, ETV_V), (int64_t)1 << ETV_V);
    const int32_t limit = product_q(supply, ETV_V, cal->duty_limit, ETV_V);
    const int64_t setpoint = (int64_t)product_q(in->target_raw, 0, cal->target_lsb_rad, ETV_Z) - cal->theta0_rad;
    const int64_t y = (int64_t)measured_angle(in->tps1_counts, in->tps2_counts) - cal->theta0_rad;
    const int32_t xr[2] = {s->reference[0], s->reference[1]};
    const int32_t xh[2] = {s->estimate[0], s->estimate[1]};
    const int32_t eta = s->compensate ? s->effectiveness : (int32_t)ETV_ONE;
    /* the additive fault less the identified part's voltage beyond the model's */
    const int32_t current = product_q(in->current_raw, 0, cal->current_lsb_a, ETV_I);
    const int32_t part = saturate32(
        (int64_t)product(s->resistance_error, ETV_R, current, ETV_I, ETV_V) +
        product(s->constant_error, ETV_MU, product_q(xh[1], ETV_W, cal->back_emf_v_s_per_rad, ETV_V), ETV_V, ETV_V));
    const int32_t f_a = s->compensate ? saturate32((int64_t)s->additive - part) : 0;
    const int32_t d_c = s->compensation;
    int64_t target[3], applied;
    int32_t reach, low_v, high_v, u_r, correction = 0, u_n, command, reference[2];
    int detected;
    memberships mu_ref, mu;
    etv_q g[2];

    out->estimated_angle_rad = (int64_t)xh[0] + cal->theta0_rad;
    out->estimated_speed_rad_s = xh[1];

    predict_target(s, setpoint, in->target_fresh, target);
    target[0] = clamp64(target[0], cal->target_min_rad, cal->target_max_rad);

    reach = product(eta, ETV_MU, limit, ETV_V, ETV_V);
    low_v = saturate32((int64_t)f_a - reach + d_c - cal->overdrive_v);
    high_v = saturate32((int64_t)f_a + reach + d_c + cal->overdrive_v);
    u_r = reference_voltage(s, target, low_v, high_v, &mu_ref);

    mu = rule_weights(y, xh[1]);
    blend_all(cal->g, 2, &mu, g);
    if (!s->paper_observer) {
        const int32_t travel = product_q(xh[1], ETV_W, cal->period_s, ETV_Z);
        const int64_t share = contact_share(y, travel) - curve(&cal->smoothed_preload, y);
        correction = product_q(share, ETV_MU, cal->preload_v, ETV_V);
    }
    u_n = saturate32((int64_t)u_r - d_c + correction +
                     MAC(ETV_V, T((int64_t)xr[0] - xh[0], ETV_Z, g[0]), T((int64_t)xr[1] - xh[1], ETV_W, g[1])));
    command = (int32_t)clamp64(saturate32(divide(((int64_t)u_n - f_a) * ETV_ONE, eta)), -(int64_t)limit, limit);
    out->duty_raw = (int32_t)divide((int64_t)command * cal->duty_steps_per_unit, supply);
    applied = in->has_applied_duty ? divide((int64_t)in->applied_duty_raw * supply, cal->duty_steps_per_unit)
                                   : command;

    if (s->paper_observer) {
        paper_observer(s, &mu, y, applied, in->current_raw);
        detected = detector_update(s, abs64(s->residual), 0, 0);
        s->fault_kind = detected ? ETV_FAULT_ADDITIVE : ETV_FAULT_NONE;
    } else {
        cascade(s, &mu, y, current, applied, correction);
        friction_compensation(s, target[0], target[1]);
        detected = detector_update(s, abs64(s->fault), s->threshold_v, s->steady_threshold_v);
        classify_fault(s, detected, u_n);
    }

    advance(&mu_ref, xr[0], xr[1], u_r, reference);
    if (reference[0] <= cal->travel_low_rad || reference[0] >= cal->travel_high_rad) {
        reference[0] = (int32_t)clamp64(reference[0], cal->travel_low_rad, cal->travel_high_rad);
        reference[1] = 0;
    }
    s->reference[0] = reference[0];
    s->reference[1] = reference[1];

    out->fault_v = s->fault;
    out->additive_v = s->additive;
    out->disturbance_v = s->disturbance;
    out->residual_v = s->residual;
    out->effectiveness = s->effectiveness;
    out->fault_detected = s->detected;
    out->fault_kind = s->fault_kind;
    out->threshold_v = s->threshold_v;
    out->resistance_error = s->resistance_error;
    out->constant_error = s->constant_error;
}
