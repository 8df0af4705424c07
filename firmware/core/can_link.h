/* The CAN transport of the protocol (protocol.toml [can], docs/protocol.md): a raw frame
 * (header | payload | crc32, the bytes serial COBS-encodes) cut into 8-byte CAN 2.0A
 * frames, and the reassembly of the host's commands.  Portable C; compiled to nothing unless
 * the design enables CAN (EXO_CAN in exo_design.h). */
#ifndef EXO_CORE_CAN_LINK_H_
#define EXO_CORE_CAN_LINK_H_

#include <stdint.h>

#include "hal.h"
#include "exo_protocol.h"

/* Segments needed for a raw frame of len bytes. */
#define EXO_CAN_SEGMENTS(len)                                                       \
    (1u + ((len) > EXO_CAN_FIRST_DATA                                               \
               ? ((len) - EXO_CAN_FIRST_DATA + EXO_CAN_NEXT_DATA - 1u) / EXO_CAN_NEXT_DATA \
               : 0u))

/* Largest host->device frame the reassembly holds (commands have at most 4 payload bytes). */
#define EXO_CAN_RX_MAX 24u

typedef struct {
    uint8_t active;
    uint8_t counter;
    uint8_t next_index;
    uint8_t expect;
    uint8_t len;
    uint8_t buf[EXO_CAN_RX_MAX];
} exo_can_rx_t;

typedef struct {
    uint8_t tx_counter[8];   /* per device->host CAN id (frame type 0..7) */
    exo_can_rx_t rx[8];      /* per host->device CAN id (frame types 0x10..0x17) */
    uint16_t segment_drops;  /* broken or foreign messages dropped */
} exo_can_t;

void exo_can_reset(exo_can_t *c);
/* Queue every segment of raw[0..len) or none; 1 if queued. */
uint8_t exo_can_send(exo_can_t *c, const uint8_t *raw, uint8_t len);
/* Take one received CAN frame; returns the length of a completed raw frame (copied to out,
 * capacity EXO_CAN_RX_MAX), 0 otherwise. */
uint8_t exo_can_receive(exo_can_t *c, uint16_t id, const uint8_t *data, uint8_t dlc,
                        uint8_t *out);

#endif /* EXO_CORE_CAN_LINK_H_ */
