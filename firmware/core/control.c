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

/* Inlined into the sensor loop: as a call it spends more on saving 18 registers than on
 * the arithmetic. */
static EXO_ALWAYS_INLINE void estimator_update(const exo_estimator_t *e, int16_t *x,
                                               int16_t *v, int16_t y, uint8_t valid) {
    /* hal_mul_q16 = round(a * b / 2^16) with b < 2^16 fits int16; the sums saturate. */
    int16_t p = exo_sat_add16(*x, hal_mul_q16(*v, e->tsv), e->pos_limit);
    if (!valid) {
        *x = p;
        return;
    }
    /* |p| <= pos_limit < 2^15, so -p exists; an innovation of more than the window only
     * happens with a sensor fault */
    int16_t r = exo_sat_add16(y, (int16_t)-p, INT16_MAX);
    *x = exo_sat_add16(p, hal_mul_q16(r, e->a), e->pos_limit);
    *v = exo_sat_add16(*v, hal_mul_q16(r, e->b), e->vel_limit);
}

void exo_gain_product(exo_control_t *c, const exo_tables_t *T, uint8_t period) {
    const uint16_t mask = hal_flash_u16(&T->mask[period]);
#if !defined(EXO_NUMBER_FORMAT_FLOAT)
    const uint8_t q = (uint8_t)hal_flash_i16(&T->K_shift[period]);
#endif
    for (uint8_t r = 0; r < EXO_NU; r++) {
        if (!(mask & (1u << r))) {
            c->u[r] = 0;
            continue;
        }
#if defined(EXO_NUMBER_FORMAT_FLOAT)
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
#else
        /* exo_design.h states the bound on this sum; it holds because every state is
         * clamped to the limits it was computed from. */
        int32_t acc = hal_flash_dot_i16(&T->K[period][r][0], c->x, EXO_NX);
        c->u[r] = exo_clamp16(-exo_rshift_round(acc, q), EXO_FORCE_LIMIT);
#endif
    }
}

void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid) {
    estimator_update(e, x, v, y, valid);
}

void exo_control_init(exo_control_t *c, const exo_tables_t *T) {
    exo_estimator_load(&c->e, T);
    c->adc_lo = hal_flash_u16(&T->adc_min);
    c->adc_hi = hal_flash_u16(&T->adc_max);
    c->adc_zero = hal_flash_i16(&T->adc_zero);
}

void exo_sensor_sample(exo_control_t *c, uint8_t i, uint16_t count) {
    if (i >= EXO_NMASS) {
        return;
    }
    if (i == 0) {
        c->n_bad = 0;
        c->first_bad = 0xFFFFu;
    }
    uint8_t valid = (uint8_t)(count >= c->adc_lo && count <= c->adc_hi);
    if (!valid && c->n_bad++ == 0) {
        c->first_bad = i;
    }
    /* modulo 2^16: exact for every count inside the window (codegen sized POS_SHIFT so),
     * and y is not used for the others */
    int16_t y = (int16_t)(uint16_t)((uint16_t)(count << EXO_POS_SHIFT) - (uint16_t)c->adc_zero);
    if (!c->primed) {
        c->x[i] = valid ? y : 0;
        c->x[EXO_NMASS + i] = 0;
    } else {
        estimator_update(&c->e, &c->x[i], &c->x[EXO_NMASS + i], y, valid);
    }
    if (i == EXO_NMASS - 1u) {
        c->primed = 1;
    }
}

void exo_sensor_predict_all(exo_control_t *c) {
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        estimator_update(&c->e, &c->x[i], &c->x[EXO_NMASS + i], 0, 0);
    }
}

uint8_t exo_control_step(exo_control_t *c, const exo_tables_t *T, uint8_t period,
                         uint16_t *first_bad) {
    *first_bad = c->first_bad;
    exo_gain_product(c, T, period);
    return c->n_bad;
}

uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse) {
    *reverse = (uint8_t)(u < 0);
    if (u == 0) {
        return 0; /* no offset for a zero command: the bridge really is off */
    }
    uint16_t mag = u < 0 ? (uint16_t)(-(int32_t)u) : (uint16_t)u;
    if (mag > EXO_FORCE_LIMIT) {
        mag = EXO_FORCE_LIMIT;
    }
    /* codegen: duty_gain < 2^16 and FORCE_LIMIT * duty_gain + duty_offset < 2^32 */
    uint32_t d = (uint32_t)mag * (uint16_t)hal_flash_i32(&T->duty_gain) +
                 (uint32_t)hal_flash_i32(&T->duty_offset);
#if EXO_DUTY_SHIFT >= 16
    /* the high word first: avr-gcc shifts a uint32 by 20 with a 20-pass loop */
    uint16_t duty = (uint16_t)((uint16_t)(d >> 16) >> (EXO_DUTY_SHIFT - 16));
#else
    uint16_t duty = (uint16_t)(d >> EXO_DUTY_SHIFT);
#endif
    return duty > EXO_PWM_TOP ? (uint16_t)EXO_PWM_TOP : duty;
}
