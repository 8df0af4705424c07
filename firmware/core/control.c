#include "control.h"

#include <string.h>

void exo_estimator_load(exo_estimator_t *e, const exo_tables_t *T) {
    e->tsv = hal_flash_u16(&T->est[0]);
    e->a = hal_flash_u16(&T->est[1]);
    e->b = hal_flash_u16(&T->est[2]);
    e->pos_limit = hal_flash_i16(&T->pos_limit);
    e->neg_pos_limit = (int16_t)-e->pos_limit;
    e->adc_lo = hal_flash_u16(&T->adc_min);
    e->adc_hi = hal_flash_u16(&T->adc_max);
    e->adc_zero = hal_flash_i16(&T->adc_zero);
}

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
uint8_t exo_gains_begin(exo_gains_t *g, const exo_tables_t *T, uint8_t period) {
    g->k_loaded = 0;
    g->period = period;
    g->next_row = 0;
    g->ok = 0;
    g->stage = 2; /* finished, not loaded: until the checks below pass */
    g->k_rows = 0;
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
            g->krow[n++] = r;
        }
    }
    g->k_partial = (uint8_t)(n < EXO_NU);
    if (n & 1u) {
        g->krow[n++] = EXO_NU; /* zero gains: the kernel's second row of the last pair */
    }
    g->k_rows = n;
    g->kram[0] = (int16_t)(n == 0 ? 0 : (n >= 4u ? 4 : 2)); /* the first group's size */
    g->k_shift = (uint8_t)hal_flash_i16(&T->K_shift[period]);
    g->ok = 1;
    g->stage = 1;
    if (n == 0) {
        (void)exo_gains_load_row(g, T); /* nothing to copy: finished */
    }
    return 1;
}

#if EXO_GAIN_BITS == 8
/* Half a row's gains, EXO_NMASS from flash at src (zeros for a padding row), into the block as
 * the 8-bit kernel reads them: bytes m + 128, gs apart.  Returns their sum; *ok &= the copy
 * reads back as flash. */
static int16_t gains_copy_half(uint8_t *dst, const uint8_t *src, uint8_t gs, uint8_t pad,
                               uint8_t *ok) {
    int16_t sum = 0; /* |m| <= 128: fits for EXO_NMASS < 256 */
    uint8_t *d = dst;
    for (uint8_t j = 0; j < EXO_NMASS; j++, d += gs) {
        const int8_t m = pad ? 0 : (int8_t)hal_flash_u8(&src[j]);
        *d = EXO_KRAM_GAIN8(m);
        sum = (int16_t)(sum + m);
    }
    /* a second read: a copy that differs from the CRC-checked flash table is a fault */
    uint8_t same = 1;
    d = dst;
    for (uint8_t j = 0; j < EXO_NMASS && !pad; j++, d += gs) {
        same &= (uint8_t)(*d == EXO_KRAM_GAIN8(hal_flash_u8(&src[j])));
    }
    *ok &= same;
    return sum;
}

/* Row b's gains (r < EXO_NU; zeros for the padding row) into its group's block (gs rows from
 * blk, b the h-th of them): the velocity half first, then the rows' starting values, then
 * the position half (hal_gain_rows).  Returns sum_j w_j m_j (w_j = 1 on the positions,
 * 2^EXO_K_VEL_SHIFT on the velocities). */
static int32_t gains_copy_row(int16_t *blk, uint8_t h, uint8_t gs, const exo_tables_t *T,
                              uint8_t period, uint8_t r, uint8_t *ok) {
    const uint8_t pad = (uint8_t)(r >= EXO_NU);
    const uint8_t *src = (const uint8_t *)&T->K[period][pad ? 0u : r][0];
    uint8_t *bytes = (uint8_t *)blk;
    const int16_t sum_pos =
        gains_copy_half(&bytes[gs * EXO_NMASS + 4u * gs + h], src, gs, pad, ok);
    const int16_t sum_vel = gains_copy_half(&bytes[h], &src[EXO_NMASS], gs, pad, ok);
    return sum_pos + sum_vel * ((int32_t)1 << EXO_K_VEL_SHIFT);
}
/* the row's starting value and the group's tail: after the velocity gains; after the
 * position gains */
#define EXO_GAINS_START(gs) ((gs) * EXO_NMASS / 2u)
#define EXO_GAINS_TAIL(gs) ((gs) * EXO_NX / 2u + 2u * (gs))
#else
/* Row b's gains (r < EXO_NU; zeros for the padding row) into its group's block (gs rows from
 * blk), interleaved after the rows' starting values as the 16-bit kernel reads them, k + 2^15
 * (hal_gain_rows).  Returns sum_j k_j; *ok &= the copy reads back as flash. */
static int32_t gains_copy_row(int16_t *blk, uint8_t h, uint8_t gs, const exo_tables_t *T,
                              uint8_t period, uint8_t r, uint8_t *ok) {
    int16_t *dst = &blk[2u * gs + h];
    int32_t sum = 0;
    for (uint8_t j = 0; j < EXO_NX; j++) {
        const int16_t k = r < EXO_NU ? hal_flash_i16(&T->K[period][r][j]) : 0;
        dst[gs * j] = EXO_KRAM_GAIN(k);
        sum += k;
    }
    /* a second read: a copy that differs from the CRC-checked flash table is a fault */
    uint8_t same = 1;
    for (uint8_t j = 0; j < EXO_NX && r < EXO_NU; j++) {
        same &= (uint8_t)(dst[gs * j] == EXO_KRAM_GAIN(hal_flash_i16(&T->K[period][r][j])));
    }
    *ok &= same;
    return sum;
}
#define EXO_GAINS_START(gs) 0u
#define EXO_GAINS_TAIL(gs) (2u * (gs) + (gs) * EXO_NX)
#endif

uint8_t exo_gains_load_row(exo_gains_t *g, const exo_tables_t *T) {
    const uint8_t n = g->k_rows, b = g->next_row, period = g->period;
    if (g->stage != 1) {
        return 1;
    }
    if (b < n) {
        /* round to nearest: half an LSB of the shift, added once here instead of once a row
         * per tick (the kernel floors) */
        const uint32_t round = g->k_shift ? (uint32_t)1 << (g->k_shift - 1u) : 0u;
        /* groups of 4 rows, the last one of 2 if n is not a multiple of 4 */
        const uint8_t g0 = (uint8_t)(b & ~3u), gs = (uint8_t)(g0 + 4u <= n ? 4u : 2u);
        const uint8_t h = (uint8_t)(b - g0);
        int16_t *blk = &g->kram[EXO_KRAM_BLOCK(g0)];
        const uint8_t next = (uint8_t)(g0 + 4u >= n ? 0u : (g0 + 8u <= n ? 4u : 2u));
        blk[EXO_GAINS_TAIL(gs)] = (int16_t)(uint16_t)(g->k_shift | (uint16_t)next << 8);
        const int32_t sum = gains_copy_row(blk, h, gs, T, period, g->krow[b], &g->ok);
        /* cancels the kernel's offsets of k and x (hal_gain_rows) */
        const uint32_t bias = 0u - (uint32_t)sum * 32768u + round;
        int16_t *start = &blk[EXO_GAINS_START(gs) + 2u * h];
        start[0] = (int16_t)(uint16_t)bias;
        start[1] = (int16_t)(uint16_t)(bias >> 16);
        g->next_row = (uint8_t)(b + 1u);
    }
    if (g->next_row < n) {
        return 0;
    }
    g->stage = 2;
    if (g->ok) {
        g->k_loaded = (uint8_t)(period + 1u);
    }
    return 1;
}
#undef EXO_GAINS_TAIL
#undef EXO_GAINS_START

uint8_t exo_control_load_period(exo_control_t *c, const exo_tables_t *T, uint8_t period) {
    exo_gains_t *g = exo_gains_active(c);
    c->k = g; /* from here on set: the step reads it without the zeroed-struct test */
    if (!exo_gains_begin(g, T, period)) {
        return 0;
    }
    while (!exo_gains_load_row(g, T)) {
    }
    return (uint8_t)(g->k_loaded != 0);
}
#endif

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
/* Some ESAs inactive: the rows' results scattered to theirs, the others 0.  Out of line, so
 * that the all-ESA path saves only the registers it needs. */
static __attribute__((noinline)) void gain_product_partial(exo_control_t *c, exo_gains_t *g) {
    memset(c->u, 0, sizeof c->u);
    hal_gain_rows(g->kram, c->x); /* the bound: as in exo_gain_product */
    for (uint8_t b = 0; b < g->k_rows; b++) {
        const uint8_t r = g->krow[b];
        if (r < EXO_NU) {
            c->u[r] = g->kram[EXO_KRAM_RESULT(b, g->k_rows)];
        }
    }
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
    /* c->k is 0 only in a zeroed struct, which loads here on first use.  c->k is read again
     * after every call instead of kept: a pointer kept across the kernel's call costs the
     * function two more saved register pairs (~25 cycles a step). */
    if (!c->k || c->k->k_loaded != (uint8_t)(period + 1u)) {
        if (!exo_control_load_period(c, T, period)) {
            memset(c->u, 0, sizeof c->u);
            return; /* all zero; the app latches the table fault (exo_app_background) */
        }
    }
    if (c->k->k_partial) {
        gain_product_partial(c, c->k);
        return;
    }
#if EXO_MAX_ACTIVE == EXO_NU
    {
        /* exo_design.h states the bound on each row's sum; it holds because every state is
         * clamped to the limits it was computed from.  The bias makes the kernel's sum of
         * k * (x + 2^15) the exact sum of k * x, plus the rounding of the shift. */
        hal_gain_rows(c->k->kram, c->x);
        const int16_t *g = c->k->kram;
        /* every ESA active: the rows are ESAs 0, 1, ... in order (a padding row, odd
         * EXO_NU, is the last), a group's results consecutive in its block, at places known
         * at compile time */
#define EXO_U_GROUP_LEN(b) \
    (EXO_NU - (b) < EXO_KRAM_GROUP(b, EXO_KRAM_ROWS) ? EXO_NU - (b) \
                                                      : EXO_KRAM_GROUP(b, EXO_KRAM_ROWS))
#define EXO_U_FROM_GROUP(b) \
    hal_copy_words(&c->u[b], &g[EXO_KRAM_RESULT(b, EXO_KRAM_ROWS)], (uint8_t)EXO_U_GROUP_LEN(b))
        EXO_U_FROM_GROUP(0);
#if EXO_NU > 4
        EXO_U_FROM_GROUP(4);
#endif
#if EXO_NU > 8
        EXO_U_FROM_GROUP(8);
#endif
#if EXO_NU > 9
#error "more ESAs than the copy above knows"
#endif
#undef EXO_U_FROM_GROUP
#undef EXO_U_GROUP_LEN
    }
#endif
#endif
}

void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid) {
    exo_estimator_update_inline(e, x, v, y, valid);
}

void exo_control_init(exo_control_t *c, const exo_tables_t *T) {
    exo_estimator_load(&c->e, T);
    c->duty_gain = (uint16_t)hal_flash_i32(&T->duty_gain);
    c->duty_offset = (uint32_t)hal_flash_i32(&T->duty_offset);
}

void exo_estimate_seed(exo_control_t *c, const volatile uint16_t *counts) {
    exo_estimator_t *e = &c->e;
    e->n_bad = 0;
    e->first_bad = 0xFFFFu;
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        const uint16_t count = counts[i];
        const uint8_t valid = (uint8_t)(count >= e->adc_lo && count <= e->adc_hi);
        if (!valid && e->n_bad++ == 0) {
            e->first_bad = i;
        }
        /* modulo 2^16: exact for every count inside the window (codegen sized POS_SHIFT so) */
        c->x[i] = valid ? (int16_t)(uint16_t)((uint16_t)(count << EXO_POS_SHIFT) -
                                              (uint16_t)e->adc_zero)
                        : 0;
        c->x[EXO_NMASS + i] = 0;
    }
    c->primed = 1;
}

void exo_sensor_predict_all(exo_control_t *c) {
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        exo_estimator_update_inline(&c->e, &c->x[i], &c->x[EXO_NMASS + i], 0, 0);
    }
}

#if EXO_SWITCH_SLEW > 0
uint8_t exo_slew_limit(int16_t *u, const int16_t *prev) {
    uint8_t n = 0;
    for (uint8_t r = 0; r < EXO_NU; r++) {
        /* |prev| <= EXO_FORCE_LIMIT and the slew is below it: no overflow */
        const int16_t hi = (int16_t)(prev[r] + EXO_SWITCH_SLEW);
        const int16_t lo = (int16_t)(prev[r] - EXO_SWITCH_SLEW);
        if (u[r] > hi) {
            u[r] = hi;
            n++;
        } else if (u[r] < lo) {
            u[r] = lo;
            n++;
        }
    }
    return n;
}
#endif

uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse) {
    return exo_duty_inline((uint16_t)hal_flash_i32(&T->duty_gain),
                           (uint32_t)hal_flash_i32(&T->duty_offset), u, reverse);
}
