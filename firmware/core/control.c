#include "control.h"

void exo_estimator_load(exo_estimator_t *e, const exo_tables_t *T) {
    e->tsv = hal_flash_u16(&T->est[0]);
    e->a = hal_flash_u16(&T->est[1]);
    e->b = hal_flash_u16(&T->est[2]);
    e->pos_limit = hal_flash_i16(&T->pos_limit);
    e->vel_limit = hal_flash_i16(&T->vel_limit);
}

int16_t exo_count_to_y(uint16_t count, int16_t zero) {
    /* out-of-window counts can exceed int16 once shifted: they are faults anyway */
    return exo_clamp16(((int32_t)count << EXO_POS_SHIFT) - zero, INT16_MAX);
}

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
uint8_t exo_control_load_period(exo_control_t *c, const exo_tables_t *T, uint8_t period) {
    c->k_loaded = 0;
    if (period >= EXO_NP) {
        return 0;
    }
    const uint16_t mask = hal_flash_u16(&T->mask[period]);
    uint8_t n = 0;
    for (uint8_t r = 0; r < EXO_NU; r++) {
        if (mask & (1u << r)) {
            if (n >= EXO_MAX_ACTIVE) {
                return 0; /* more rows than codegen counted: a corrupted mask */
            }
            c->krow[n++] = r;
        }
    }
    if (n & 1u) {
        c->krow[n++] = EXO_NU; /* zero gains: the kernel's second row of the last pair */
    }
    c->k_rows = n;
    c->k_shift = (uint8_t)hal_flash_i16(&T->K_shift[period]);
    uint8_t ok = 1;
    /* the rounding of exo_rshift_round, added once here instead of once a row per tick */
    const uint32_t round = c->k_shift ? (uint32_t)1 << (c->k_shift - 1u) : 0u;
    for (uint8_t b = 0; b < n; b++) {
        const uint8_t r = c->krow[b];
        /* groups of 4 rows, the last one of 2 if n is not a multiple of 4 */
        const uint8_t g0 = (uint8_t)(b & ~3u), g = (uint8_t)(g0 + 4u <= n ? 4u : 2u);
        const uint8_t start = g == 4u ? g0 : (uint8_t)(b & ~1u);
        int16_t *dst = &c->kram[(uint16_t)start * EXO_NX + (uint8_t)(b - start)];
        int32_t sum = 0;
        for (uint8_t j = 0; j < EXO_NX; j++) {
            dst[g * j] = r < EXO_NU ? hal_flash_i16(&T->K[period][r][j]) : 0;
            sum += dst[g * j];
        }
        /* a second read: a copy that differs from the CRC-checked flash table is a fault */
        for (uint8_t j = 0; j < EXO_NX && r < EXO_NU; j++) {
            ok &= (uint8_t)(dst[g * j] == hal_flash_i16(&T->K[period][r][j]));
        }
        c->kbias[b] = 0u - (uint32_t)sum * 32768u + round;
    }
    if (ok) {
        c->k_loaded = (uint8_t)(period + 1u);
    }
    return ok;
}
#endif

void exo_gain_product(exo_control_t *c, const exo_tables_t *T, uint8_t period) {
#if defined(EXO_NUMBER_FORMAT_FLOAT)
    const uint16_t mask = hal_flash_u16(&T->mask[period]);
    for (uint8_t r = 0; r < EXO_NU; r++) {
        if (!(mask & (1u << r))) {
            c->u[r] = 0;
            continue;
        }
        const float *kr = &T->K[period][r][0];
        float f = 0.0f;
        for (uint8_t j = 0; j < EXO_NX; j++) {
            f += hal_flash_f32(&kr[j]) * (float)c->x[j];
        }
        f = -f;
        if (f > (float)EXO_FORCE_LIMIT) {
            f = (float)EXO_FORCE_LIMIT;
        } else if (f < -(float)EXO_FORCE_LIMIT) {
            f = -(float)EXO_FORCE_LIMIT;
        }
        c->u[r] = (int16_t)(f >= 0.0f ? f + 0.5f : f - 0.5f);
    }
#else
    for (uint8_t r = 0; r < EXO_NU; r++) {
        c->u[r] = 0;
    }
    if (c->k_loaded != (uint8_t)(period + 1u) && !exo_control_load_period(c, T, period)) {
        return; /* all zero; the app latches the table fault (exo_app_background) */
    }
    const uint8_t q = c->k_shift;
    const uint8_t n = c->k_rows;
    int32_t acc[4];
    for (uint8_t b = 0; b < n;) {
        /* exo_design.h states the bound on each row's sum; it holds because every state is
         * clamped to the limits it was computed from.  The bias makes the kernel's sum of
         * k * (x + 2^15) the exact sum of k * x, plus the rounding of the shift below. */
        const uint8_t g = (uint8_t)(b + 4u <= n ? 4u : 2u);
        acc[0] = (int32_t)c->kbias[b];
        acc[1] = (int32_t)c->kbias[b + 1u];
        acc[2] = (int32_t)c->kbias[(uint8_t)(b + 2u) % EXO_KRAM_ROWS]; /* unused if g == 2 */
        acc[3] = (int32_t)c->kbias[(uint8_t)(b + 3u) % EXO_KRAM_ROWS];
        if (g == 4u) {
            hal_dot4_i16(&c->kram[(uint16_t)b * EXO_NX], c->x, acc);
        } else {
            hal_dot2_i16(&c->kram[(uint16_t)b * EXO_NX], c->x, acc);
        }
        for (uint8_t h = 0; h < g; h++) {
            const uint8_t r = c->krow[b + h];
            if (r < EXO_NU) {
                c->u[r] = exo_clamp16(-exo_rshift_floor(acc[h], q), EXO_FORCE_LIMIT);
            }
        }
        b = (uint8_t)(b + g);
    }
#endif
}

void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid) {
    exo_estimator_update_inline(e, x, v, y, valid);
}

void exo_control_init(exo_control_t *c, const exo_tables_t *T) {
    exo_estimator_load(&c->e, T);
    c->adc_lo = hal_flash_u16(&T->adc_min);
    c->adc_hi = hal_flash_u16(&T->adc_max);
    c->adc_zero = hal_flash_i16(&T->adc_zero);
    c->duty_gain = (uint16_t)hal_flash_i32(&T->duty_gain);
    c->duty_offset = (uint32_t)hal_flash_i32(&T->duty_offset);
}

void exo_sensor_sample(exo_control_t *c, uint8_t i, uint16_t count) {
    exo_sensor_sample_inline(c, i, count);
}

void exo_sensor_predict_all(exo_control_t *c) {
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        exo_estimator_update_inline(&c->e, &c->x[i], &c->x[EXO_NMASS + i], 0, 0);
    }
}

uint8_t exo_control_step(exo_control_t *c, const exo_tables_t *T, uint8_t period,
                         uint16_t *first_bad) {
    *first_bad = c->first_bad;
    exo_gain_product(c, T, period);
    return c->n_bad;
}

uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse) {
    return exo_duty_inline((uint16_t)hal_flash_i32(&T->duty_gain),
                           (uint32_t)hal_flash_i32(&T->duty_offset), u, reverse);
}
