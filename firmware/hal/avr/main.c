/* AVR entry point: boot, then one exo_app_tick per Timer1 tick (the estimator inside it);
 * the idle time frames the telemetry, checks the received frames for the next tick, and
 * scans the painted stack. */
#include <avr/io.h>
#include <util/atomic.h>

#include "app.h"
#include "hal.h"
#include "hal_avr.h"

#if defined(EXO_PIL)
/* PIL builds only: tells simavr the part and clock when it loads the ELF. */
#include <avr/avr_mcu_section.h> /* simavr's, via -idirafter in the Makefile */
AVR_MCU(F_CPU, "atmega2560");
AVR_MCU_VOLTAGES(5000, 5000, 5000);
#endif

/* Cycles from the tick to the end of the control step (outputs written, telemetry marked
 * due; Timer1 counts at F_CPU / 8, so 8-cycle resolution), for PIL and the bench: the last
 * step and the largest since boot.  The telemetry frame after it is idle-time work. */
volatile uint16_t exo_step_cycles_last;
volatile uint16_t exo_step_cycles_max;

int main(void) {
    hal_init();
    exo_app_boot(hal_reset_cause());
    hal_start();
    for (;;) {
        uint8_t n;
        while ((n = hal_avr_ticks_pending) == 0) {
#if defined(EXO_CAN)
            hal_can_poll();
#endif
            exo_app_poll(); /* frames received since the last tick, for the next one */
            hal_avr_stack_scan_step();
        }
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            n = hal_avr_ticks_pending;
            hal_avr_ticks_pending = 0;
            if (hal_avr_late) {
                hal_avr_late = 0;
                n = (uint8_t)(n < 2u ? 2u : n); /* the last step overran its samples */
            }
        }
        hal_avr_reading = 1;
        hal_avr_uart_tx_hold(1);
        exo_app_tick(n);
        uint16_t c;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { c = TCNT1; }
        hal_avr_uart_tx_hold(0);
        c = (uint16_t)(c * 8u);
        exo_step_cycles_last = c;
        if (c > exo_step_cycles_max) {
            exo_step_cycles_max = c;
        }
        exo_app_background();
    }
}
