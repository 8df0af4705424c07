/* The SIL library's interface (build/sil/libexo_sil.so, `make sil`): the firmware core plus
 * the SIL HAL, stepped by a harness in lockstep.  There is no wall clock: time advances by
 * exactly one control period per sil_tick().
 *
 * One tick as the harness sees it:
 *     sil_set_adc(counts)      what the sensors read at this tick (plant state at t_k)
 *     sil_tick()               timer ISR + main-loop work of tick k; clock += 1/rate
 *     sil_get_outputs(...)     the duty/direction/enable applied from t_k until t_k+1
 *     sil_uart_read(...)       frames the firmware sent during tick k
 *
 * Units: ADC counts 0..1023 (10 bit); duty 0..sil_pwm_top(), the H-bridge applies
 * V = duty / TOP * supply_voltage_V with the sign given by dir (dir = 1: reverse, i.e. a
 * negative force); enable 0 means every bridge is off whatever duty says.
 * x_hat and u in the units of exo_design.h (position LSB, velocity LSB, force LSB; the info
 * frame carries their sizes).  Not thread-safe; one instance per process. */
#ifndef SIL_API_H_
#define SIL_API_H_

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#if defined(__GNUC__)
#define SIL_EXPORT __attribute__((visibility("default")))
#else
#define SIL_EXPORT
#endif

#define SIL_RESET_POWER_ON 1u
#define SIL_RESET_WATCHDOG 8u

/* Boot with the given reset cause (bits as in the info frame): clears every HAL state,
 * applies pending table corruptions, checks the table CRC, sends the info frame. */
SIL_EXPORT void sil_reset(uint8_t reset_cause);
/* What the 16 ADC channels read at the next tick (indexed by ADC channel, not by sensor;
 * the pin map in exo_design.h says which sensor is on which channel). */
SIL_EXPORT void sil_set_adc(const uint16_t counts[16]);
/* One control period. */
SIL_EXPORT void sil_tick(void);
/* Outputs per ESA: duty counts 0..TOP, direction pin level, and the common enable. */
SIL_EXPORT void sil_get_outputs(int16_t duty[8], uint8_t dir[8], uint8_t *enable);
SIL_EXPORT uint16_t sil_pwm_top(void);
/* Bytes the firmware transmitted since the last read (at most max; the rest stays). */
SIL_EXPORT size_t sil_uart_read(uint8_t *buf, size_t max);
/* Bytes arriving on the firmware's RX; consumed at the next tick (bytes beyond the RX
 * ring's capacity are dropped and reported as rx_overflow, as on the board). */
SIL_EXPORT void sil_uart_write(const uint8_t *buf, size_t n);
SIL_EXPORT uint32_t sil_micros(void);
/* Flips bit 0 of byte byte_index (modulo the table size) of the SIL copy of exo_tables;
 * takes effect at the next sil_reset, which then reports a table_crc fault. */
SIL_EXPORT void sil_corrupt_table(uint16_t byte_index);
/* x_hat[NX], u[NU] (NX, NU of the design: sil_dims), latched fault bits, period in use,
 * telemetry flags. Any pointer may be NULL. */
SIL_EXPORT void sil_get_state(int16_t *x_hat, int16_t *u, uint16_t *fault, uint8_t *period,
                              uint8_t *flags);

/* Additions beyond the first interface. */
/* nx, nu, number of periods, control rate in Hz. */
SIL_EXPORT void sil_dims(uint8_t *nx, uint8_t *nu, uint8_t *n_periods, uint16_t *rate_hz);
/* Receiver drop counters: bad COBS, bad CRC, bad version, unknown type, bad length,
 * overlong, TX frames dropped. */
SIL_EXPORT void sil_get_counters(uint16_t counters[7]);
/* The next sil_tick behaves as if `missed` control ticks were lost (an overrun). */
SIL_EXPORT void sil_inject_overrun(uint8_t missed);

/* CAN (designs with firmware.can = true; otherwise nothing is ever sent, and frames
 * written are ignored): CAN 2.0A frames the firmware queued since the last read, oldest
 * first (1 if one was taken), and frames arriving on its bus (1 if queued; the RX queue
 * holds 31).  Segment drops: broken or foreign command messages. */
SIL_EXPORT int sil_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc);
SIL_EXPORT int sil_can_write(uint16_t id, const uint8_t *data, uint8_t dlc);
SIL_EXPORT uint16_t sil_can_segment_drops(void);

#ifdef __cplusplus
}
#endif

#endif /* SIL_API_H_ */
