/* AVR back end of the HAL for the ATmega2560 at 16 MHz (Arduino Mega 2560).
 *
 * Timer1 CTC: the control tick (compare A).  Compare B fires ADC_LEAD counts earlier and
 *   starts the sensor sequence, so that the conversions run in the idle end of the previous
 *   period and the counts are all in when the tick comes.
 * ADC: one conversion per sensor at 500 kHz (prescaler 32, 13 ADC clocks = 26 us); the ADC
 *   ISR passes each count to the core (exo_sensor_sample_isr, which stores it for the
 *   estimator that the step runs) and then starts the next conversion, so the ISR never
 *   re-enters; it runs with interrupts enabled (ISR_NOBLOCK) so that the UART keeps its
 *   latency.  16 sensors take ~0.5 ms.
 * Timers 3/4/5: fast PWM, TOP in ICRn (EXO_PWM_TOP), prescaler 1; a channel at duty 0 has its
 *   compare output disconnected, so the pin is held low (no 1-clock spike per period).
 * USART0: U2X, interrupt-driven rings (single writer, single reader, power-of-two sizes).
 * Watchdog: 60 ms, kicked once per tick.  Reset cause: MCUSR, read and cleared in .init3. */
#include "hal.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/pgmspace.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "hal_avr.h"

#define TX_SIZE 256u
#define RX_SIZE 128u
#define ADC_PRESCALER_BITS (_BV(ADPS2) | _BV(ADPS0)) /* /32 */

#if (EXO_TIMER1_OCR) > 65535u
#error "control rate too low for Timer1 at /8"
#endif
/* How long before the tick the sensor sequence starts, in Timer1 counts (F_CPU/8).  Per
 * sensor: one conversion (13 ADC clocks of 32 cycles) and the ADC ISR storing the count
 * (~100 cycles measured) with the UART interrupts that may nest in it, 400 cycles for the
 * two, so that the sequence is complete at the tick and the step, which runs the estimator
 * on it, never waits for it; no longer than that, so that the samples are as fresh as the
 * sequence allows. */
#define ADC_LEAD ((EXO_NMASS * (13u * 32u + 400u)) / 8u)
#if ADC_LEAD + 500u > (EXO_TIMER1_OCR)
#error "the 16-sensor sequence (~0.8 ms) leaves no time for the step at this control rate"
#endif

extern uint8_t hal_avr_reset_cause_saved;

volatile uint8_t hal_avr_ticks_pending;
static volatile uint32_t micros_at_tick;

static const uint8_t adc_channel[EXO_NMASS] = EXO_ADC_CHANNELS;
static volatile uint8_t adc_done;    /* sensors handed to the core in this sequence */
static volatile uint8_t adc_skipped; /* this tick's sequence was not started (overrun) */

static uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail; /* uint8 indices wrap at 256 = TX_SIZE */
static uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t rx_overflow;

/* The pin map (exo_design.h), for the set-up and hal_pwm_write (the step's hal_pwm_set,
 * hal_pwm.h, reads it with constant indices instead). */
static const uint8_t pwm_timer[EXO_NU] = EXO_PWM_TIMERS;
static const char pwm_chan[EXO_NU] = EXO_PWM_CHANNELS;
static const char dir_port_name[EXO_NU] = EXO_DIR_PORTS;
static const uint8_t dir_bit[EXO_NU] = EXO_DIR_BITS;

static volatile uint16_t *ocr[EXO_NU];
static volatile uint8_t *tccra[EXO_NU];
static uint8_t com_bit[EXO_NU];
static volatile uint8_t *dir_port[EXO_NU];
static uint8_t dir_mask[EXO_NU];

/* DDRx sits one address below PORTx on every port of the ATmega2560. */
static void make_output(volatile uint8_t *port, uint8_t mask) {
    *port &= (uint8_t)~mask;
    *(port - 1) |= mask;
}

static void pwm_channel_init(uint8_t i, uint8_t timer, char ch) {
    static volatile uint16_t *const ocr_of[3][3] = {
        {&OCR3A, &OCR3B, &OCR3C}, {&OCR4A, &OCR4B, &OCR4C}, {&OCR5A, &OCR5B, &OCR5C}};
    static volatile uint8_t *const tccra_of[3] = {&TCCR3A, &TCCR4A, &TCCR5A};
    uint8_t t = (uint8_t)(timer - 3u);
    uint8_t c = (uint8_t)(ch - 'A');
    ocr[i] = ocr_of[t][c];
    tccra[i] = tccra_of[t];
    com_bit[i] = (uint8_t)_BV(7 - 2 * c); /* COMnA1, COMnB1, COMnC1 */
    *ocr[i] = 0;
}

static void timers_pwm_init(void) {
    /* mode 14: fast PWM, TOP = ICRn; outputs connected per channel in hal_pwm_write */
#if EXO_PWM_TIMER_SET & 0x08u
    TCCR3A = _BV(WGM31);
    ICR3 = EXO_PWM_TOP;
    TCCR3B = _BV(WGM33) | _BV(WGM32) | _BV(CS30);
#endif
#if EXO_PWM_TIMER_SET & 0x10u
    TCCR4A = _BV(WGM41);
    ICR4 = EXO_PWM_TOP;
    TCCR4B = _BV(WGM43) | _BV(WGM42) | _BV(CS40);
#endif
#if EXO_PWM_TIMER_SET & 0x20u
    TCCR5A = _BV(WGM51);
    ICR5 = EXO_PWM_TOP;
    TCCR5B = _BV(WGM53) | _BV(WGM52) | _BV(CS50);
#endif
    static const char ports[EXO_NU] = EXO_PWM_PORTS;
    static const uint8_t bits[EXO_NU] = EXO_PWM_BITS;
    for (uint8_t i = 0; i < EXO_NU; i++) {
        pwm_channel_init(i, pwm_timer[i], pwm_chan[i]);
        make_output(hal_avr_port(ports[i]), (uint8_t)_BV(bits[i]));
        dir_port[i] = hal_avr_port(dir_port_name[i]);
        dir_mask[i] = (uint8_t)_BV(dir_bit[i]);
        make_output(dir_port[i], dir_mask[i]);
    }
#if defined(EXO_HAS_ENABLE)
    make_output(hal_avr_port(EXO_ENABLE_PORT), (uint8_t)_BV(EXO_ENABLE_BIT));
#endif
}

static void adc_init(void) {
    ADMUX = _BV(REFS0); /* AVcc reference */
    ADCSRA = _BV(ADEN) | _BV(ADIE) | ADC_PRESCALER_BITS;
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        uint8_t c = adc_channel[i];
        if (c < 8u) {
            DIDR0 |= (uint8_t)_BV(c);
        } else {
            DIDR2 |= (uint8_t)_BV(c - 8u);
        }
    }
}

static inline void adc_select_and_start(uint8_t c) {
    ADMUX = (uint8_t)(_BV(REFS0) | (c & 7u));
    if (c & 8u) {
        ADCSRB |= _BV(MUX5);
    } else {
        ADCSRB &= (uint8_t)~_BV(MUX5);
    }
    ADCSRA |= _BV(ADSC);
}

void hal_init(void) {
    cli();
    /* No external interrupt is used; edge sense keeps simavr from polling levels (~4x
     * slower PIL) and is harmless on the board. */
    EIMSK = 0;
    EICRA = 0xAAu;
    EICRB = 0xAAu;
    timers_pwm_init();
    hal_outputs_off();
    adc_init();
    UBRR0 = EXO_UBRR;
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS11); /* CTC, /8 */
    OCR1A = EXO_TIMER1_OCR;
    OCR1B = EXO_TIMER1_OCR - ADC_LEAD;
    TCNT1 = 0;
#if defined(EXO_CAN)
    hal_avr_can_init();
#endif
    wdt_enable(WDTO_60MS);
    sei();
}

void hal_start(void) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        TCNT1 = 0;
        TIFR1 = _BV(OCF1A) | _BV(OCF1B);
        TIMSK1 = _BV(OCIE1A) | _BV(OCIE1B);
    }
}

uint8_t hal_reset_cause(void) { return (uint8_t)(hal_avr_reset_cause_saved & 0x0Fu); }

ISR(TIMER1_COMPA_vect) {
    micros_at_tick += EXO_TICK_US;
    hal_avr_ticks_pending++;
}

volatile uint8_t hal_avr_reading;
volatile uint8_t hal_avr_late;

ISR(TIMER1_COMPB_vect) {
    /* a step still holding the estimate: skip this sequence rather than change the estimate
     * under it; the step is reported as an overrun */
    if (hal_avr_reading) {
        hal_avr_late = 1;
        adc_skipped = 1;
        return;
    }
    adc_skipped = 0;
    adc_done = 0;
    adc_select_and_start(adc_channel[0]);
}

ISR(ADC_vect, ISR_NOBLOCK) {
    uint8_t i = adc_done;
    exo_sensor_sample_isr(i, ADC);
    adc_done = ++i;
    if (i < EXO_NMASS) {
        adc_select_and_start(adc_channel[i]);
    }
}

uint32_t hal_micros(void) {
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { t = micros_at_tick; }
    return t;
}


uint8_t hal_sensors_wait(void) {
    while (!adc_skipped && adc_done < EXO_NMASS) {
    }
    return (uint8_t)!adc_skipped;
}

void hal_sensors_release(void) { hal_avr_reading = 0; }

void hal_pwm_write(uint8_t channel, uint16_t duty, uint8_t reverse) {
    if (channel >= EXO_NU) {
        return;
    }
    if (reverse) {
        *dir_port[channel] |= dir_mask[channel];
    } else {
        *dir_port[channel] &= (uint8_t)~dir_mask[channel];
    }
    if (duty == 0) {
        *tccra[channel] &= (uint8_t)~com_bit[channel];
        *ocr[channel] = 0;
    } else {
        *ocr[channel] = duty > EXO_PWM_TOP ? (uint16_t)EXO_PWM_TOP : duty;
        *tccra[channel] |= com_bit[channel];
    }
}

void hal_enable_write(uint8_t on) {
#if defined(EXO_HAS_ENABLE)
    volatile uint8_t *p = hal_avr_port(EXO_ENABLE_PORT);
    if (on) {
        *p |= (uint8_t)_BV(EXO_ENABLE_BIT);
    } else {
        *p &= (uint8_t)~_BV(EXO_ENABLE_BIT);
    }
#else
    (void)on;
#endif
}

void hal_outputs_off(void) {
    hal_enable_write(0);
    for (uint8_t i = 0; i < EXO_NU; i++) {
        hal_pwm_write(i, 0, 0);
    }
}

uint16_t hal_uart_write(const uint8_t *buf, uint16_t n) {
    uint8_t used = (uint8_t)(tx_head - tx_tail);
    if (n > (uint16_t)(TX_SIZE - 1u - used)) {
        return 0;
    }
    uint8_t h = tx_head;
    for (uint16_t i = 0; i < n; i++) {
        tx_buf[h++] = buf[i];
    }
    tx_head = h; /* single 8-bit store: the ISR sees all of the frame or none */
    UCSR0B |= _BV(UDRIE0);
    return n;
}

/* Hold the transmitter's interrupt during the control step: the telemetry that the idle
 * time queued after the previous step would otherwise drain into this one (~60 cycles a
 * byte, up to ~100 bytes), the largest source of its jitter.  The link idles for the step
 * (~0.6 ms of 2 ms); the telemetry needs ~10 % of it. */
void hal_avr_uart_tx_hold(uint8_t hold) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (hold) {
            UCSR0B &= (uint8_t)~_BV(UDRIE0);
        } else if (tx_head != tx_tail) {
            UCSR0B |= _BV(UDRIE0);
        }
    }
}

ISR(USART0_UDRE_vect) {
    uint8_t t = tx_tail;
    if (t == tx_head) {
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
        return;
    }
    UDR0 = tx_buf[t];
    tx_tail = (uint8_t)(t + 1u);
}

ISR(USART0_RX_vect) {
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1u) & (RX_SIZE - 1u));
    if (next == rx_tail) {
        rx_overflow = 1; /* drop, as AP's UARTDriver does */
        return;
    }
    rx_buf[rx_head] = b;
    rx_head = next;
}

uint16_t hal_uart_read(uint8_t *buf, uint16_t max) {
    uint16_t n = 0;
    uint8_t t = rx_tail;
    while (n < max && t != rx_head) {
        buf[n++] = rx_buf[t];
        t = (uint8_t)((t + 1u) & (RX_SIZE - 1u));
    }
    rx_tail = t;
    return n;
}

uint8_t hal_uart_rx_overflow(void) {
    uint8_t o = rx_overflow;
    rx_overflow = 0;
    return o;
}

void hal_watchdog_kick(void) { wdt_reset(); }

const exo_tables_t *hal_tables(void) { return &exo_tables; }

/* Stack high-water mark: the painted bytes between the end of .bss and the lowest stack
 * address reached are still HAL_AVR_STACK_PAINT.  Scanned 4 bytes per call, in the main
 * loop's idle time, so that no tick pays for a whole scan and the loop notices the tick
 * soon (16 bytes a call made the tick wait up to ~600 cycles for the step to start). */
uint16_t hal_avr_stack_free;
static uint8_t *scan_ptr;

void hal_avr_stack_scan_step(void) {
    if (scan_ptr == 0) {
        scan_ptr = &_end;
    }
    for (uint8_t k = 0; k < 4u; k++) {
        if (*scan_ptr != HAL_AVR_STACK_PAINT || scan_ptr >= (uint8_t *)RAMEND) {
            hal_avr_stack_free = (uint16_t)(scan_ptr - &_end);
            scan_ptr = &_end;
            return;
        }
        scan_ptr++;
    }
}
