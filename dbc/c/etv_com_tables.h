/* The messages' layouts for etv_com.c; the tables themselves (etv_com_tables.c) are generated from
 * the DBC by etv_hil.dbc.c_tables. */
#ifndef ETV_COM_TABLES_H
#define ETV_COM_TABLES_H

#include <stdint.h>

#define ETV_COM_INTEGER 0 /* raw * integer_scale + integer_offset, an integer in Python */
#define ETV_COM_LINEAR 1  /* raw * scale + offset, a float */

#define ETV_COM_CRC 1
#define ETV_COM_RANGE 2

typedef struct {
    int32_t start, length, is_signed, conversion;
    int64_t integer_scale, integer_offset;
    double scale, offset;
    double minimum, maximum; /* the range with its tolerance (dbc.com._signal_ranges) */
} etv_com_signal;

typedef struct {
    int32_t length, protected_p01, data_id, first_signal, signals, crc_signal, counter_signal;
} etv_com_message;

extern const etv_com_signal etv_com_signal_table[];
extern const etv_com_message etv_com_message_table[];
extern const int32_t etv_com_message_count;

#endif
