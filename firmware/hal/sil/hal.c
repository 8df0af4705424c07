/* SIL back end of the HAL: every peripheral is a variable the harness reads or writes
 * (ArduPilot SITL style).  No wall clock: the harness advances time through sil_tick(). */
#include "hal.h"

#include <string.h>

#include "hal_sil.h"

hal_sil_t hal_sil;

void hal_sil_clear(void) {
    memset(&hal_sil, 0, sizeof hal_sil);
}

void hal_init(void) {
    hal_outputs_off();
}

uint8_t hal_reset_cause(void) { return hal_sil.reset_cause; }

uint32_t hal_micros(void) { return hal_sil.micros; }

void hal_start(void) {}

/* sil_tick hands the sensors to the core before the tick (hal/sil/sil_api.c) */
uint8_t hal_sensors_wait(void) { return 1; }

void hal_sensors_release(void) {}

void hal_pwm_write(uint8_t channel, uint16_t duty, uint8_t reverse) {
    if (channel < EXO_NU) {
        hal_sil.duty[channel] = duty > EXO_PWM_TOP ? (uint16_t)EXO_PWM_TOP : duty;
        hal_sil.dir[channel] = reverse ? 1u : 0u;
    }
}

void hal_enable_write(uint8_t on) { hal_sil.enable = on ? 1u : 0u; }

void hal_outputs_off(void) {
    hal_sil.enable = 0;
    for (uint8_t i = 0; i < EXO_NU; i++) {
        hal_sil.duty[i] = 0;
        hal_sil.dir[i] = 0;
    }
}

uint16_t hal_uart_write(const uint8_t *buf, uint16_t n) {
    if ((size_t)n > HAL_SIL_TX_SIZE - hal_sil.tx_len) {
        return 0;
    }
    memcpy(&hal_sil.tx[hal_sil.tx_len], buf, n);
    hal_sil.tx_len += n;
    return n;
}

uint16_t hal_uart_read(uint8_t *buf, uint16_t max) {
    uint16_t n = 0;
    while (n < max && hal_sil.rx_tail != hal_sil.rx_head) {
        buf[n++] = hal_sil.rx[hal_sil.rx_tail];
        hal_sil.rx_tail = (uint16_t)((hal_sil.rx_tail + 1u) & (HAL_SIL_RX_SIZE - 1u));
    }
    return n;
}

uint8_t hal_uart_rx_overflow(void) {
    uint8_t o = hal_sil.rx_overflow;
    hal_sil.rx_overflow = 0;
    return o;
}

void hal_watchdog_kick(void) { hal_sil.wdt_kicks++; }

uint8_t hal_can_tx_free(void) {
    uint16_t f = (uint16_t)(HAL_SIL_CAN_TX - hal_sil.can_tx_len);
    return f > 255u ? 255u : (uint8_t)f;
}

void hal_can_write(uint16_t id, const uint8_t *data, uint8_t dlc) {
    if (hal_sil.can_tx_len < HAL_SIL_CAN_TX && dlc <= 8u) {
        hal_sil_can_frame_t *f = &hal_sil.can_tx[hal_sil.can_tx_len++];
        f->id = id;
        f->dlc = dlc;
        memcpy(f->data, data, dlc);
    }
}

uint8_t hal_can_read(uint16_t *id, uint8_t *data, uint8_t *dlc) {
    if (hal_sil.can_rx_tail == hal_sil.can_rx_head) {
        return 0;
    }
    const hal_sil_can_frame_t *f = &hal_sil.can_rx[hal_sil.can_rx_tail];
    *id = f->id;
    *dlc = f->dlc;
    memcpy(data, f->data, f->dlc);
    hal_sil.can_rx_tail = (uint16_t)((hal_sil.can_rx_tail + 1u) % HAL_SIL_CAN_RX);
    return 1;
}

void hal_can_poll(void) {}

const exo_tables_t *hal_tables(void) { return &hal_sil.tables; }
