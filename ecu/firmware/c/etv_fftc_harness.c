/* A standalone runner of the control task for the sanitizer test: reads periods of raw inputs
 * (int32, the fields of etv_fftc_inputs in order) from a file, steps them from a reset, and writes
 * each period's outputs and state (int64) to another file.
 *     etv_fftc_harness VARIANT ANGLE_Q24 INPUTS OUTPUTS */
#include <stdio.h>
#include <stdlib.h>

#include "etv_fftc.h"

size_t etv_fftc_state_fields(void);
size_t etv_fftc_output_fields(void);
void etv_fftc_run(etv_fftc_state *s, const int32_t *inputs, size_t periods, int64_t *outputs, int64_t *states);

#define INPUTS_PER_PERIOD (sizeof(etv_fftc_inputs) / sizeof(int32_t))
#define OUTPUTS_PER_PERIOD etv_fftc_output_fields()

int main(int argc, char **argv) {
    etv_fftc_state state;
    FILE *in, *out;
    long bytes;
    size_t periods, fields;
    int32_t *inputs;
    int64_t *outputs, *states;
    if (argc != 5) {
        fprintf(stderr, "usage: %s VARIANT ANGLE_Q24 INPUTS OUTPUTS\n", argv[0]);
        return 2;
    }
    in = fopen(argv[3], "rb");
    if (in == NULL || fseek(in, 0, SEEK_END) != 0 || (bytes = ftell(in)) < 0 || fseek(in, 0, SEEK_SET) != 0) {
        fprintf(stderr, "%s: cannot read\n", argv[3]);
        return 2;
    }
    periods = (size_t)bytes / sizeof(etv_fftc_inputs);
    fields = etv_fftc_state_fields();
    inputs = malloc(periods * sizeof(etv_fftc_inputs) + 1);
    outputs = malloc(periods * OUTPUTS_PER_PERIOD * sizeof(int64_t) + 1);
    states = malloc(periods * fields * sizeof(int64_t) + 1);
    if (inputs == NULL || outputs == NULL || states == NULL ||
        fread(inputs, sizeof(etv_fftc_inputs), periods, in) != periods) {
        fprintf(stderr, "%s: cannot read %lu periods\n", argv[3], (unsigned long)periods);
        return 2;
    }
    fclose(in);
    etv_fftc_reset(&state, (etv_variant)atoi(argv[1]), (int32_t)atol(argv[2]));
    etv_fftc_run(&state, inputs, periods, outputs, states);
    out = fopen(argv[4], "wb");
    if (out == NULL || fwrite(outputs, sizeof(int64_t), periods * OUTPUTS_PER_PERIOD, out) != periods * OUTPUTS_PER_PERIOD ||
        fwrite(states, sizeof(int64_t), periods * fields, out) != periods * fields) {
        fprintf(stderr, "%s: cannot write\n", argv[4]);
        return 2;
    }
    fclose(out);
    free(inputs);
    free(outputs);
    free(states);
    return 0;
}
