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
/* The next schedule entry (exo_rotation_tick, once the dwell has elapsed). */
void exo_rotation_advance(exo_rotation_t *r, const exo_tables_t *T);
/* Advance one tick; switches to the next entry once its dwell has elapsed.  Inline: it runs
 * in every step, and as a call with the flash read of the dwell it cost ~100 cycles. */
static inline void exo_rotation_tick(exo_rotation_t *r, const exo_tables_t *T) {
    if (r->automatic && ++r->elapsed >= r->dwell) {
        exo_rotation_advance(r, T);
    }
}
/* Hold period p (stops the automatic rotation); returns 0 if p is not a period. */
uint8_t exo_rotation_select(exo_rotation_t *r, uint8_t p);
void exo_rotation_set_auto(exo_rotation_t *r, uint8_t on);

#endif /* EXO_CORE_ROTATION_H_ */
