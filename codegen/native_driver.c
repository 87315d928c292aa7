/* Stand-alone driver for the generated filter on the PC, used for sanitizer runs:
 * reads little-endian int16 quadruples (gyro [LSB], d_left, d_right [ticks], temp [LSB]) from stdin
 * until EOF and writes one packed record per step to stdout: yaw_bam u32, bias_q i32,
 * rate_q i32, then atten_q15 u16, manoeuvre u8, flags u8 (16 bytes), or for a core with
 * the heading's sigma (YF_HAS_YAW_SD) yaw_sd_q16 u32, manoeuvre u8, flags u8 and two zero
 * bytes (20: the layout of its yf_output_t on a little-endian PC). */
#include <stdio.h>
#include <stdint.h>

#include "yaw_filter.h"

static int16_t read_le16(const uint8_t *b)
{
    return (int16_t)(uint16_t)((uint16_t)b[0] | (uint16_t)((uint16_t)b[1] << 8));
}

static void put_le(uint8_t *b, uint32_t v, int n)
{
    for (int i = 0; i < n; i++) {
        b[i] = (uint8_t)(v >> (8 * i));
    }
}

int main(void)
{
    yf_state_t state;
    yf_output_t out;
    uint8_t in[8];
#ifdef YF_HAS_YAW_SD
    uint8_t rec[20] = {0};
#else
    uint8_t rec[16];
#endif

    yf_init(&state);
    while (fread(in, 1, sizeof in, stdin) == sizeof in) {
        yf_step(&state, read_le16(in), read_le16(in + 2), read_le16(in + 4), read_le16(in + 6), &out);
        put_le(rec, out.yaw_bam, 4);
        put_le(rec + 4, (uint32_t)out.bias_q, 4);
        put_le(rec + 8, (uint32_t)out.rate_q, 4);
#ifdef YF_HAS_YAW_SD
        put_le(rec + 12, out.yaw_sd_q16, 4);
        rec[16] = out.manoeuvre;
        rec[17] = out.flags;
#else
        put_le(rec + 12, out.atten_q15, 2);
        rec[14] = out.manoeuvre;
        rec[15] = out.flags;
#endif
        if (fwrite(rec, 1, sizeof rec, stdout) != sizeof rec) {
            return 2;
        }
    }
    return 0;
}
