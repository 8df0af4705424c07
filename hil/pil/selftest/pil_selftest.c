/*
 * Self-test firmware for the PIL harness: exercises, on the real ATmega2560 peripherals,
 * everything the harness must serve or observe, with the same resources as the exomuscle
 * firmware (issue 3):
 *
 *   - Timer1 CTC at 500 Hz: the control tick;
 *   - 16 ADC channels converted one after the other by the ADC interrupt (MUX5 for 8-15);
 *   - fast PWM (mode 14, ICR TOP) at 20 kHz on timers 3/4/5, Arduino pins 5,2,3,6,7,8,46,45,
 *     direction pins 22-29 (PORTA), enable pin 30 (PC7);
 *   - UART0 at 1 Mbaud (U2X) sending one line per tick;
 *   - a painted stack, and EICRA/EICRB in edge mode (simavr polls level-sensed inputs).
 *
 * Its control step is a loopback that the harness test can check exactly:
 *   duty_i = adc[i] * 25 / 32 (0..799 = TOP) on ESA i, direction_i = adc[8 + i] >= 512,
 * followed by an 8x32 int16 multiply-accumulate (the size of the exomuscle gain product) so
 * the step's cycle count has a known lower bound (bench/firmware_cycles.py).
 */
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/sleep.h>
#include <stdint.h>

#include <avr/avr_mcu_section.h>
AVR_MCU(F_CPU, "atmega2560");

#define PWM_TOP 799u /* 16 MHz / (799 + 1) = 20 kHz */
#define N_ADC 16
#define NU 8
#define NX 32
#define PAINT 0xC5

static volatile uint16_t adc_raw[N_ADC];
static volatile uint8_t adc_next;
static volatile uint8_t tick_flag;
static uint16_t adc_copy[N_ADC];
static uint32_t ticks;
volatile int32_t pil_acc[NU]; /* kept so the product is not optimised away */

/* A gain-sized table in flash, read like the generated exo_design.h tables. */
static const int16_t K[NU][NX] PROGMEM = {
#define ROW(r) {r+1, r+2, r+3, r+4, r+5, r+6, r+7, r+8, r+9, r+10, r+11, r+12, r+13, r+14, \
                r+15, r+16, -r-1, -r-2, -r-3, -r-4, -r-5, -r-6, -r-7, -r-8, -r-9, -r-10,    \
                -r-11, -r-12, -r-13, -r-14, -r-15, -r-16}
    ROW(0), ROW(1), ROW(2), ROW(3), ROW(4), ROW(5), ROW(6), ROW(7)
#undef ROW
};

extern uint8_t __heap_start;
/* Paint from the end of .bss to the stack pointer before main: the harness reads the first
 * byte that lost the paint at the end of the run. */
void paint_stack(void) __attribute__((naked, used, section(".init1")));
void paint_stack(void)
{
    uint8_t *p = &__heap_start;
    while (p < (uint8_t *)SP)
        *p++ = PAINT;
}

static void adc_select(uint8_t ch)
{
    ADMUX = (uint8_t)(_BV(REFS0) | (ch & 7));
    if (ch & 8)
        ADCSRB |= _BV(MUX5);
    else
        ADCSRB &= (uint8_t)~_BV(MUX5);
}

ISR(ADC_vect)
{
    uint8_t ch = adc_next;
    adc_raw[ch] = ADC;
    if (++ch < N_ADC) {
        adc_next = ch;
        adc_select(ch);
        ADCSRA |= _BV(ADSC);
    }
}

ISR(TIMER1_COMPA_vect) { tick_flag = 1; }

static void uart_put(uint8_t c)
{
    while (!(UCSR0A & _BV(UDRE0))) {
    }
    UDR0 = c;
}

static void uart_hex16(uint16_t v)
{
    static const char hex[] = "0123456789abcdef";
    for (int8_t s = 12; s >= 0; s -= 4)
        uart_put((uint8_t)hex[(v >> s) & 0xF]);
}

static volatile uint16_t *const OCR[NU] = {&OCR3A, &OCR3B, &OCR3C, &OCR4A,
                                          &OCR4B, &OCR4C, &OCR5A, &OCR5B};

void control_step(void) __attribute__((noinline));
void control_step(void)
{
    cli();
    for (uint8_t i = 0; i < N_ADC; i++)
        adc_copy[i] = adc_raw[i];
    sei();
    uint8_t dir = 0;
    for (uint8_t i = 0; i < NU; i++) {
        *OCR[i] = (uint16_t)(((uint32_t)adc_copy[i] * 25u) >> 5);
        if (adc_copy[NU + i] >= 512)
            dir |= (uint8_t)(1u << i);
    }
    PORTA = dir;
    PORTC |= _BV(PC7);
    /* Next sweep, sampled while the rest of the step runs (overlapped, as in the firmware). */
    adc_next = 0;
    adc_select(0);
    ADCSRA |= _BV(ADSC);
    for (uint8_t r = 0; r < NU; r++) {
        int32_t acc = 0;
        for (uint8_t c = 0; c < NX; c++)
            acc += (int32_t)(int16_t)pgm_read_word(&K[r][c]) * (int16_t)adc_copy[c & 15];
        pil_acc[r] = acc;
    }
    ticks++;
}

int main(void)
{
    EICRA = 0xAA; /* falling edge: simavr polls level-sensed inputs every cycle */
    EICRB = 0xAA;

    DDRA = 0xFF;
    DDRC |= _BV(PC7);
    DDRE |= _BV(PE3) | _BV(PE4) | _BV(PE5);
    DDRH |= _BV(PH3) | _BV(PH4) | _BV(PH5);
    DDRL |= _BV(PL3) | _BV(PL4);
    /* Mode 14 fast PWM, TOP = ICRn, non-inverting on A/B/C, no prescaler. */
    TCCR3A = _BV(COM3A1) | _BV(COM3B1) | _BV(COM3C1) | _BV(WGM31);
    TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS30);
    ICR3 = PWM_TOP;
    TCCR4A = _BV(COM4A1) | _BV(COM4B1) | _BV(COM4C1) | _BV(WGM41);
    TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40);
    ICR4 = PWM_TOP;
    TCCR5A = _BV(COM5A1) | _BV(COM5B1) | _BV(WGM51);
    TCCR5B = _BV(WGM53) | _BV(WGM52) | _BV(CS50);
    ICR5 = PWM_TOP;

    /* Control tick: CTC, prescaler 8, 16 MHz / 8 / 4000 = 500 Hz. */
    OCR1A = 3999;
    TCCR1B = _BV(WGM12) | _BV(CS11);
    TIMSK1 = _BV(OCIE1A);

    ADCSRA = _BV(ADEN) | _BV(ADIE) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0); /* 125 kHz */
    adc_select(0);
    ADCSRA |= _BV(ADSC);

    UCSR0A = _BV(U2X0);
    UBRR0 = 1; /* 1 Mbaud exact */
    UCSR0B = _BV(TXEN0);

    set_sleep_mode(SLEEP_MODE_IDLE);
    sei();
    for (;;) {
        while (!tick_flag)
            sleep_mode();
        tick_flag = 0;
        control_step();
        uart_put('T');
        uart_hex16((uint16_t)ticks);
        uart_put(' ');
        uart_hex16(adc_copy[15]);
        uart_put('\n');
    }
}
