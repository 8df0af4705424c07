/* The harness side of the SIL back end: what a timer ISR, the ADC and the wires would do on
 * the board, done on request, in lockstep. */
#include "sil_api.h"

#include <string.h>

#include "app.h"
#include "hal_sil.h"

#define SIL_MAX_CORRUPT 16u
#define TICK_US (1000000ul / EXO_CONTROL_RATE_HZ)

static uint16_t pending_corrupt[SIL_MAX_CORRUPT];
static uint8_t n_corrupt;
static uint8_t overrun_missed;
static uint32_t micros_frac; /* remainder of 1e6 / rate, so the clock does not drift */

static uint16_t can_read_pos;

void sil_reset(uint8_t reset_cause) {
    hal_sil_clear();
    can_read_pos = 0;
    memcpy(&hal_sil.tables, &exo_tables, sizeof exo_tables);
    uint8_t *t = (uint8_t *)&hal_sil.tables;
    for (uint8_t i = 0; i < n_corrupt; i++) {
        t[pending_corrupt[i] % EXO_TABLES_BYTES] ^= 0x01u;
    }
    n_corrupt = 0;
    overrun_missed = 0;
    micros_frac = 0;
    for (uint8_t c = 0; c < 16u; c++) {
        hal_sil.adc[c] = (uint16_t)(hal_flash_i16(&exo_tables.adc_zero) >> EXO_POS_SHIFT);
    }
    hal_sil.reset_cause = reset_cause;
    hal_init();
    exo_app_boot(hal_reset_cause());
    hal_start();
}

void sil_set_adc(const uint16_t counts[16]) {
    memcpy(hal_sil.adc, counts, sizeof hal_sil.adc);
}

void sil_tick(void) {
    uint8_t elapsed = (uint8_t)(1u + overrun_missed);
    for (uint8_t k = 0; k < elapsed; k++) {
        hal_sil.micros += TICK_US;
        micros_frac += 1000000ul % EXO_CONTROL_RATE_HZ;
        if (micros_frac >= EXO_CONTROL_RATE_HZ) {
            micros_frac -= EXO_CONTROL_RATE_HZ;
            hal_sil.micros++;
        }
    }
    overrun_missed = 0;
    /* what the ADC interrupt does on the board before the tick: every sensor, in order */
    static const uint8_t channel[EXO_NMASS] = EXO_ADC_CHANNELS;
    for (uint8_t i = 0; i < EXO_NMASS; i++) {
        exo_sensor_sample_isr(i, hal_sil.adc[channel[i] & 15u]);
    }
    exo_app_poll(); /* the board's idle loop checks the received frames before the tick */
    exo_app_tick(elapsed);
    exo_app_background();
}

void sil_get_outputs(int16_t duty[8], uint8_t dir[8], uint8_t *enable) {
    for (uint8_t i = 0; i < 8u; i++) {
        duty[i] = i < EXO_NU ? (int16_t)hal_sil.duty[i] : 0;
        dir[i] = i < EXO_NU ? hal_sil.dir[i] : 0;
    }
    *enable = hal_sil.enable;
}

uint16_t sil_pwm_top(void) { return EXO_PWM_TOP; }

size_t sil_uart_read(uint8_t *buf, size_t max) {
    size_t n = hal_sil.tx_len < max ? hal_sil.tx_len : max;
    memcpy(buf, hal_sil.tx, n);
    memmove(hal_sil.tx, &hal_sil.tx[n], hal_sil.tx_len - n);
    hal_sil.tx_len = (uint16_t)(hal_sil.tx_len - n);
    return n;
}

void sil_uart_write(const uint8_t *buf, size_t n) {
    for (size_t i = 0; i < n; i++) {
        uint16_t next = (uint16_t)((hal_sil.rx_head + 1u) & (HAL_SIL_RX_SIZE - 1u));
        if (next == hal_sil.rx_tail) {
            hal_sil.rx_overflow = 1;
            continue;
        }
        hal_sil.rx[hal_sil.rx_head] = buf[i];
        hal_sil.rx_head = next;
    }
}

uint32_t sil_micros(void) { return hal_sil.micros; }

void sil_corrupt_table(uint16_t byte_index) {
    if (n_corrupt < SIL_MAX_CORRUPT) {
        pending_corrupt[n_corrupt++] = byte_index;
    }
}

void sil_get_state(int16_t *x_hat, int16_t *u, uint16_t *fault, uint8_t *period,
                   uint8_t *flags) {
    if (x_hat) {
        memcpy(x_hat, exo_app.ctl.x, sizeof exo_app.ctl.x);
    }
    if (u) {
        memcpy(u, exo_app.ctl.u, sizeof exo_app.ctl.u);
    }
    if (fault) {
        *fault = exo_app.faults.latched;
    }
    if (period) {
        *period = exo_app.rot.period;
    }
    if (flags) {
        *flags = exo_app_flags();
    }
}

void sil_dims(uint8_t *nx, uint8_t *nu, uint8_t *n_periods, uint16_t *rate_hz) {
    *nx = EXO_NX;
    *nu = EXO_NU;
    *n_periods = EXO_NP;
    *rate_hz = EXO_CONTROL_RATE_HZ;
}

void sil_get_counters(uint16_t counters[7]) {
    const exo_counters_t *c = &exo_app.count;
    counters[0] = c->bad_cobs;
    counters[1] = c->bad_crc;
    counters[2] = c->bad_version;
    counters[3] = c->bad_type;
    counters[4] = c->bad_length;
    counters[5] = c->overlong;
    counters[6] = c->tx_dropped;
}

void sil_inject_overrun(uint8_t missed) { overrun_missed = missed; }

int sil_can_read(uint16_t *id, uint8_t data[8], uint8_t *dlc) {
    if (can_read_pos >= hal_sil.can_tx_len) {
        hal_sil.can_tx_len = 0;
        can_read_pos = 0;
        return 0;
    }
    const hal_sil_can_frame_t *f = &hal_sil.can_tx[can_read_pos++];
    *id = f->id;
    *dlc = f->dlc;
    memcpy(data, f->data, f->dlc);
    if (can_read_pos >= hal_sil.can_tx_len) {
        hal_sil.can_tx_len = 0;
        can_read_pos = 0;
    }
    return 1;
}

int sil_can_write(uint16_t id, const uint8_t *data, uint8_t dlc) {
#if defined(EXO_CAN)
    uint16_t next = (uint16_t)((hal_sil.can_rx_head + 1u) % HAL_SIL_CAN_RX);
    if (next == hal_sil.can_rx_tail || dlc > 8u) {
        return 0;
    }
    hal_sil_can_frame_t *f = &hal_sil.can_rx[hal_sil.can_rx_head];
    f->id = id;
    f->dlc = dlc;
    memcpy(f->data, data, dlc);
    hal_sil.can_rx_head = next;
    return 1;
#else
    (void)id;
    (void)data;
    (void)dlc;
    return 0;
#endif
}

uint16_t sil_can_segment_drops(void) {
#if defined(EXO_CAN)
    return exo_app.can.segment_drops;
#else
    return 0;
#endif
}
