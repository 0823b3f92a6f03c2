/* The COM layer's per-frame work in C: pack and unpack little-endian integer signals, saturate to
 * the DBC ranges, E2E Profile 1 (CRC-8 SAE J1850 over the data ID and the payload) and the range
 * checks of a received frame. It mirrors dbc/com.py and dbc/codec.py operation by operation; the
 * messages' layouts are tables generated from the DBC (etv_com_tables.c, by
 * etv_hil.dbc.c_tables, which checks every number it writes). dbc/com.py stays the reference
 * and runs every message these tables do not hold. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>

#include "etv_com_tables.h"

int32_t etv_com_messages(void);
int32_t etv_com_check(int32_t message, const uint8_t *data, double *values);
int32_t etv_com_pack(int32_t message, double *values, int32_t counter, uint8_t *data, int32_t *saturated);

int32_t etv_com_messages(void) { return etv_com_message_count; }

static uint8_t crc8_table[256];
static int crc8_ready = 0;

/* CRC-8 SAE J1850 (polynomial 0x1D), AUTOSAR's Crc_CalculateCRC8 as E2E Profile 1 chains it. */
static uint8_t crc8(const uint8_t *data, int32_t length, uint8_t start) {
    uint8_t crc = (uint8_t)(start ^ 0xFFU);
    int32_t i;
    if (!crc8_ready) {
        int value, bit;
        for (value = 0; value < 256; value++) {
            uint8_t c = (uint8_t)value;
            for (bit = 0; bit < 8; bit++) {
                c = (uint8_t)((c & 0x80U) ? (((unsigned)c << 1) ^ 0x1DU) : ((unsigned)c << 1));
            }
            crc8_table[value] = c;
        }
        crc8_ready = 1;
    }
    for (i = 0; i < length; i++) {
        crc = crc8_table[crc ^ data[i]];
    }
    return (uint8_t)(crc ^ 0xFFU);
}

/* E2E Profile 1, data ID mode "both", header at offset 0: the CRC of the ID's low and high byte,
 * then of the payload after the CRC byte. */
static uint8_t e2e_p01_crc(const etv_com_message *m, const uint8_t *data) {
    uint8_t low = (uint8_t)(m->data_id & 0xFF), high = (uint8_t)((m->data_id >> 8) & 0xFF);
    uint8_t crc = crc8(&low, 1, 0xFF);
    crc = crc8(&high, 1, crc);
    crc = crc8(data + 1, m->length - 1, crc);
    return (uint8_t)(crc ^ 0xFFU);
}

static uint64_t load_word(const uint8_t *data, int32_t length) {
    uint64_t word = 0;
    int32_t i;
    for (i = length - 1; i >= 0; i--) {
        word = (word << 8) | data[i];
    }
    return word;
}

/* codec.decode's raw value, then the conversion's raw_to_scaled. */
static double scaled(const etv_com_signal *s, uint64_t word) {
    uint64_t mask = (((uint64_t)1) << s->length) - 1;
    uint64_t bits = (word >> s->start) & mask;
    int64_t raw = (int64_t)bits;
    if (s->is_signed && (bits & (((uint64_t)1) << (s->length - 1)))) {
        raw -= (int64_t)(mask + 1);
    }
    if (s->conversion == ETV_COM_LINEAR) {
        return (double)raw * s->scale + s->offset;
    }
    return (double)(raw * s->integer_scale + s->integer_offset);
}

/* The payload checks of Com._rejection_reason after the length (which the caller checked): 0 when
 * the frame is accepted, else ETV_COM_CRC or ETV_COM_RANGE; the physical values in ``values``. */
int32_t etv_com_check(int32_t message, const uint8_t *data, double *values) {
    const etv_com_message *m = &etv_com_message_table[message];
    const etv_com_signal *signals = &etv_com_signal_table[m->first_signal];
    uint64_t word;
    int32_t i;
    /* autosar-e2e's e2e_p01_check: a counter of 15 (not a Profile 1 value) fails as a wrong CRC */
    if (m->protected_p01 && ((data[1] & 0x0FU) == 0x0FU || e2e_p01_crc(m, data) != data[0])) {
        return ETV_COM_CRC;
    }
    word = load_word(data, m->length);
    for (i = 0; i < m->signals; i++) {
        values[i] = scaled(&signals[i], word);
    }
    for (i = 0; i < m->signals; i++) {
        if (!(signals[i].minimum <= values[i] && values[i] <= signals[i].maximum) || isnan(values[i])) {
            return ETV_COM_RANGE;
        }
    }
    return 0;
}

/* numeric_scaled_to_raw: round() of the conversion's inverse (half to even, as Python's round). */
static int64_t raw_of(const etv_com_signal *s, double value) {
    if (s->conversion == ETV_COM_LINEAR) {
        return (int64_t)nearbyint((value - s->offset) / s->scale);
    }
    return (int64_t)nearbyint((value - (double)s->integer_offset) / (double)s->integer_scale);
}

/* Com.encode: the protected messages' CRC and counter set, each value saturated to its range
 * (``saturated[i]`` says which were, the return value how many), packed, then E2E protected. */
int32_t etv_com_pack(int32_t message, double *values, int32_t counter, uint8_t *data, int32_t *saturated) {
    const etv_com_message *m = &etv_com_message_table[message];
    const etv_com_signal *signals = &etv_com_signal_table[m->first_signal];
    uint64_t word = 0;
    int32_t i, count = 0;
    if (m->protected_p01) {
        values[m->crc_signal] = 0.0;
        values[m->counter_signal] = (double)counter;
    }
    for (i = 0; i < m->signals; i++) {
        const etv_com_signal *s = &signals[i];
        double value = values[i];
        saturated[i] = 0;
        if (value < s->minimum || value > s->maximum || isnan(value)) {
            saturated[i] = 1;
            count++;
            value = isnan(value) ? 0.0 : value;
            /* min(max(value, minimum), maximum) */
            value = s->minimum > value ? s->minimum : value;
            value = s->maximum < value ? s->maximum : value;
            values[i] = value;
        }
        word |= (((uint64_t)raw_of(s, value)) & ((((uint64_t)1) << s->length) - 1)) << s->start;
    }
    for (i = 0; i < m->length; i++) {
        data[i] = (uint8_t)((word >> (8 * i)) & 0xFFU);
    }
    if (m->protected_p01) {
        data[0] = e2e_p01_crc(m, data);
    }
    return count;
}
