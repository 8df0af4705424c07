/* The firmware's hardware abstraction: everything the portable core (firmware/core/) may ask
 * of the board.  Two back ends implement it with the same file names: hal/avr/ (ATmega2560
 * registers and ISRs) and hal/sil/ (plain state driven in lockstep by a harness, no clock).
 * Exactly one is compiled, chosen by hal_config.h. */
#ifndef HAL_H_
#define HAL_H_

#include <stddef.h>
#include <stdint.h>

#include "hal_config.h"
#include "exo_design.h"

/* Reset causes, as in the info frame: bit0 power-on, bit1 external, bit2 brown-out,
 * bit3 watchdog (the ATmega2560's MCUSR layout). */
#define HAL_RESET_POWER_ON 0x01u
#define HAL_RESET_EXTERNAL 0x02u
#define HAL_RESET_BROWN_OUT 0x04u
#define HAL_RESET_WATCHDOG 0x08u

void hal_init(void);
uint8_t hal_reset_cause(void);

/* Clock: microseconds since boot (wraps), latched at each control tick by the back end. */
uint32_t hal_micros(void);

/* Start the control tick and the sensor sampling; called once, after the boot. */
void hal_start(void);

/* Position sensors.  The back end samples every sensor on its own, timed by the hardware so
 * that the sampling instants do not move with the main loop, and hands each 10-bit count to
 * the core's exo_sensor_sample_isr (below) in sensor order, which only stores it; the
 * control step runs the estimator on the complete sequence (AVR: the samples come from the
 * ADC interrupt in the idle end of the previous period; SIL: right before the tick).
 * hal_sensors_wait returns once this tick's sensors are all in (0: the sequence was skipped
 * because the previous step still held the estimate, an overrun); hal_sensors_release says
 * the tick is done with the estimate. */
uint8_t hal_sensors_wait(void);
void hal_sensors_release(void);
/* Provided by the core (state in core/app.c), called by the back end.  Inline: called from
 * the ADC interrupt, a call would make the handler save every call-clobbered register
 * (~140 cycles a sample instead of ~60). */
extern volatile uint16_t exo_sensor_counts[EXO_NMASS];
extern volatile uint8_t exo_sensors_pending; /* a complete sequence awaits the estimator */
static inline void exo_sensor_sample_isr(uint8_t sensor, uint16_t count) {
    if (sensor < EXO_NMASS) {
        exo_sensor_counts[sensor] = count;
        if (sensor == EXO_NMASS - 1u) {
            exo_sensors_pending = 1;
        }
    }
}

/* The alpha-beta estimator's constants (the core loads them at boot, exo_estimator_load) and
 * the range check's result of the last hal_estimate.  The velocity's clamp is INT16_MAX, the
 * limit the quantiser gives every design (codegen refuses another one): so the AVR
 * assembly clamps it with the overflow test alone, and has no register left for a limit
 * anyway. */
typedef struct {
    uint16_t tsv, a, b;         /* unsigned 0.16 mantissas (EXO_EST_Q) */
    int16_t pos_limit;
    int16_t neg_pos_limit;      /* -pos_limit */
    uint16_t adc_lo, adc_hi;    /* the window of valid counts */
    int16_t adc_zero;           /* y = count * 2^EXO_POS_SHIFT - adc_zero, modulo 2^16 */
    uint8_t n_bad;              /* sensors of the last sequence outside the window */
    uint16_t first_bad;         /* the first of them, 0xFFFF if none */
} hal_est_t;

/* One tick of every sensor's estimate, x = EXO_NMASS positions then EXO_NMASS velocities,
 * from the counts of the sequence, for an estimate that was seeded (the core seeds it on the
 * first tick).  Per sensor i: the range check of counts[i] against [adc_lo, adc_hi] (an
 * out-of-window sensor is counted in n_bad, the first one in first_bad, and only predicted),
 * y = counts[i] * 2^EXO_POS_SHIFT - adc_zero (modulo 2^16), then
 *   p = sat(x + mul_q16(v, tsv), pos_limit)     (predict)
 *   r = sat(y - p, INT16_MAX)                    (innovation)
 *   x = sat(p + mul_q16(r, a), pos_limit),  v = sat(v + mul_q16(r, b), INT16_MAX)
 * with mul_q16(s, k) = floor((s * k + 2^15) / 2^16) and sat(a + b, lim) the sum clamped to
 * [-lim, lim], +-lim with the sign of a if it overflows int16.  In the back end because it is
 * the step's largest cost after the gain product: assembly on the AVR (compiled C spent
 * ~280 cycles a sensor), the portable reference in SIL, the same bits. */
void hal_estimate(hal_est_t *e, int16_t *x, const volatile uint16_t *counts);

/* H-bridges: duty 0..EXO_PWM_TOP, reverse = direction pin level, and the common enable. */
void hal_pwm_write(uint8_t channel, uint16_t duty, uint8_t reverse);
/* The control step's update of one bridge: static inline in the back end's hal_pwm.h,
 * channel a constant, duty 0..EXO_PWM_TOP (which the caller guarantees: the AVR back end
 * writes it unchecked).
 *   static inline void hal_pwm_set(uint8_t channel, uint16_t duty, uint8_t reverse); */
void hal_enable_write(uint8_t on);
/* The safe state: every duty 0, every direction low, enable low. */
void hal_outputs_off(void);

/* UART to the host.  hal_uart_write queues all n bytes or none (returns 0 when the TX ring
 * lacks room, so a frame is never torn); hal_uart_read takes what has arrived. */
uint16_t hal_uart_write(const uint8_t *buf, uint16_t n);
uint16_t hal_uart_read(uint8_t *buf, uint16_t max);
/* Non-zero once if received bytes were dropped because the RX ring was full. */
uint8_t hal_uart_rx_overflow(void);

void hal_watchdog_kick(void);

/* CAN (only with EXO_CAN): a queue of outgoing CAN 2.0A frames in front of the controller.
 * hal_can_write must only be called after hal_can_tx_free said there is room. */
uint8_t hal_can_tx_free(void);
void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc);
/* 1 if a received frame was taken (standard ids only). */
uint8_t hal_can_read(uint16_t *id, uint8_t *data, uint8_t *dlc);
/* Move frames between the controller and the queues; called in idle time. */
void hal_can_poll(void);

/* Flash tables: the generated exo_tables, read only through the accessors of the back end's
 * hal_flash.h (static inline: hal_flash_u8/i16/u16/u32/i32/f32), PROGMEM reads on AVR, a
 * RAM copy in SIL so that the harness can corrupt it. */
const exo_tables_t *hal_tables(void);
#include "hal_flash.h"
#include "hal_pwm.h"

#endif /* HAL_H_ */
