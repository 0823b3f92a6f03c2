/* The FFTC throttle control task in integer arithmetic: the C twin of etv_hil.ecu.laws.fftc_fixed.
 *
 * Every signal is an integer in a fixed Q format (etv_fftc_config.h), every constant carries its own
 * format (etv_q), products are exact and rounded to nearest once (halves away from zero), every
 * store saturates. No heap, no floating point, no library beyond <stdint.h> and <stddef.h>.
 * The Python law is the reference: this code is checked against it bit for bit (tests/test_firmware.py).
 */
#ifndef ETV_FFTC_H
#define ETV_FFTC_H

#include <stddef.h>
#include <stdint.h>

#include "etv_fftc_config.h"

/* A constant with its own format: value = raw * 2^-frac. */
typedef struct {
    int32_t raw;
    int32_t frac;
} etv_q;

/* One rule-matrix entry over the four rules, in the format its largest vertex value needs. */
typedef struct {
    int32_t raw[ETV_FFTC_RULES];
    int32_t frac;
} etv_rule_entry;

/* A calibration curve: values on strictly increasing axis points, linear in between, flat outside. */
typedef struct {
    const int32_t *axis;
    const int32_t *values;
    const etv_q *inverse_widths; /* 1 / (axis[k+1] - axis[k]), one per segment */
    int32_t points;
    int32_t in_frac;
    int32_t out_frac;
} etv_curve;

typedef struct {
    /* Inputs: TPS1/TPS2 ADC counts and the raw angle of the position sensors at the closed stop. */
    int32_t tps_closed_counts[2];
    etv_q tps_rad_per_count_half[2]; /* 0.5 / counts_per_rad: the angle is the mean of both */
    etv_q target_lsb_rad;
    etv_q supply_lsb_v;
    etv_q current_lsb_a;
    etv_q duty_limit; /* the duty clamp as a fraction of the supply */
    int32_t duty_steps_per_unit; /* raw duty of a full-supply command (100 % / 0.01 %) */
    /* Angles relative to the model's rest angle theta0, Q(ETV_Z) */
    int32_t theta0_rad;
    int32_t target_min_rad, target_max_rad, travel_low_rad, travel_high_rad, stop_zone_rad;
    /* Detector (V, Q(ETV_V)) with debounce in periods */
    int32_t detect_on_v, detect_off_v, detect_on_periods, detect_off_periods;
    /* Electrical observer and the paper variant's residual */
    etv_q current_now, current_before, back_emf_v_s_per_rad, speed_share, residual_weight;
    etv_q conductance_s, current_average;
    int32_t coulomb_v;
    /* Reference model slew */
    etv_q input_gain, inverse_gain, braking_share, delay_s, velocity_gain;
    int32_t friction_rad_s2; /* Q(ETV_ACC) */
    int32_t overdrive_v;
    etv_q x_inverse[3];
    int32_t handover_level; /* Q(ETV_MU) */
    /* Friction handling and the effectiveness fit */
    int32_t hold_deadband_rad, rest_speed_rad_s, breakaway_ramp_v, push_limit_v;
    int32_t breakaway_debounce_periods, fit_settle_periods;
    int32_t excitation_v2, effectiveness_threshold, min_effectiveness;
    etv_q explained_share, unexplained_share, fit_weight;
    /* Target predictor */
    etv_q per_period_hz, period_s;
    int32_t step_speed_rad_s, prediction_periods;
    /* Preload contact */
    int32_t contact_width_rad, contact_half_width_rad, small_travel_rad;
    etv_q contact_curvature, preload_v;
    /* Calibration curves of the T-S model (eq. 17-18 partitions, holding and motion voltage) */
    etv_curve upper_weight_angle, upper_weight_speed, holding_voltage, smoothed_preload, motion_voltage;
    /* Rule matrices: reduced model Ad, Bd (eq. 25), gains F, G, observer K, L, cascade observer */
    etv_rule_entry a[4], b[2], f[2], g[2], k[2], l[1], ma[9], mb[3], ml[3];
    etv_q ea[4], eb[2], el[2];
    /* Robust diagnosis: the adaptive threshold's error bound and the identification of R and Kv */
    etv_q inductive_ohm, resistance_tolerance_ohm, identified_resistance_ohm;
    etv_q constant_tolerance, identified_constant, constant_max;
    etv_q inertia_share, speed_weight;
    int32_t backlash_rad, backlash_travel_rad; /* Q(ETV_Z) */
    etv_q backlash_acceleration, crossing_weight;
    int32_t reversal_current_a, clean_v;
    etv_q identification_step, tracking_share, offset_share;
    int32_t offset_weight_squared; /* Q(ETV_M2) */
    int32_t resistance_error_min, resistance_error_max; /* Q(ETV_R) */
    int32_t constant_error_min, constant_error_max; /* Q(ETV_MU) */
    int32_t offset_limit_v; /* Q(ETV_V) */
    int32_t current_amount, speed_amount; /* Q(ETV_X) */
} etv_fftc_calibration;

extern const etv_fftc_calibration etv_fftc_calibration_table;

/* The DBC's ActuatorFaultKind value table. */
typedef enum {
    ETV_FAULT_NONE = 0,
    ETV_FAULT_ADDITIVE = 1,
    ETV_FAULT_EFFECTIVENESS = 2,
    ETV_FAULT_UNDETERMINED = 3
} etv_fault_kind;

typedef enum {
    ETV_FFTC = 0,       /* current-based cascade observer, fault compensated */
    ETV_PDC = 1,        /* the same without the fault compensation */
    ETV_FFTC_PAPER = 2  /* the paper's angle-only observer (eq. 30) */
} etv_variant;

/* All state of the task. Fields that the Python model leaves unsaturated are 64-bit. */
typedef struct {
    int32_t compensate, paper_observer;
    int32_t reference[2], estimate[2];
    int32_t fault, additive, disturbance, current, compensation, effectiveness;
    int32_t fault_kind;
    int32_t residual;
    int32_t detected, detector_count;
    int32_t stuck_periods, breaking_away, since_detection;
    int32_t has_previous, previous_current;
    int64_t previous_voltage;
    int32_t previous_speed;
    /* target predictor */
    int32_t has_setpoint;
    int64_t setpoint;
    int32_t target_speed, target_acceleration, since_frame, last_rate;
    /* effectiveness fit */
    int32_t fit_started, mean_u, mean_f, mean_uu, mean_uf, mean_ff;
    /* robust diagnosis: the threshold filter, the identification, the speed error and backlash */
    int32_t threshold_v, threshold_current, threshold_current_estimate, threshold_fault;
    int32_t steady_threshold_v, steady_current, steady_current_estimate, steady_fault;
    int32_t offset, resistance_error, constant_error, excitation_current, excitation_speed;
    int32_t slow_speed, current_sign, crossing, excess_speed, excess_travel;
    int32_t last_current, last_speed, last_speed_error;
} etv_fftc_state;

/* One period's raw inputs, as the DBC carries them. */
typedef struct {
    int32_t tps1_counts, tps2_counts;
    int32_t current_raw; /* 2 mA steps */
    int32_t target_raw;  /* 1e-4 rad steps */
    int32_t supply_raw;  /* 10 mV steps */
    int32_t target_fresh;
    int32_t has_applied_duty; /* replay only: the bridge received applied_duty_raw */
    int32_t applied_duty_raw;
} etv_fftc_inputs;

typedef struct {
    int32_t duty_raw; /* 0.01 % steps, the DBC's DutyCycle */
    int64_t estimated_angle_rad; /* Q(ETV_Z), absolute; the estimate the period started from */
    int32_t estimated_speed_rad_s; /* Q(ETV_W) */
    int32_t fault_v, additive_v, disturbance_v, residual_v; /* Q(ETV_V) */
    int32_t effectiveness; /* Q(ETV_MU) */
    int32_t fault_detected, fault_kind;
    int32_t threshold_v; /* Q(ETV_V) */
    int32_t resistance_error; /* Q(ETV_R), ohm */
    int32_t constant_error; /* Q(ETV_MU) */
} etv_fftc_outputs;

/* Start from a plate at rest at angle_rad (Q(ETV_Z), absolute). */
void etv_fftc_reset(etv_fftc_state *state, etv_variant variant, int32_t angle_rad);

/* One control period. */
void etv_fftc_step(etv_fftc_state *state, const etv_fftc_inputs *in, etv_fftc_outputs *out);

#endif
