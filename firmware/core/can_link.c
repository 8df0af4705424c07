#include "can_link.h"

#include <string.h>

#define INDEX_MASK ((uint8_t)((1u << EXO_CAN_INDEX_BITS) - 1u))
#define COUNTER_MASK ((uint8_t)((1u << EXO_CAN_COUNTER_BITS) - 1u))

void exo_can_reset(exo_can_t *c) { memset(c, 0, sizeof *c); }

uint8_t exo_can_send(exo_can_t *c, const uint8_t *raw, uint8_t len) {
#if defined(EXO_CAN)
    uint8_t n_seg = (uint8_t)EXO_CAN_SEGMENTS(len);
    if (len < 2u || hal_can_tx_free() < n_seg) {
        return 0;
    }
    const uint16_t id = (uint16_t)(EXO_CAN_D2H_BASE + raw[1]);
    uint8_t *ctr = &c->tx_counter[raw[1] & 7u];
    const uint8_t top = (uint8_t)((*ctr & COUNTER_MASK) << EXO_CAN_INDEX_BITS);
    *ctr = (uint8_t)((*ctr + 1u) & COUNTER_MASK);
    uint8_t d[8];
    uint8_t n = len < EXO_CAN_FIRST_DATA ? len : (uint8_t)EXO_CAN_FIRST_DATA;
    d[0] = top;
    d[1] = len;
    memcpy(&d[2], raw, n);
    hal_can_write(id, d, (uint8_t)(2u + n));
    uint8_t at = n;
    for (uint8_t k = 1; at < len; k++) {
        n = (uint8_t)(len - at);
        if (n > EXO_CAN_NEXT_DATA) {
            n = (uint8_t)EXO_CAN_NEXT_DATA;
        }
        d[0] = (uint8_t)(top | k);
        memcpy(&d[1], &raw[at], n);
        hal_can_write(id, d, (uint8_t)(1u + n));
        at = (uint8_t)(at + n);
    }
    return 1;
#else
    (void)c;
    (void)raw;
    (void)len;
    return 0;
#endif
}

uint8_t exo_can_receive(exo_can_t *c, uint16_t id, const uint8_t *data, uint8_t dlc,
                        uint8_t *out) {
    if (id < EXO_CAN_H2D_BASE + 0x10u || id > EXO_CAN_H2D_BASE + 0x17u) {
        return 0; /* another direction or another node */
    }
    exo_can_rx_t *r = &c->rx[id - (EXO_CAN_H2D_BASE + 0x10u)];
    if (dlc == 0 || dlc > 8) {
        c->segment_drops++;
        r->active = 0;
        return 0;
    }
    const uint8_t counter = (uint8_t)(data[0] >> EXO_CAN_INDEX_BITS);
    const uint8_t index = (uint8_t)(data[0] & INDEX_MASK);
    if (index == 0) {
        if (r->active) {
            c->segment_drops++; /* the previous message never finished */
        }
        r->active = 0;
        if (dlc < 2u || data[1] < EXO_PROTO_HEADER_LEN + EXO_PROTO_CRC_LEN ||
            data[1] > EXO_CAN_RX_MAX || (uint8_t)(dlc - 2u) > data[1]) {
            c->segment_drops++;
            return 0;
        }
        r->active = 1;
        r->counter = counter;
        r->next_index = 1;
        r->expect = data[1];
        r->len = (uint8_t)(dlc - 2u);
        memcpy(r->buf, &data[2], r->len);
    } else {
        if (!r->active || r->counter != counter || r->next_index != index ||
            (uint8_t)(r->len + dlc - 1u) > r->expect) {
            c->segment_drops++;
            r->active = 0;
            return 0;
        }
        memcpy(&r->buf[r->len], &data[1], (uint8_t)(dlc - 1u));
        r->len = (uint8_t)(r->len + dlc - 1u);
        r->next_index++;
    }
    if (r->len == r->expect) {
        r->active = 0;
        memcpy(out, r->buf, r->len);
        return r->len;
    }
    return 0;
}
