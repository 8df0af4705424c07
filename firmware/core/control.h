/* The control law of one tick: alpha-beta estimator per sensor, u = -K^j x_hat on the active
 * ESAs, per-channel saturation, force -> duty through the force-voltage map.
 * Units are those of the generated exo_design.h (header comment). Portable C. */
#ifndef EXO_CORE_CONTROL_H_
#define EXO_CORE_CONTROL_H_

#include <stdint.h>

#include "hal.h"

/* The estimator's constants and its range check's result (hal.h: hal_estimate). */
typedef hal_est_t exo_estimator_t;

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
/* Rows of the SRAM gain buffer: the most ESAs any period drives, rounded up to a pair (the
 * kernels compute 4 or 2 rows per pass over x_hat; an odd row is paired with a zero row). */
#define EXO_KRAM_ROWS ((EXO_MAX_ACTIVE + 1u) & ~1u)
#if EXO_GAIN_BITS == 8
/* A gain as the kernel stores it: m + 128 as uint8 (the bits of m with the top one
 * flipped), one byte. */
#define EXO_KRAM_GAIN8(m) ((uint8_t)((uint8_t)(m) ^ 0x80u))
/* words of gains a row takes in its group's block: a byte a state */
#define EXO_KRAM_ROW_WORDS (EXO_NX / 2u)
#else
/* A gain as the kernel stores it: k + 2^15 as uint16 (the bits of k with the top one
 * flipped), in an int16 word. */
#define EXO_KRAM_GAIN(k) ((int16_t)(uint16_t)((uint16_t)(k) ^ 0x8000u))
#define EXO_KRAM_ROW_WORDS EXO_NX
#endif
/* The kernel's input (hal_gain_rows, whose comment has the order within a block): the first
 * group's size, then per group its block: a starting value a row (2 words), the gains
 * (EXO_KRAM_ROW_WORDS a row), a tail word (q, next group's size), one result word a row.  The
 * group starting at row b (a multiple of 4) begins at word EXO_KRAM_BLOCK(b): each earlier
 * group of 4 took 4 EXO_KRAM_ROW_WORDS + 13 words. */
#define EXO_KRAM_BLOCK(b) (1u + (uint16_t)(b) * (EXO_KRAM_ROW_WORDS + 3u) + (uint16_t)(b) / 4u)
#define EXO_KRAM_WORDS (EXO_KRAM_BLOCK(EXO_KRAM_ROWS) + (EXO_KRAM_ROWS % 4u ? 1u : 0u))
/* Where row b's result lies (b < the rows in use, n): in the block of its group of
 * EXO_KRAM_GROUP(b, n) rows, after the starting values, the gains and the tail. */
#define EXO_KRAM_GROUP(b, n) (((b) & ~3u) + 4u <= (n) ? 4u : 2u)
#define EXO_KRAM_RESULT(b, n) \
    (EXO_KRAM_BLOCK((b) & ~3u) + EXO_KRAM_GROUP(b, n) * (EXO_KRAM_ROW_WORDS + 2u) + 1u + \
     ((b) & 3u))
#endif

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
/* One period's active gain rows, copied from flash (exo_gains_begin, exo_gains_load_row):
 * SRAM loads cost 2 cycles a byte against LPM's 3, and the rows of a group of 4 (the last
 * group 2) are interleaved (k[r0][0], k[r1][0], .., k[r0][1], ..) so that the kernel reads
 * each x_j once per group; each group's block also holds the rows' starting values
 * -2^15 sum_j w_j k[row][j] + rounding (mod 2^32; w_j = 1, or 2^EXO_K_VEL_SHIFT on the
 * velocities of 8-bit gains), q and the rows' results (EXO_KRAM_BLOCK).  8-bit gains halve
 * the buffers: 310 bytes each for 8 x 32 against 566. */
typedef struct {
    int16_t kram[EXO_KRAM_WORDS];
    uint8_t krow[EXO_KRAM_ROWS];   /* the ESA of each buffer row; EXO_NU for a padding row */
    uint8_t k_rows;                /* buffer rows in use (even) */
    uint8_t k_partial;             /* the period leaves some ESAs inactive */
    uint8_t k_shift;               /* K_shift of the period */
    uint8_t k_loaded;              /* period + 1 once every row is in and read back; else 0 */
    uint8_t period;                /* the period being (or last) copied */
    uint8_t stage;                 /* 0: empty, 1: rows being copied, 2: copy finished */
    uint8_t next_row;              /* the row exo_gains_load_row copies next */
    uint8_t ok;                    /* every row copied so far read back as the flash table */
} exo_gains_t;
#endif

typedef struct {
#if !defined(EXO_NUMBER_FORMAT_FLOAT)
    /* Two gain buffers (gb, at the end): *k is the one the step applies (gb[0] while k is
     * 0, as in a zeroed struct; a pointer, not an index: the step's address arithmetic on
     * an index of 582-byte buffers cost ~60 cycles; first in the struct, so that the step
     * loads it without an address computation); the other is filled a row at a time in
     * idle time with the period that comes next (the app's stage_gains), so that a period
     * switch only moves k.  Copied whole in the idle time after the switch, the table took
     * ~22 000 cycles for 8 x 32 gains: the next tick started late, ran the estimator itself
     * and held the estimate when the next sampling sequence was due, an overrun (safe
     * state). */
    exo_gains_t *k;
#endif
    int16_t x[EXO_NX]; /* x_hat: EXO_NMASS positions, then EXO_NMASS velocities */
    int16_t u[EXO_NU]; /* force per ESA after saturation (0 for inactive ESAs) */
    uint8_t primed;    /* 0 until the first measurement seeded the positions */
    /* constants (from the tables at boot, with the ADC window), and the sensors of this
     * tick outside the window: e.n_bad, the first of them e.first_bad (0xFFFF if none) */
    exo_estimator_t e;
    uint16_t duty_gain;   /* the force -> duty map, from flash at init (exo_duty_inline) */
    uint32_t duty_offset;
#if !defined(EXO_NUMBER_FORMAT_FLOAT)
    exo_gains_t gb[2]; /* the two buffers k points into */
#endif
} exo_control_t;

void exo_estimator_load(exo_estimator_t *e, const exo_tables_t *T);

/* One sensor's alpha-beta update; y in position LSB. valid = 0 predicts only. */
void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid);

#if defined(__GNUC__)
#define EXO_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define EXO_ALWAYS_INLINE inline
#endif

/* a + b clamped to [-lim, lim], in 16-bit arithmetic (int32 costs twice the instructions
 * on the AVR).  Same result as clamping the exact sum: an overflowed sum is beyond lim on
 * the side of its operands.  (gcc converts out-of-range unsigned to signed modulo 2^16.) */
static EXO_ALWAYS_INLINE int16_t exo_sat_add16(int16_t a, int16_t b, int16_t lim) {
    int16_t s = (int16_t)(uint16_t)((uint16_t)a + (uint16_t)b);
    if ((int16_t)((a ^ s) & (b ^ s)) < 0) {
        return a < 0 ? (int16_t)-lim : lim;
    }
    return s > lim ? lim : (s < -lim ? (int16_t)-lim : s);
}

/* One sensor's update in C, the semantics of hal_estimate's: for the ticks that have no
 * samples (exo_sensor_predict_all) and the tests. */
static EXO_ALWAYS_INLINE void exo_estimator_update_inline(const exo_estimator_t *e, int16_t *x,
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
    *v = exo_sat_add16(*v, hal_mul_q16(r, e->b), INT16_MAX); /* the velocity clamp (hal.h) */
}

/* Load the estimator constants and the ADC calibration (at boot, after the CRC check). */
void exo_control_init(exo_control_t *c, const exo_tables_t *T);

/* The first tick's estimate: x_hat = y (velocities 0, an out-of-window sensor 0), the
 * range check in e.n_bad and e.first_bad as hal_estimate leaves it. */
void exo_estimate_seed(exo_control_t *c, const volatile uint16_t *counts);

/* This tick's estimate from the counts of the complete sequence (sensor order): seeded on
 * the first tick, hal_estimate (an out-of-window sensor is predicted, not corrected) on
 * every later one.  Inline: a call for the test cost the step ~40 cycles. */
static EXO_ALWAYS_INLINE void exo_estimate(exo_control_t *c, const volatile uint16_t *counts) {
    if (c->primed) {
        hal_estimate(&c->e, c->x, counts);
    } else {
        exo_estimate_seed(c, counts);
    }
}
/* No samples this tick (an overrun skipped the sequence): predict every sensor. */
void exo_sensor_predict_all(exo_control_t *c);

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
/* The buffer the step applies. */
static inline exo_gains_t *exo_gains_active(exo_control_t *c) { return c->k ? c->k : &c->gb[0]; }
/* The other one, which the app fills ahead of a switch. */
static inline exo_gains_t *exo_gains_spare(exo_control_t *c) {
    return exo_gains_active(c) == &c->gb[0] ? &c->gb[1] : &c->gb[0];
}
/* Start copying period's gains into g: the rows, the shift, the group sizes; no gain yet
 * (k_loaded = 0, stage 1).  Returns 0 (stage 2, not loaded) for a bad period or a mask with
 * more rows than codegen counted. */
uint8_t exo_gains_begin(exo_gains_t *g, const exo_tables_t *T, uint8_t period);
/* Copy the next row into g and read it back against flash (32 states: ~3 150 cycles with
 * 16-bit gains, ~1 950 with 8-bit, simavr); after the last row, k_loaded = period + 1 if
 * every row read back (stage 2).  Returns 1 once the copy is finished. */
uint8_t exo_gains_load_row(exo_gains_t *g, const exo_tables_t *T);

/* The whole table of period into the active buffer at once (boot, a zeroed exo_control_t);
 * returns 0 (buffer marked unloaded) on a read-back mismatch or a bad period.  ~22 000
 * cycles for 8 x 32 gains: a running app switches through the second buffer instead. */
uint8_t exo_control_load_period(exo_control_t *c, const exo_tables_t *T, uint8_t period);
#endif

/* u = -K^period x_hat on the active rows of `period`, saturated at +-EXO_FORCE_LIMIT; the
 * inactive rows get 0.  Fixed point: loads the period into the active buffer first if it
 * is not the one there (a zeroed exo_control_t loads on first use; the app passes the
 * loaded one). */
void exo_gain_product(exo_control_t *c, const exo_tables_t *T, uint8_t period);

/* Force (LSB) -> PWM duty 0..EXO_PWM_TOP and direction (1 = reverse, negative force), with
 * the map's constants (exo_design.h: duty_gain < 2^16, FORCE_LIMIT * duty_gain + duty_offset
 * < 2^32).  Inline, with the constants cached in exo_control_t by the tick: 8 calls with two
 * flash reads each cost ~130 cycles a channel. */
static EXO_ALWAYS_INLINE uint16_t exo_duty_of_mag(uint16_t gain, uint32_t offset, uint16_t mag) {
    uint32_t d = hal_mul_u16_add(mag, gain, offset);
#if EXO_DUTY_SHIFT >= 16
    /* the high word first: avr-gcc shifts a uint32 by 20 with a 20-pass loop */
    return (uint16_t)((uint16_t)(d >> 16) >> (EXO_DUTY_SHIFT - 16));
#else
    return (uint16_t)(d >> EXO_DUTY_SHIFT);
#endif
}

/* The same for a force the gain product saturated (|u| <= EXO_FORCE_LIMIT): no clamp is
 * needed, the map is monotone and takes full force to exactly EXO_PWM_TOP (codegen;
 * test_core checks both), which saves the step two compares a channel. */
static EXO_ALWAYS_INLINE uint16_t exo_duty_saturated(uint16_t gain, uint32_t offset, int16_t u,
                                                     uint8_t *reverse) {
    *reverse = (uint8_t)(u < 0);
    if (u == 0) {
        return 0; /* no offset for a zero command: the bridge really is off */
    }
    return exo_duty_of_mag(gain, offset, u < 0 ? (uint16_t)(0u - (uint16_t)u) : (uint16_t)u);
}

static EXO_ALWAYS_INLINE uint16_t exo_duty_inline(uint16_t gain, uint32_t offset, int16_t u,
                                                  uint8_t *reverse) {
    *reverse = (uint8_t)(u < 0);
    if (u == 0) {
        return 0;
    }
    uint16_t mag = u < 0 ? (uint16_t)(-(int32_t)u) : (uint16_t)u;
    if (mag > EXO_FORCE_LIMIT) {
        mag = EXO_FORCE_LIMIT;
    }
    const uint16_t duty = exo_duty_of_mag(gain, offset, mag);
    return duty > EXO_PWM_TOP ? (uint16_t)EXO_PWM_TOP : duty;
}

#if EXO_SWITCH_SLEW > 0
#if EXO_SWITCH_SLEW >= EXO_FORCE_LIMIT
#error "EXO_SWITCH_SLEW must be below the force limit (prev +- slew fits int16)"
#endif
/* u[r] clamped to prev[r] +- EXO_SWITCH_SLEW for every ESA; returns how many needed it. */
uint8_t exo_slew_limit(int16_t *u, const int16_t *prev);
#endif

/* Force (LSB) -> PWM duty 0..EXO_PWM_TOP and direction (1 = reverse, negative force). */
uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse);

#endif /* EXO_CORE_CONTROL_H_ */
