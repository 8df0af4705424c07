#include "control.h"

void exo_estimator_load(exo_estimator_t *e, const exo_tables_t *T) {
    e->tsv = hal_flash_i16(&T->est[0]);
    e->q_tsv = (uint8_t)hal_flash_i16(&T->est[1]);
    e->a = hal_flash_i16(&T->est[2]);
    e->q_a = (uint8_t)hal_flash_i16(&T->est[3]);
    e->b = hal_flash_i16(&T->est[4]);
    e->q_b = (uint8_t)hal_flash_i16(&T->est[5]);
    e->pos_limit = hal_flash_i16(&T->pos_limit);
    e->vel_limit = hal_flash_i16(&T->vel_limit);
}

int16_t exo_count_to_y(uint16_t count, int16_t zero) {
    /* out-of-window counts can exceed int16 once shifted: they are faults anyway */
    return exo_clamp16(((int32_t)count << EXO_POS_SHIFT) - zero, INT16_MAX);
}

void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid) {
    /* |tsv * v| < 2^30 and |r| < 2^16 with 16-bit mantissas: no int32 overflow anywhere. */
    int32_t pred = (int32_t)*x + exo_rshift_round((int32_t)e->tsv * *v, e->q_tsv);
    int16_t p = exo_clamp16(pred, e->pos_limit);
    if (!valid) {
        *x = p;
        return;
    }
    int32_t r = (int32_t)y - p;
    *x = exo_clamp16((int32_t)p + exo_rshift_round((int32_t)e->a * r, e->q_a), e->pos_limit);
    *v = exo_clamp16((int32_t)*v + exo_rshift_round((int32_t)e->b * r, e->q_b), e->vel_limit);
}

uint8_t exo_control_step(exo_control_t *c, const exo_tables_t *T, uint8_t period,
                         uint16_t *first_bad) {
    exo_estimator_t e;
    exo_estimator_load(&e, T);
    const uint16_t mask = hal_flash_u16(&T->mask[period]);
    const uint16_t lo = hal_flash_u16(&T->adc_min);
    const uint16_t hi = hal_flash_u16(&T->adc_max);
    const int16_t zero = hal_flash_i16(&T->adc_zero);
    uint8_t rows[EXO_NU];
    uint8_t n_rows = 0;
    for (uint8_t r = 0; r < EXO_NU; r++) {
        if (mask & (1u << r)) {
            rows[n_rows++] = r;
        }
    }
#if defined(EXO_NUMBER_FORMAT_FLOAT)
    float acc[EXO_NU];
    for (uint8_t k = 0; k < n_rows; k++) {
        acc[k] = 0.0f;
    }
#else
    /* The accumulator bound of exo_design.h holds for every partial sum too, because the
     * states are clamped to the limits it was computed from. */
    int32_t acc[EXO_NU];
    for (uint8_t k = 0; k < n_rows; k++) {
        acc[k] = 0;
    }
#endif
    uint8_t n_bad = 0;
    *first_bad = 0xFFFFu;
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        uint16_t count = hal_adc_wait(i);
        uint8_t valid = (uint8_t)(count >= lo && count <= hi);
        if (!valid) {
            if (n_bad++ == 0) {
                *first_bad = i;
            }
        }
        int16_t *xp = &c->x[i];
        int16_t *vp = &c->x[EXO_NMASS + i];
        int16_t y = exo_count_to_y(count, zero);
        if (!c->primed) {
            *xp = valid ? y : 0;
            *vp = 0;
        } else {
            exo_estimator_update(&e, xp, vp, y, valid);
        }
        const int16_t xi = *xp;
        const int16_t vi = *vp;
        /* Column-wise product: sensor i's two states enter u as soon as they are known, so
         * the multiply-accumulates overlap the conversion of the next sensors. */
        for (uint8_t k = 0; k < n_rows; k++) {
#if defined(EXO_NUMBER_FORMAT_FLOAT)
            const float *kr = &T->K[period][rows[k]][0];
            acc[k] += hal_flash_f32(&kr[i]) * (float)xi +
                      hal_flash_f32(&kr[EXO_NMASS + i]) * (float)vi;
#else
            const int16_t *kr = &T->K[period][rows[k]][0];
            acc[k] += (int32_t)hal_flash_i16(&kr[i]) * xi +
                      (int32_t)hal_flash_i16(&kr[EXO_NMASS + i]) * vi;
#endif
        }
    }
    c->primed = 1;
    for (uint8_t r = 0; r < EXO_NU; r++) {
        c->u[r] = 0;
    }
#if defined(EXO_NUMBER_FORMAT_FLOAT)
    for (uint8_t k = 0; k < n_rows; k++) {
        float f = -acc[k];
        if (f > (float)EXO_FORCE_LIMIT) {
            f = (float)EXO_FORCE_LIMIT;
        } else if (f < -(float)EXO_FORCE_LIMIT) {
            f = -(float)EXO_FORCE_LIMIT;
        }
        c->u[rows[k]] = (int16_t)(f >= 0.0f ? f + 0.5f : f - 0.5f);
    }
#else
    const uint8_t q = (uint8_t)hal_flash_i16(&T->K_shift[period]);
    for (uint8_t k = 0; k < n_rows; k++) {
        c->u[rows[k]] = exo_clamp16(-exo_rshift_round(acc[k], q), EXO_FORCE_LIMIT);
    }
#endif
    return n_bad;
}

uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse) {
    *reverse = (uint8_t)(u < 0);
    if (u == 0) {
        return 0; /* no offset for a zero command: the bridge really is off */
    }
    int32_t mag = u < 0 ? -(int32_t)u : u;
    if (mag > EXO_FORCE_LIMIT) {
        mag = EXO_FORCE_LIMIT;
    }
    /* codegen chose duty_shift so that FORCE_LIMIT * gain + offset < 2^31 */
    int32_t d = (mag * hal_flash_i32(&T->duty_gain) + hal_flash_i32(&T->duty_offset)) >>
                (uint8_t)hal_flash_i16(&T->duty_shift);
    return d > (int32_t)EXO_PWM_TOP ? (uint16_t)EXO_PWM_TOP : (uint16_t)d;
}
