/* CAN through an MCP2515 on the hardware SPI (CS on PB0 = pin 53, SCK/MOSI/MISO pins
 * 52/51/50), polled: no interrupt pin.  Only with EXO_CAN (firmware.can = true).
 *
 * One transmit buffer (TXB0) only: the MCP2515 sends the highest-numbered of several
 * pending buffers first, which would reorder the segments of a message.  The software queue
 * in front of it holds two telemetry frames' worth of segments; hal_can_poll loads the next
 * one whenever TXB0 is free and takes received frames out of RXB0/RXB1 into a small ring.
 * Bit timing for an 8 MHz crystal at 500 kbit/s (EXO_CAN_OSC_HZ, EXO_CAN_BITRATE).
 * NOT tested on hardware (simavr has no MCP2515): see docs/firmware.md. */
#include "hal.h"

#if defined(EXO_CAN)

#include <avr/io.h>
#include <string.h>

#if EXO_CAN_OSC_HZ != 8000000ul || EXO_CAN_BITRATE != 500000ul
#error "the MCP2515 bit timing below is for an 8 MHz crystal at 500 kbit/s"
#endif

#define CMD_RESET 0xC0u
#define CMD_WRITE 0x02u
#define CMD_READ_STATUS 0xA0u
#define CMD_LOAD_TXB0 0x40u
#define CMD_RTS_TXB0 0x81u
#define CMD_READ_RXB0 0x90u
#define CMD_READ_RXB1 0x94u
#define REG_CANCTRL 0x0Fu
#define REG_CNF3 0x28u
#define REG_CNF2 0x29u
#define REG_CNF1 0x2Au
#define REG_CANINTE 0x2Bu
#define REG_RXB0CTRL 0x60u
#define REG_RXB1CTRL 0x70u

#define TXQ 32u /* power of two */
#define RXQ 8u  /* power of two */

typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[8];
} frame_t;

static frame_t txq[TXQ];
static uint8_t tx_head, tx_tail;
static frame_t rxq[RXQ];
static uint8_t rx_head, rx_tail;

static inline void cs_low(void) { PORTB &= (uint8_t)~_BV(PB0); }
static inline void cs_high(void) { PORTB |= _BV(PB0); }

static uint8_t spi_dead; /* a transfer never completed: leave the bus alone */

/* One byte each way; bounded, so that a broken SPI can never hang the control loop (a byte
 * takes 16 cycles at 8 MHz; the bound is ~10x that). */
static uint8_t spi(uint8_t b) {
    SPDR = b;
    for (uint8_t n = 0; !(SPSR & _BV(SPIF)); n++) {
        if (n == 40u) {
            spi_dead = 1;
            return 0;
        }
    }
    return SPDR;
}

static void reg_write(uint8_t reg, uint8_t v) {
    cs_low();
    spi(CMD_WRITE);
    spi(reg);
    spi(v);
    cs_high();
}

void hal_avr_can_init(void);
void hal_avr_can_init(void) {
    spi_dead = 0;
    DDRB |= _BV(PB0) | _BV(PB1) | _BV(PB2); /* SS (as CS), SCK, MOSI out; MISO in */
    cs_high();
    SPCR = _BV(SPE) | _BV(MSTR); /* mode 0,0 */
    SPSR = _BV(SPI2X);           /* F_CPU / 2 = 8 MHz <= the MCP2515's 10 MHz */
    cs_low();
    spi(CMD_RESET);
    cs_high();
    for (volatile uint16_t i = 0; i < 2000u; i++) {
        /* > 128 oscillator cycles for the reset to complete */
    }
    /* 8 MHz, 500 kbit/s: BRP 0 (TQ 250 ns), 8 TQ: sync 1, prop 1, PS1 3, PS2 3 */
    reg_write(REG_CNF1, 0x00u);
    reg_write(REG_CNF2, 0x90u);
    reg_write(REG_CNF3, 0x82u);
    reg_write(REG_CANINTE, 0x00u);
    reg_write(REG_RXB0CTRL, 0x64u); /* any message, roll over into RXB1 */
    reg_write(REG_RXB1CTRL, 0x60u);
    reg_write(REG_CANCTRL, 0x00u); /* normal mode */
    tx_head = tx_tail = rx_head = rx_tail = 0;
}

uint8_t hal_can_tx_free(void) {
    return (uint8_t)(TXQ - 1u - (uint8_t)((tx_head - tx_tail) & (TXQ - 1u)));
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc) {
    frame_t *f = &txq[tx_head];
    f->id = id;
    f->dlc = dlc > 8u ? 8u : dlc;
    memcpy(f->data, data, f->dlc);
    tx_head = (uint8_t)((tx_head + 1u) & (TXQ - 1u));
}

uint8_t hal_can_read(uint16_t *id, uint8_t *data, uint8_t *dlc) {
    if (rx_tail == rx_head) {
        return 0;
    }
    const frame_t *f = &rxq[rx_tail];
    *id = f->id;
    *dlc = f->dlc;
    memcpy(data, f->data, f->dlc);
    rx_tail = (uint8_t)((rx_tail + 1u) & (RXQ - 1u));
    return 1;
}

static void read_rx(uint8_t cmd) {
    uint8_t b[5];
    cs_low();
    spi(cmd); /* reading through this command clears the buffer's RXnIF at CS high */
    for (uint8_t i = 0; i < 5u; i++) {
        b[i] = spi(0);
    }
    uint8_t dlc = (uint8_t)(b[4] & 0x0Fu);
    if (dlc > 8u) {
        dlc = 8u;
    }
    uint8_t next = (uint8_t)((rx_head + 1u) & (RXQ - 1u));
    frame_t *f = &rxq[rx_head];
    for (uint8_t i = 0; i < dlc; i++) {
        f->data[i] = spi(0);
    }
    cs_high();
    if ((b[1] & 0x08u) || next == rx_tail) {
        return; /* extended id (not ours), or the ring is full */
    }
    f->id = (uint16_t)(((uint16_t)b[0] << 3) | (b[1] >> 5));
    f->dlc = dlc;
    rx_head = next;
}

void hal_can_poll(void) {
    if (spi_dead) {
        return;
    }
    cs_low();
    spi(CMD_READ_STATUS);
    uint8_t st = spi(0);
    cs_high();
    if (st & 0x01u) {
        read_rx(CMD_READ_RXB0);
    }
    if (st & 0x02u) {
        read_rx(CMD_READ_RXB1);
    }
    if (!(st & 0x04u) && tx_tail != tx_head) { /* TXB0 not requesting: load the next */
        const frame_t *f = &txq[tx_tail];
        cs_low();
        spi(CMD_LOAD_TXB0);
        spi((uint8_t)(f->id >> 3));
        spi((uint8_t)(f->id << 5));
        spi(0);
        spi(0);
        spi(f->dlc);
        for (uint8_t i = 0; i < f->dlc; i++) {
            spi(f->data[i]);
        }
        cs_high();
        cs_low();
        spi(CMD_RTS_TXB0);
        cs_high();
        tx_tail = (uint8_t)((tx_tail + 1u) & (TXQ - 1u));
    }
}

#else
typedef int hal_avr_can_unused_t; /* no CAN in this design: an empty unit is not ISO C */
#endif
