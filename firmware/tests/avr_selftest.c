/* Bit-exactness of the core's arithmetic on the real AVR core (run in simavr): the assembly
 * dot products (flash, and the gain product's SRAM kernels), the rounding shifts and
 * clamps, the estimator and the gain product, against expected values computed in Python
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
    /* the gain product's kernels (2 and 4 interleaved rows, x offset by 2^15, modulo 2^32)
     * on the same extreme and random rows, against a plain C sum (avr-gcc's 16x16->32
     * multiply), every group of consecutive cases sharing the first case's x */
    static int16_t kg[4 * DOT_LEN];
    for (uint8_t g = 2; g <= 4 && !bad; g = (uint8_t)(g + 2u)) {
        for (int i = 0; i + g <= N_DOT && !bad; i++, n++) {
            int32_t acc[4];
            uint32_t want[4];
            for (uint8_t h = 0; h < g; h++) {
                uint32_t sum = 0;
                want[h] = 0;
                for (int j = 0; j < DOT_LEN; j++) {
                    int16_t k = (int16_t)pgm_read_word(&dot_k[i + h][j]);
                    kg[g * j + h] = k;
                    sum += (uint32_t)(int32_t)k;
                    want[h] += (uint32_t)((int32_t)k * dot_x[i][j]);
                }
                acc[h] = (int32_t)(0u - sum * 32768u);
            }
            if (g == 4) {
                hal_dot4_i16(kg, dot_x[i], acc);
            } else {
                hal_dot2_i16(kg, dot_x[i], acc);
            }
            for (uint8_t h = 0; h < g && !bad; h++) {
                if ((uint32_t)acc[h] != want[h]) {
                    fail(g == 4 ? "dot4" : "dot2", i * 4 + h, (long)acc[h], (long)want[h]);
                    bad = 1;
                }
            }
        }
    }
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
