/* The control step's bridge update of the AVR back end, inline (hal.h: hal_pwm_set): with a
 * constant channel the pin map folds into direct register accesses (SBI/CBI on the low
 * ports), and the step writes each duty as it converts it, with no array between the two
 * and no call: ~20 cycles a channel instead of ~70 through the pointer tables, and ~15 a
 * channel fewer than converting into an array for one call that wrote them all. */
#ifndef HAL_PWM_H_
#define HAL_PWM_H_

#include <avr/io.h>
#include <stdint.h>

/* The pin map's entry i (exo_design.h), i a constant: a compound literal folds. */
#define HAL_PWM_TIMER(i) (((const uint8_t[])EXO_PWM_TIMERS)[i])
#define HAL_PWM_CHANNEL(i) (((const char[])EXO_PWM_CHANNELS)[i])
#define HAL_DIR_PORT(i) (((const char[])EXO_DIR_PORTS)[i])
#define HAL_DIR_BIT(i) (((const uint8_t[])EXO_DIR_BITS)[i])

/* Inline: with a constant port the switch folds to the address. */
static inline __attribute__((always_inline)) volatile uint8_t *hal_avr_port(char port) {
    switch (port) {
    case 'A': return &PORTA;
    case 'B': return &PORTB;
    case 'C': return &PORTC;
    case 'D': return &PORTD;
    case 'E': return &PORTE;
    case 'F': return &PORTF;
    case 'G': return &PORTG;
    case 'H': return &PORTH;
    case 'J': return &PORTJ;
    case 'K': return &PORTK;
    default: return &PORTL;
    }
}

static inline __attribute__((always_inline)) volatile uint16_t *hal_avr_ocr(uint8_t timer,
                                                                           char ch) {
    if (timer == 3u) {
        return ch == 'A' ? &OCR3A : (ch == 'B' ? &OCR3B : &OCR3C);
    }
    if (timer == 4u) {
        return ch == 'A' ? &OCR4A : (ch == 'B' ? &OCR4B : &OCR4C);
    }
    return ch == 'A' ? &OCR5A : (ch == 'B' ? &OCR5B : &OCR5C);
}

#if EXO_NU > 9
#error "more bridges than the Mega's nine 16-bit PWM outputs"
#endif
static inline __attribute__((always_inline)) void hal_pwm_set(uint8_t i, uint16_t duty,
                                                              uint8_t reverse) {
    volatile uint8_t *dp = hal_avr_port(HAL_DIR_PORT(i));
    const uint8_t dm = (uint8_t)_BV(HAL_DIR_BIT(i));
    volatile uint16_t *o = hal_avr_ocr(HAL_PWM_TIMER(i), HAL_PWM_CHANNEL(i));
    volatile uint8_t *tc =
        HAL_PWM_TIMER(i) == 3u ? &TCCR3A : (HAL_PWM_TIMER(i) == 4u ? &TCCR4A : &TCCR5A);
    const uint8_t com = (uint8_t)_BV(7 - 2 * (HAL_PWM_CHANNEL(i) - 'A'));
    if (reverse) {
        *dp |= dm;
    } else {
        *dp &= (uint8_t)~dm;
    }
    if (duty == 0) {
        *tc &= (uint8_t)~com;
        *o = 0;
    } else {
        *o = duty; /* <= EXO_PWM_TOP: hal_pwm_set's contract */
        *tc |= com;
    }
}

#endif /* HAL_PWM_H_ */
