/* The estimator of every sensor (hal.h: hal_estimate): the portable reference, which the AVR
 * back end's assembly matches bit for bit, in int32 arithmetic. */
#include "hal.h"

/* The exact sum clamped: what the int16 saturating sum gives, since a sum that overflows
 * int16 lies beyond lim on the side of its operands. */
static int16_t sat(int32_t s, int16_t lim) {
    return s > lim ? lim : (s < -lim ? (int16_t)-lim : (int16_t)s);
}

/* floor((s * k + 2^15) / 2^16): gcc's >> of a negative int32 is arithmetic */
static int16_t mul_q16(int16_t s, uint16_t k) {
    return (int16_t)(((int32_t)s * k + 0x8000) >> 16);
}

void hal_estimate(hal_est_t *e, int16_t *x, const volatile uint16_t *counts) {
    e->n_bad = 0;
    e->first_bad = 0xFFFFu;
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        int16_t *xp = &x[i], *vp = &x[EXO_NMASS + i];
        const uint16_t count = counts[i];
        const int16_t p = sat((int32_t)*xp + mul_q16(*vp, e->tsv), e->pos_limit);
        if (count < e->adc_lo || count > e->adc_hi) {
            if (e->n_bad++ == 0) {
                e->first_bad = i;
            }
            *xp = p;
            continue;
        }
        /* gcc converts out-of-range unsigned to signed modulo 2^16 */
        const int16_t y = (int16_t)(uint16_t)((uint16_t)(count << EXO_POS_SHIFT) -
                                              (uint16_t)e->adc_zero);
        const int16_t r = sat((int32_t)y - p, INT16_MAX);
        *xp = sat((int32_t)p + mul_q16(r, e->a), e->pos_limit);
        *vp = sat((int32_t)*vp + mul_q16(r, e->b), INT16_MAX);
    }
}
