/* State of the SIL back end, shared by hal.c (the HAL) and sil_api.c (the harness side). */
#ifndef HAL_SIL_H_
#define HAL_SIL_H_

#include <stdint.h>

#include "hal.h"

/* The same ring size as the AVR back end, so that RX overflow behaves alike. */
#define HAL_SIL_RX_SIZE 128u
/* TX: what the board would have sent; the harness drains it each tick. */
#define HAL_SIL_TX_SIZE 4096u

#define HAL_SIL_CAN_TX 512u /* frames; the harness drains them each tick */
#define HAL_SIL_CAN_RX 32u

typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[8];
} hal_sil_can_frame_t;

typedef struct {
    exo_tables_t tables; /* RAM copy of the flash tables, corruptible by the harness */
    uint32_t micros;
    uint16_t adc[16];
    uint16_t duty[EXO_NU];
    uint8_t dir[EXO_NU];
    uint8_t enable;
    uint8_t reset_cause;
    uint8_t rx[HAL_SIL_RX_SIZE];
    uint16_t rx_head, rx_tail;
    uint8_t rx_overflow;
    uint8_t tx[HAL_SIL_TX_SIZE];
    uint16_t tx_len;
    uint32_t wdt_kicks;
    hal_sil_can_frame_t can_tx[HAL_SIL_CAN_TX];
    uint16_t can_tx_len;
    hal_sil_can_frame_t can_rx[HAL_SIL_CAN_RX];
    uint16_t can_rx_head, can_rx_tail;
} hal_sil_t;

extern hal_sil_t hal_sil;
void hal_sil_clear(void);

#endif /* HAL_SIL_H_ */
