/* The control law of one tick: alpha-beta estimator per sensor, u = -K^j x_hat on the active
 * ESAs, per-channel saturation, force -> duty through the force-voltage map.
 * Units are those of the generated exo_design.h (header comment). Portable C. */
#ifndef EXO_CORE_CONTROL_H_
#define EXO_CORE_CONTROL_H_

#include <stdint.h>

#include "hal.h"

typedef struct {
    uint16_t tsv, a, b;     /* unsigned 0.16 mantissas (EXO_EST_Q) */
    int16_t pos_limit, vel_limit;
} exo_estimator_t;

typedef struct {
    int16_t x[EXO_NX]; /* x_hat: EXO_NMASS positions, then EXO_NMASS velocities */
    int16_t u[EXO_NU]; /* force per ESA after saturation (0 for inactive ESAs) */
    uint8_t primed;    /* 0 until the first measurement seeded the positions */
    uint8_t n_bad;     /* sensors of this tick outside the ADC window */
    uint16_t first_bad; /* the first of them, 0xFFFF if none */
    exo_estimator_t e; /* constants, loaded from the tables at boot */
    uint16_t adc_lo, adc_hi;
    int16_t adc_zero;
} exo_control_t;

void exo_estimator_load(exo_estimator_t *e, const exo_tables_t *T);

/* One sensor's alpha-beta update; y in position LSB. valid = 0 predicts only. */
void exo_estimator_update(const exo_estimator_t *e, int16_t *x, int16_t *v, int16_t y,
                          uint8_t valid);

/* ADC count -> position LSB relative to the calibrated zero. */
int16_t exo_count_to_y(uint16_t count, int16_t zero);

#if defined(__GNUC__)
#define EXO_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define EXO_ALWAYS_INLINE inline
#endif

/* Round-to-nearest arithmetic right shift (gcc and avr-gcc shift signed values
 * arithmetically; the build is gcc-only, see docs/firmware.md).  Whole bytes first: on the
 * AVR a shift by 8 or 16 is a register move, any other count a loop of 5 cycles a bit. */
static EXO_ALWAYS_INLINE int32_t exo_rshift_round(int32_t v, uint8_t q) {
    if (q == 0) {
        return v;
    }
    v += (int32_t)1 << (q - 1u);
    if (q >= 16u) {
        v >>= 16;
        q = (uint8_t)(q - 16u);
    }
    if (q >= 8u) {
        v >>= 8;
        q = (uint8_t)(q - 8u);
    }
    return v >> q;
}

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

static EXO_ALWAYS_INLINE int16_t exo_clamp16(int32_t v, int16_t lim) {
    return v > lim ? lim : (v < -lim ? (int16_t)-lim : (int16_t)v);
}

/* Load the estimator constants and the ADC calibration (at boot, after the CRC check). */
void exo_control_init(exo_control_t *c, const exo_tables_t *T);

/* Sensor i's count of this tick, for i = 0 .. EXO_NMASS-1 in order: range check, then the
 * alpha-beta update (an out-of-window sensor is predicted, not corrected; the first tick
 * seeds x_hat = y).  The back end calls it as each sample arrives: on the AVR from the ADC
 * interrupt, in the idle end of the previous period, so the estimate is ready at the tick;
 * in SIL at the tick, before exo_app_tick. */
void exo_sensor_sample(exo_control_t *c, uint8_t i, uint16_t count);
/* No samples this tick (an overrun skipped the sequence): predict every sensor. */
void exo_sensor_predict_all(exo_control_t *c);

/* u = -K^period x_hat on the active rows, saturated.  Returns the number of sensors of this
 * tick outside the ADC window (*first_bad the first, 0xFFFF if none). */
uint8_t exo_control_step(exo_control_t *c, const exo_tables_t *T, uint8_t period,
                         uint16_t *first_bad);

/* u = -K^period x_hat on the active rows of `period`, saturated at +-EXO_FORCE_LIMIT; the
 * inactive rows get 0. */
void exo_gain_product(exo_control_t *c, const exo_tables_t *T, uint8_t period);

/* Force (LSB) -> PWM duty 0..EXO_PWM_TOP and direction (1 = reverse, negative force). */
uint16_t exo_force_to_duty(int16_t u, const exo_tables_t *T, uint8_t *reverse);

#endif /* EXO_CORE_CONTROL_H_ */
