/* Code that runs before main(): in its own file because a naked function cannot be
 * compiled with -fstack-usage (the Makefile leaves the flag off for this file only; it uses
 * no stack frame). */
#include <avr/io.h>
#include <avr/wdt.h>

#include "hal_avr.h"

uint8_t hal_avr_reset_cause_saved __attribute__((section(".noinit")));

/* Runs before .data/.bss are initialised, with the stack pointer set: keep the reset cause
 * (MCUSR must be cleared or the watchdog keeps resetting), stop a running watchdog, and
 * paint the free RAM so that the stack's high-water mark can be measured. */
void exo_init3(void) __attribute__((naked, used, section(".init3")));
void exo_init3(void) {
    hal_avr_reset_cause_saved = MCUSR;
    MCUSR = 0;
    wdt_disable();
    uint8_t *p = &_end;
    uint8_t *top = (uint8_t *)SP - 8u;
    while (p < top) {
        *p++ = HAL_AVR_STACK_PAINT;
    }
}

