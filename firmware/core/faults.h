/* Latched faults and the fault_event frames still to send. Portable C. */
#ifndef EXO_CORE_FAULTS_H_
#define EXO_CORE_FAULTS_H_

#include <stdint.h>

#define EXO_N_FAULT_BITS 6u

typedef struct {
    uint16_t latched;                   /* EXO_FAULT_* bits */
    uint16_t unsent;                    /* latched bits whose fault_event is not sent yet */
    uint16_t detail[EXO_N_FAULT_BITS];  /* per bit: channel or table index, 0xFFFF if none */
    uint32_t tick[EXO_N_FAULT_BITS];    /* per bit: tick at which it latched */
} exo_faults_t;

/* Safe-state faults: every one but rx_overflow (reported only). */
#define EXO_FAULTS_SAFE_STATE ((uint16_t)(EXO_FAULT_SENSOR_RANGE | EXO_FAULT_TABLE_CRC | \
                               EXO_FAULT_HEARTBEAT_LOST | EXO_FAULT_WATCHDOG_RESET | \
                               EXO_FAULT_OVERRUN))

void exo_faults_clear_all(exo_faults_t *f);
/* Latch `bit` (one EXO_FAULT_* bit); a bit already latched keeps its first detail and tick. */
void exo_fault_raise(exo_faults_t *f, uint16_t bit, uint16_t detail, uint32_t tick);
/* Clear the latched bits of `bits` (events not sent yet are dropped with them). */
void exo_faults_clear(exo_faults_t *f, uint16_t bits);
/* Lowest unsent bit (0 if none), its detail and tick. */
uint16_t exo_fault_next_event(const exo_faults_t *f, uint16_t *detail, uint32_t *tick);

#endif /* EXO_CORE_FAULTS_H_ */
