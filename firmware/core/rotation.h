/* The period rotation: which gain table runs when. Portable C. */
#ifndef EXO_CORE_ROTATION_H_
#define EXO_CORE_ROTATION_H_

#include <stdint.h>

#include "hal.h"

typedef struct {
    uint8_t period;      /* gain table in use */
    uint8_t index;       /* position in the schedule's order */
    uint8_t automatic;   /* 1: follow the schedule; 0: hold `period` */
    uint32_t elapsed;    /* ticks spent in the current schedule entry */
    uint32_t dwell;      /* the current entry's dwell, from flash when the entry began */
} exo_rotation_t;

void exo_rotation_reset(exo_rotation_t *r, const exo_tables_t *T);
/* The next schedule entry (exo_rotation_tick, once the dwell has elapsed).  Inline: the
 * switch tick runs it inside the step, where as a call on a pointer it cost 84-88 cycles
 * and left the rotation fixture's switch tick at 7 998-8 002 of the 8 000 budget. */
static inline void exo_rotation_advance(exo_rotation_t *r, const exo_tables_t *T) {
    r->elapsed = 0;
    r->index = (uint8_t)((r->index + 1u) % EXO_N_ORDER);
    uint16_t p = hal_flash_u16(&T->order[r->index]);
    /* a corrupted order entry must not index past the gain tables */
    r->period = (uint8_t)(p < EXO_NP ? p : 0u);
    r->dwell = hal_flash_u32(&T->dwell_ticks[r->index]);
}
/* Advance one tick; switches to the next entry once its dwell has elapsed.  Inline: it runs
 * in every step, and as a call with the flash read of the dwell it cost ~100 cycles. */
static inline void exo_rotation_tick(exo_rotation_t *r, const exo_tables_t *T) {
    if (r->automatic && ++r->elapsed >= r->dwell) {
        exo_rotation_advance(r, T);
    }
}
/* The period of the schedule's next entry (the one exo_rotation_advance goes to). */
uint8_t exo_rotation_next_period(const exo_rotation_t *r, const exo_tables_t *T);
/* Hold period p (stops the automatic rotation); returns 0 if p is not a period. */
uint8_t exo_rotation_select(exo_rotation_t *r, uint8_t p);
void exo_rotation_set_auto(exo_rotation_t *r, uint8_t on);

#endif /* EXO_CORE_ROTATION_H_ */
