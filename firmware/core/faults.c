#include "faults.h"

#include "exo_protocol.h"

static uint8_t bit_index(uint16_t bit) {
    uint8_t i = 0;
    while (i < EXO_N_FAULT_BITS && !(bit & (1u << i))) {
        i++;
    }
    return i;
}

void exo_faults_clear_all(exo_faults_t *f) {
    f->latched = 0;
    f->unsent = 0;
    for (uint8_t i = 0; i < EXO_N_FAULT_BITS; i++) {
        f->detail[i] = 0xFFFFu;
        f->tick[i] = 0;
    }
}

void exo_fault_raise(exo_faults_t *f, uint16_t bit, uint16_t detail, uint32_t tick) {
    uint8_t i = bit_index(bit);
    if (i >= EXO_N_FAULT_BITS || (f->latched & bit)) {
        return;
    }
    f->latched |= bit;
    f->unsent |= bit;
    f->detail[i] = detail;
    f->tick[i] = tick;
}

void exo_faults_clear(exo_faults_t *f, uint16_t bits) {
    f->latched &= (uint16_t)~bits;
    f->unsent &= (uint16_t)~bits;
}

uint16_t exo_fault_next_event(const exo_faults_t *f, uint16_t *detail, uint32_t *tick) {
    for (uint8_t i = 0; i < EXO_N_FAULT_BITS; i++) {
        uint16_t bit = (uint16_t)(1u << i);
        if (f->unsent & bit) {
            *detail = f->detail[i];
            *tick = f->tick[i];
            return bit;
        }
    }
    return 0;
}
