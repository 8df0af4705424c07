/* Bit-exactness of the core's arithmetic on the real AVR core (run in simavr): the assembly
 * dot products (flash, and the gain product's SRAM kernel), the rounding shifts and
 * clamps, the estimator (one sensor in C, and every sensor in the back end's assembly,
 * hal_estimate) and the gain product, against expected values computed in Python
 * with the same integer semantics (tests/test_firmware_avr_arith.py writes
 * avr_selftest_cases.h).  Prints one line on USART0, "selftest ok N" or the first mismatch,
 * then stops the simulation. */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <stdio.h>

#include "control.h"
#include "avr_selftest_cases.h"

#if DOT_LEN != EXO_NX
#error "the gain kernels take EXO_NX terms: the dot cases must be that long"
#endif

#include <avr/avr_mcu_section.h>
AVR_MCU(F_CPU, "atmega2560");

static void put_line(const char *s) {
    while (*s) {
        while (!(UCSR0A & _BV(UDRE0))) {
        }
        UDR0 = (uint8_t)*s++;
    }
}

static char line[80];

static void fail(const char *what, int i, long got, long want) {
    snprintf(line, sizeof line, "selftest FAIL %s %d got %ld want %ld\n", what, i, got, want);
    put_line(line);
}

int main(void);
int main(void) {
    UCSR0B = _BV(TXEN0);
    int n = 0, bad = 0;
    for (int i = 0; i < N_DOT && !bad; i++, n++) {
        int32_t r = hal_flash_dot_i16(dot_k[i], dot_x[i], DOT_LEN);
        int32_t want = (int32_t)pgm_read_dword(&dot_want[i]);
        if (r != want) {
            fail("dot", i, (long)r, (long)want);
            bad = 1;
        }
    }
#if EXO_GAIN_BITS == 8
    /* the 8-bit kernel on chains of groups (4, 2, 4+4, 4+2 rows) of consecutive rows of the
     * m table sharing one x, each row's constant term (the rounding's place) chosen in Python
     * so that a = that term + sum_pos m x + 2^e sum_vel m x lies anywhere the quantiser's
     * bound allows (the clamp's edges, the bound's ends) while the kernel's sums of offset
     * terms wrap modulo 2^32; the block built here from the layout hal_gain_rows documents */
    static int16_t blk[1 + 2 * (2 * EXO_NX + 13)];
    static int16_t x8[EXO_NX];
    static const uint8_t chains[4][2] = {{4, 0}, {2, 0}, {4, 4}, {4, 2}};
    for (int i = 0; i < N_G8 && !bad; i++, n++) {
        const uint8_t ch = pgm_read_byte(&g8_case[i][0]), q = pgm_read_byte(&g8_case[i][1]);
        const uint8_t xi = pgm_read_byte(&g8_case[i][2]), mi = pgm_read_byte(&g8_case[i][3]);
        for (uint8_t j = 0; j < EXO_NX; j++) {
            x8[j] = (int16_t)pgm_read_word(&g8_x[xi][j]);
        }
        int16_t *b = blk;
        *b++ = chains[ch][0];
        uint8_t row = 0;
        int16_t *res[2];
        for (uint8_t gi = 0; gi < 2 && chains[ch][gi]; gi++) {
            const uint8_t g = chains[ch][gi];
            uint8_t *vel = (uint8_t *)b;
            int16_t *start = &b[g * EXO_NMASS / 2u];
            uint8_t *pos = (uint8_t *)&start[2u * g];
            for (uint8_t h = 0; h < g; h++, row++) {
                int32_t sum = 0;
                for (uint8_t j = 0; j < EXO_NX; j++) {
                    const int8_t m = (int8_t)pgm_read_byte(&g8_m[mi + row][j]);
                    const uint8_t kb = (uint8_t)((uint8_t)m ^ 0x80u);
                    if (j < EXO_NMASS) {
                        pos[g * j + h] = kb;
                        sum += m;
                    } else {
                        vel[g * (j - EXO_NMASS) + h] = kb;
                        sum += (int32_t)m * (1L << EXO_K_VEL_SHIFT);
                    }
                }
                const uint32_t bias = pgm_read_dword(&g8_extra[i][row]) - (uint32_t)sum * 32768u;
                start[2u * h] = (int16_t)(uint16_t)bias;
                start[2u * h + 1u] = (int16_t)(uint16_t)(bias >> 16);
            }
            int16_t *tail = &b[g * EXO_NX / 2u + 2u * g];
            const uint8_t next = gi == 0 ? chains[ch][1] : 0;
            *tail = (int16_t)(uint16_t)(q | (uint16_t)next << 8);
            res[gi] = &tail[1];
            b = &tail[1u + g];
        }
        hal_gain_rows(blk, x8);
        for (uint8_t r = 0; r < row && !bad; r++) {
            const int16_t got = r < chains[ch][0] ? res[0][r] : res[1][r - chains[ch][0]];
            const int16_t want = (int16_t)pgm_read_word(&g8_want[i][r]);
            if (got != want) {
                fail("gain8_rows", i * 8 + r, got, want);
                bad = 1;
            }
        }
    }
#else
    /* the gain product's kernel on chains of groups (4, 2, 4+4, 4+2 rows: the sum of x'
     * once in the first group or a pass of its own, reused by the next) of consecutive
     * extreme and random rows sharing the first row's x, every starting value different
     * (the sums wrap modulo 2^32 as the kernel's do), against a plain C evaluation of
     * -floor(a / 2^q) clamped (avr-gcc's own 16x16->32 multiply); q the unrolled one when
     * the header fixes it, else 0..20 */
    static int16_t blk[1 + 2 * (4 * DOT_LEN + 13)];
    static const uint8_t chains[4][2] = {{4, 0}, {2, 0}, {4, 4}, {4, 2}};
    for (uint8_t ch = 0; ch < 4 && !bad; ch++) {
        const uint8_t rows = (uint8_t)(chains[ch][0] + chains[ch][1]);
        for (int i = 0; i + rows <= N_DOT && !bad; i++, n++) {
#if defined(EXO_K_SHIFT_ALL)
            const uint8_t q = EXO_K_SHIFT_ALL;
#elif defined(EXO_K_SHIFT_8_15)
            const uint8_t q = (uint8_t)(8 + i % 8); /* the byte shift's range (codegen) */
#else
            const uint8_t q = (uint8_t)(i % 21);
#endif
            int16_t want[8];
            int16_t *b = blk;
            *b++ = chains[ch][0];
            uint8_t row = 0;
            int16_t *res[2];
            for (uint8_t gi = 0; gi < 2 && chains[ch][gi]; gi++) {
                const uint8_t g = chains[ch][gi];
                for (uint8_t h = 0; h < g; h++, row++) {
                    uint32_t sum = 0, dot = 0;
                    for (int j = 0; j < DOT_LEN; j++) {
                        int16_t k = (int16_t)pgm_read_word(&dot_k[i + row][j]);
                        b[2 * g + g * j + h] = (int16_t)(uint16_t)((uint16_t)k ^ 0x8000u);
                        sum += (uint32_t)(int32_t)k;
                        dot += (uint32_t)((int32_t)k * dot_x[i][j]);
                    }
                    const uint32_t extra = (uint32_t)(i + 1) * 2654435761ul * (row + 1u);
                    const uint32_t bias = extra - sum * 32768u;
                    b[2 * h] = (int16_t)(uint16_t)bias;
                    b[2 * h + 1] = (int16_t)(uint16_t)(bias >> 16);
                    int32_t v = (int32_t)(extra + dot) >> q;
                    want[row] = (int16_t)(v > EXO_FORCE_LIMIT ? -EXO_FORCE_LIMIT
                                          : v < -EXO_FORCE_LIMIT ? EXO_FORCE_LIMIT : -v);
                }
                const uint8_t next = gi == 0 ? chains[ch][1] : 0;
                b[2 * g + g * DOT_LEN] = (int16_t)(uint16_t)(q | (uint16_t)next << 8);
                res[gi] = &b[2 * g + g * DOT_LEN + 1];
                b += 3 * g + g * DOT_LEN + 1;
            }
            hal_gain_rows(blk, dot_x[i]);
            for (uint8_t r = 0; r < rows && !bad; r++) {
                int16_t got = r < chains[ch][0] ? res[0][r] : res[1][r - chains[ch][0]];
                if (got != want[r]) {
                    fail("gain_rows", i * 16 + ch * 8 + r, got, want[r]);
                    bad = 1;
                }
            }
        }
    }
#endif
    exo_estimator_t e;
    exo_estimator_load(&e, &exo_tables);
    for (int i = 0; i < N_EST && !bad; i++, n++) {
        int16_t c[6];
        for (int j = 0; j < 6; j++) {
            c[j] = (int16_t)pgm_read_word(&est_case[i][j]);
        }
        int16_t x = c[0], v = c[1];
        exo_estimator_update(&e, &x, &v, c[2], (uint8_t)c[3]);
        if (x != c[4] || v != c[5]) {
            fail(x != c[4] ? "est_x" : "est_v", i, x != c[4] ? x : v, x != c[4] ? c[4] : c[5]);
            bad = 1;
        }
    }
    /* hal_estimate, the assembly of every sensor, on the constants, states and counts of
     * each case */
    static hal_est_t est16;
    static int16_t est16_io[2 * EXO_NMASS];
    static uint16_t est16_counts[EXO_NMASS];
    for (int i = 0; i < N_EST16 && !bad; i++, n++) {
        uint16_t k[7];
        for (int j = 0; j < 7; j++) {
            k[j] = pgm_read_word(&est16_k[i][j]);
        }
        est16.tsv = k[0];
        est16.a = k[1];
        est16.b = k[2];
        est16.pos_limit = (int16_t)k[3];
        est16.neg_pos_limit = (int16_t)-est16.pos_limit;
        est16.adc_lo = k[4];
        est16.adc_hi = k[5];
        est16.adc_zero = (int16_t)k[6];
        est16.n_bad = 0xA5; /* whatever the last tick left */
        est16.first_bad = 0x5A5A;
        for (int j = 0; j < (int)(2 * EXO_NMASS); j++) {
            est16_io[j] = (int16_t)pgm_read_word(&est16_x[i][j]);
        }
        for (int j = 0; j < (int)EXO_NMASS; j++) {
            est16_counts[j] = pgm_read_word(&est16_c[i][j]);
        }
        hal_estimate(&est16, est16_io, est16_counts);
        for (int j = 0; j < (int)(2 * EXO_NMASS) && !bad; j++) {
            const int16_t want = (int16_t)pgm_read_word(&est16_want[i][j]);
            if (est16_io[j] != want) {
                fail("est16", i * 64 + j, est16_io[j], want);
                bad = 1;
            }
        }
        if (!bad && (est16.n_bad != pgm_read_word(&est16_bad[i][0]) ||
                     est16.first_bad != pgm_read_word(&est16_bad[i][1]))) {
            fail("est16_bad", i, est16.n_bad * 65536L + est16.first_bad,
                 (long)pgm_read_word(&est16_bad[i][0]) * 65536L +
                     pgm_read_word(&est16_bad[i][1]));
            bad = 1;
        }
    }
    static exo_control_t ctl;
    for (int i = 0; i < N_GAIN && !bad; i++, n++) {
        for (int j = 0; j < (int)EXO_NX; j++) {
            ctl.x[j] = (int16_t)pgm_read_word(&gain_x[i][j]);
        }
        exo_gain_product(&ctl, &exo_tables, (uint8_t)(i % (int)EXO_NP));
        for (int r = 0; r < (int)EXO_NU && !bad; r++) {
            int16_t want = (int16_t)pgm_read_word(&gain_u[i][r]);
            if (ctl.u[r] != want) {
                fail("gain", i * 16 + r, ctl.u[r], want);
                bad = 1;
            }
        }
    }
    if (!bad) {
        snprintf(line, sizeof line, "selftest ok %d\n", n);
        put_line(line);
    }
    cli();
    sleep_cpu();
    return 0;
}
