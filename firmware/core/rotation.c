#include "rotation.h"

void exo_rotation_reset(exo_rotation_t *r, const exo_tables_t *T) {
    r->index = 0;
    uint16_t p = hal_flash_u16(&T->order[0]);
    r->period = (uint8_t)(p < EXO_NP ? p : 0u);
    r->automatic = 1;
    r->elapsed = 0;
    r->dwell = hal_flash_u32(&T->dwell_ticks[0]);
}

uint8_t exo_rotation_next_period(const exo_rotation_t *r, const exo_tables_t *T) {
    uint16_t p = hal_flash_u16(&T->order[(uint8_t)((r->index + 1u) % EXO_N_ORDER)]);
    return (uint8_t)(p < EXO_NP ? p : 0u); /* as exo_rotation_advance reads it */
}

uint8_t exo_rotation_select(exo_rotation_t *r, uint8_t p) {
    if (p >= EXO_NP) {
        return 0;
    }
    r->period = p;
    r->automatic = 0;
    return 1;
}

void exo_rotation_set_auto(exo_rotation_t *r, uint8_t on) {
    r->automatic = on ? 1u : 0u;
    r->elapsed = 0;
}
