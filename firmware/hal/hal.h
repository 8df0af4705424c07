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
 * the core's exo_sensor_sample_isr (below) in sensor order, which only stores it; the core
 * runs the estimator on a complete sequence in exo_app_estimate.  AVR: the samples come from
 * the ADC interrupt in the idle end of the previous period and the main loop estimates them
 * while it waits for the tick, so that the estimate is ready at the tick; SIL: at the tick.  hal_sensors_wait returns once this tick's sensors are all in (0: the sequence
 * was skipped because the previous step still held the estimate, an overrun);
 * hal_sensors_release says the tick is done with the estimate. */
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

/* H-bridges: duty 0..EXO_PWM_TOP, reverse = direction pin level, and the common enable. */
void hal_pwm_write(uint8_t channel, uint16_t duty, uint8_t reverse);
/* Every bridge at once, the control step's update: duty[i] (0..EXO_PWM_TOP, which the
 * caller guarantees: the AVR back end writes it unchecked, 8 compares fewer in the step)
 * for channel i, bit i of reverse its direction pin. */
void hal_pwm_write_all(const uint16_t *duty, uint16_t reverse);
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

#endif /* HAL_H_ */
