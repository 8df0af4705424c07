/* What the AVR back end's main loop needs besides hal.h. */
#ifndef HAL_AVR_H_
#define HAL_AVR_H_

#include <stdint.h>

#define HAL_AVR_STACK_PAINT 0xC5u

extern uint8_t _end; /* end of .bss, from the linker */
extern volatile uint8_t hal_avr_ticks_pending;
/* Set by main before the control step, cleared by hal_sensors_release at its end; the
 * sampling ISR finding it still set skips the sequence and sets hal_avr_late: main reports
 * that as an overrun. */
extern volatile uint8_t hal_avr_reading;
extern volatile uint8_t hal_avr_late;
/* Bytes between the end of .bss and the deepest stack use seen so far (0 until the first
 * scan completes).  PIL harnesses read this symbol, or scan the painted RAM themselves. */
extern uint16_t hal_avr_stack_free;
void hal_avr_stack_scan_step(void);
/* 1: hold the UART transmitter's interrupt (for the control step); 0: resume it. */
void hal_avr_uart_tx_hold(uint8_t hold);
void hal_avr_can_init(void);

#endif /* HAL_AVR_H_ */
