#include "app.h"

#include <string.h>

#include "protocol.h"

/* Largest frame each way, before COBS.  Host->device frames are at most 4 payload bytes. */
#define TX_RAW_MAX (EXO_PROTO_HEADER_LEN + EXO_TELEMETRY_LEN + EXO_PROTO_CRC_LEN)
#define TX_ENC_MAX (TX_RAW_MAX + TX_RAW_MAX / 254u + 2u)
#define RX_RAW_MAX 24u
#define RX_ENC_MAX (RX_RAW_MAX + 2u)

#if (EXO_PROTO_HEADER_LEN + EXO_INFO_LEN + EXO_PROTO_CRC_LEN) > TX_RAW_MAX
#error "the info frame is larger than the telemetry frame: size TX_RAW_MAX by the larger one"
#endif
#if TX_RAW_MAX > EXO_PROTO_MAX_FRAME
#error "a telemetry frame of this design exceeds the protocol's max_frame_bytes"
#endif

exo_app_t exo_app;

static uint8_t tx_raw[TX_RAW_MAX];
static uint8_t tx_enc[TX_ENC_MAX];
static uint8_t rx_enc[RX_ENC_MAX];
static uint8_t rx_raw[RX_RAW_MAX];
static uint8_t rx_len;
static uint8_t rx_overlong; /* the frame being received did not fit: drop it at its 0x00 */
/* The telemetry frame of the last tick that was due one, built and framed by
 * exo_app_background. */
static uint8_t tel_raw[EXO_PROTO_HEADER_LEN + EXO_TELEMETRY_LEN + EXO_PROTO_CRC_LEN];
static uint8_t tel_pending;

/* The sensor counts of the sequence in progress, stored by the back end's interrupt
 * (exo_sensor_sample_isr, hal.h); the step runs the estimator on them (estimate): run from
 * the ADC interrupt it cost ~450 cycles a sensor, most of it saving registers around the
 * calls. */
volatile uint16_t exo_sensor_counts[EXO_NMASS];
volatile uint8_t exo_sensors_pending;

static void enter_fault(uint16_t bit, uint16_t detail);
static void estimate(void);

/* Commands whose frame exo_app_poll checked (COBS, CRC, version, length) in idle time, in
 * arrival order, for the next tick to act on: checked inside the step, one frame cost it
 * ~1 500 cycles.  At least as many as the smallest valid frames (14 bytes on the wire) the RX
 * ring holds, so that a tick always finds every frame received before it. */
#define CMD_QUEUE 10u
#define CMD_PAYLOAD_MAX 4u
#if EXO_START_LEN > CMD_PAYLOAD_MAX || EXO_STOP_LEN > CMD_PAYLOAD_MAX || \
    EXO_SELECT_PERIOD_LEN > CMD_PAYLOAD_MAX || EXO_AUTO_ROTATION_LEN > CMD_PAYLOAD_MAX || \
    EXO_PING_LEN > CMD_PAYLOAD_MAX || EXO_GET_INFO_LEN > CMD_PAYLOAD_MAX || \
    EXO_HEARTBEAT_LEN > CMD_PAYLOAD_MAX || EXO_SET_DECIMATION_LEN > CMD_PAYLOAD_MAX
#error "a command payload is larger than CMD_PAYLOAD_MAX"
#endif
typedef struct {
    uint8_t type;
    uint8_t known;  /* 0: an unknown type, answered with unknown_command */
    uint8_t result; /* set by the tick that acted on it, for the ack */
    uint16_t seq;
    uint8_t p[CMD_PAYLOAD_MAX];
} cmd_t;
static cmd_t cmds[CMD_QUEUE];
static uint8_t n_cmds;
/* The tick acted on cmds[0 .. n_cmds): exo_app_background answers them (ack, pong, info)
 * in the idle time after it, so that a command costs the step only its action, and
 * exo_app_poll adds no new ones until then. */
static uint8_t cmds_acted;
static void send_replies(void);

static uint8_t *payload(void) { return &tx_raw[EXO_PROTO_HEADER_LEN]; }

static void put_header(uint8_t *raw, uint8_t type) {
    raw[EXO_HDR_OFF_VERSION] = EXO_PROTO_VERSION;
    raw[EXO_HDR_OFF_TYPE] = type;
    exo_put_u16(&raw[EXO_HDR_OFF_SEQ], exo_app.tx_seq++);
    exo_put_u32(&raw[EXO_HDR_OFF_TIMESTAMP_US], exo_app.tick_us);
}

/* CRC, COBS, then all-or-nothing into the UART ring; 1 if queued.  The sequence number was
 * taken even for a dropped frame, so that the host counts it as lost. */
static uint8_t finish_frame(uint8_t *raw, uint8_t len) {
    uint8_t n = (uint8_t)(EXO_PROTO_HEADER_LEN + len);
    exo_put_u32(&raw[n], exo_crc32(raw, n));
    size_t m = exo_cobs_encode(raw, (size_t)n + EXO_PROTO_CRC_LEN, tx_enc);
#if defined(EXO_CAN)
    /* every frame goes out on both transports, with the same seq */
    if (!exo_can_send(&exo_app.can, raw, (uint8_t)(n + EXO_PROTO_CRC_LEN))) {
        exo_app.count.tx_dropped++;
    }
#endif
    if (hal_uart_write(tx_enc, (uint16_t)m) == 0) {
        exo_app.count.tx_dropped++;
        return 0;
    }
    return 1;
}

static uint8_t send_frame(uint8_t type, uint8_t len) {
    put_header(tx_raw, type);
    return finish_frame(tx_raw, len);
}

uint8_t exo_app_flags(void) {
    uint8_t f = 0;
    if (exo_app.running) {
        f |= EXO_FLAG_RUNNING;
    }
    if (exo_app.rot.automatic) {
        f |= EXO_FLAG_AUTO;
    }
    if (exo_app.safe) {
        f |= EXO_FLAG_SAFE;
    }
    if (EXO_HEARTBEAT_TICKS > 0) {
        f |= EXO_FLAG_HEARTBEAT;
    }
    return f;
}

static void send_info(void) {
    const exo_tables_t *T = hal_tables();
    uint8_t *p = payload();
    for (uint8_t i = 0; i < 32u; i++) {
        p[EXO_INFO_OFF_DESIGN_HASH + i] = hal_flash_u8(&T->design_hash[i]);
    }
    exo_put_u16(&p[EXO_INFO_OFF_FW_VERSION], EXO_FW_VERSION);
    exo_put_u32(&p[EXO_INFO_OFF_TABLE_CRC], exo_app.table_crc);
    p[EXO_INFO_OFF_NX] = EXO_NX;
    p[EXO_INFO_OFF_NU] = EXO_NU;
    p[EXO_INFO_OFF_N_PERIODS] = EXO_NP;
    exo_put_u16(&p[EXO_INFO_OFF_CONTROL_RATE_HZ], EXO_CONTROL_RATE_HZ);
    exo_put_u32(&p[EXO_INFO_OFF_POSITION_LSB], EXO_POSITION_LSB_F32);
    exo_put_u32(&p[EXO_INFO_OFF_VELOCITY_LSB], EXO_VELOCITY_LSB_F32);
    exo_put_u32(&p[EXO_INFO_OFF_FORCE_LSB], EXO_FORCE_LSB_F32);
    p[EXO_INFO_OFF_RESET_CAUSE] = exo_app.reset_cause;
    (void)send_frame(EXO_FRAME_INFO, EXO_INFO_LEN);
}

static void send_ack(uint8_t type, uint16_t seq, uint8_t result) {
    uint8_t *p = payload();
    p[EXO_ACK_OFF_COMMAND_TYPE] = type;
    exo_put_u16(&p[EXO_ACK_OFF_COMMAND_SEQ], seq);
    p[EXO_ACK_OFF_RESULT] = result;
    (void)send_frame(EXO_FRAME_ACK, EXO_ACK_LEN);
}

static void send_fault_events(void) {
    uint16_t detail;
    uint32_t tick;
    uint16_t bit;
    while ((bit = exo_fault_next_event(&exo_app.faults, &detail, &tick)) != 0) {
        uint8_t *p = payload();
        exo_put_u16(&p[EXO_FAULT_EVENT_OFF_FAULT], bit);
        exo_put_u16(&p[EXO_FAULT_EVENT_OFF_DETAIL], detail);
        exo_put_u32(&p[EXO_FAULT_EVENT_OFF_TICK], tick);
        if (!send_frame(EXO_FRAME_FAULT_EVENT, EXO_FAULT_EVENT_LEN)) {
            return; /* ring full: retry next tick */
        }
        exo_app.faults.unsent &= (uint16_t)~bit;
    }
}

/* The telemetry frame of the tick that asked for it (tel_pending), built by
 * exo_app_background before anything else: nothing it reports changes between the end of
 * the tick and then (commands act in the tick, the estimator runs in the next one, the ADC
 * interrupt only stores counts, the gain load comes after it), and in the step the copy of
 * x_hat and u alone cost ~450 cycles. */
static void snapshot_telemetry(void) {
    put_header(tel_raw, EXO_FRAME_TELEMETRY);
    uint8_t *p = &tel_raw[EXO_PROTO_HEADER_LEN];
    exo_put_u32(&p[EXO_TELEMETRY_OFF_TICK], exo_app.tick);
    p[EXO_TELEMETRY_OFF_PERIOD] = exo_app.rot.period;
    p[EXO_TELEMETRY_OFF_FLAGS] = exo_app_flags();
    exo_put_u16(&p[EXO_TELEMETRY_OFF_ACTIVE_MASK],
                hal_flash_u16(&hal_tables()->mask[exo_app.rot.period]));
    exo_put_u16(&p[EXO_TELEMETRY_OFF_FAULT], exo_app.faults.latched);
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
    /* the wire is little-endian like both targets: a copy instead of 40 byte-wise stores */
    memcpy(&p[EXO_TELEMETRY_OFF_X_HAT], exo_app.ctl.x, sizeof exo_app.ctl.x);
    memcpy(&p[EXO_TELEMETRY_OFF_U], exo_app.ctl.u, sizeof exo_app.ctl.u);
#else
    for (uint8_t i = 0; i < EXO_NX; i++) {
        exo_put_u16(&p[EXO_TELEMETRY_OFF_X_HAT + 2u * i], (uint16_t)exo_app.ctl.x[i]);
    }
    for (uint8_t i = 0; i < EXO_NU; i++) {
        exo_put_u16(&p[EXO_TELEMETRY_OFF_U + 2u * i], (uint16_t)exo_app.ctl.u[i]);
    }
#endif
}

/* The period's gains into the active SRAM buffer at boot; a copy that does not read back as
 * the flash table is the table fault (the product then gives u = 0). */
static void load_gains(void) {
#if !defined(EXO_NUMBER_FORMAT_FLOAT)
    if (!exo_control_load_period(&exo_app.ctl, hal_tables(), exo_app.rot.period)) {
        enter_fault(EXO_FAULT_TABLE_CRC, exo_app.rot.period);
    }
#endif
}

#if !defined(EXO_NUMBER_FORMAT_FLOAT)
/* Idle-time work on the second gain buffer, one row a call (~2 100 cycles for 32 states, so
 * that no idle time runs into the next tick or delays the estimator): while the active
 * buffer holds the running period, the spare one is filled with the schedule's next period
 * ahead of the switch; once the rotation (or a select_period) has switched, the spare one
 * is completed if it is not yet, then made active, and the next tick applies it.  A switch
 * whose table is ready costs the idle time after it only the flip.  SIL calls this once a
 * tick as the AVR main loop does, so both apply a new period from the same tick. */
static void stage_gains(void) {
    exo_control_t *c = &exo_app.ctl;
    const exo_tables_t *T = hal_tables();
    const exo_gains_t *act = exo_gains_active(c);
    exo_gains_t *sp = exo_gains_spare(c);
    uint8_t want = exo_app.rot.period;
    const uint8_t switched = (uint8_t)(act->k_loaded != (uint8_t)(want + 1u));
    if (!switched) {
        if (!exo_app.rot.automatic || EXO_N_ORDER < 2u) {
            return; /* no switch ahead that the schedule knows of */
        }
        want = exo_rotation_next_period(&exo_app.rot, T);
        if (want == exo_app.rot.period) {
            return;
        }
    }
    if (sp->period != want || sp->stage == 0 || (sp->stage == 2 && !sp->k_loaded)) {
        /* a new target, or a retry of a copy that did not read back */
        (void)exo_gains_begin(sp, T, want);
    }
    if (sp->stage == 1) {
        (void)exo_gains_load_row(sp, T);
    }
    if (switched && sp->stage == 2) {
        if (sp->k_loaded) {
            c->k = sp;
        } else {
            /* the running gains stay; the fault takes the outputs safe */
            enter_fault(EXO_FAULT_TABLE_CRC, want);
        }
    }
}
#endif

void exo_app_background(void) {
    /* first: the frame reports the state at the end of the tick, and takes its seq before
     * anything numbered later */
    if (tel_pending) {
        tel_pending = 0;
        snapshot_telemetry();
        (void)finish_frame(tel_raw, EXO_TELEMETRY_LEN);
    }
#if !defined(EXO_NUMBER_FORMAT_FLOAT)
    stage_gains();
#endif
    send_replies();
    send_fault_events();
}

static void enter_fault(uint16_t bit, uint16_t detail) {
    exo_fault_raise(&exo_app.faults, bit, detail, exo_app.tick);
    if (bit & EXO_FAULTS_SAFE_STATE) {
        exo_app.running = 0;
    }
}

static uint8_t expected_len(uint8_t type, uint8_t *known) {
    *known = 1;
    switch (type) {
    case EXO_FRAME_START: return EXO_START_LEN;
    case EXO_FRAME_STOP: return EXO_STOP_LEN;
    case EXO_FRAME_SELECT_PERIOD: return EXO_SELECT_PERIOD_LEN;
    case EXO_FRAME_AUTO_ROTATION: return EXO_AUTO_ROTATION_LEN;
    case EXO_FRAME_PING: return EXO_PING_LEN;
    case EXO_FRAME_GET_INFO: return EXO_GET_INFO_LEN;
    case EXO_FRAME_HEARTBEAT: return EXO_HEARTBEAT_LEN;
    case EXO_FRAME_SET_DECIMATION: return EXO_SET_DECIMATION_LEN;
    default: *known = 0; return 0;
    }
}

/* A received frame: checked here, queued for the tick (dispatch_commands). */
static void check_frame(const uint8_t *f, uint8_t n) {
    if (n < EXO_PROTO_HEADER_LEN + EXO_PROTO_CRC_LEN) {
        exo_app.count.bad_length++;
        return;
    }
    uint8_t body = (uint8_t)(n - EXO_PROTO_CRC_LEN);
    if (exo_crc32(f, body) != exo_get_u32(&f[body])) {
        exo_app.count.bad_crc++;
        return;
    }
    if (f[EXO_HDR_OFF_VERSION] != EXO_PROTO_VERSION) {
        exo_app.count.bad_version++;
        return;
    }
    uint8_t type = f[EXO_HDR_OFF_TYPE];
    uint8_t len = (uint8_t)(body - EXO_PROTO_HEADER_LEN);
    uint8_t known;
    uint8_t want = expected_len(type, &known);
    if (!known) {
        exo_app.count.bad_type++;
    } else if (len != want) {
        exo_app.count.bad_length++;
        return;
    }
    cmd_t *c = &cmds[n_cmds++]; /* the caller checked for room */
    c->type = type;
    c->known = known;
    c->seq = exo_get_u16(&f[EXO_HDR_OFF_SEQ]);
    memcpy(c->p, &f[EXO_PROTO_HEADER_LEN], known ? len : 0u);
}

static void handle_command(cmd_t *c) {
    const uint8_t type = c->type;
    const uint8_t *p = c->p;
    if (!c->known) {
        c->result = EXO_RESULT_UNKNOWN_COMMAND;
        return;
    }
    exo_app.hb_ticks = 0; /* any valid frame counts as a heartbeat */
    uint8_t result = EXO_RESULT_OK;
    switch (type) {
    case EXO_FRAME_START:
        if (exo_app.faults.latched & EXO_FAULTS_SAFE_STATE) {
            result = EXO_RESULT_REFUSED_IN_FAULT;
        } else {
            exo_app.running = 1;
        }
        break;
    case EXO_FRAME_STOP: {
        exo_app.running = 0;
        /* clear what no longer holds: the sensors are back in range, the host is talking,
         * the reset and the overrun are history; a bad table stays bad. */
        uint16_t clear = (uint16_t)(EXO_FAULT_HEARTBEAT_LOST | EXO_FAULT_WATCHDOG_RESET |
                                    EXO_FAULT_OVERRUN | EXO_FAULT_RX_OVERFLOW);
        if (exo_app.sensors_ok) {
            clear |= EXO_FAULT_SENSOR_RANGE;
        }
        exo_faults_clear(&exo_app.faults, clear);
        break;
    }
    case EXO_FRAME_SELECT_PERIOD:
        if (!exo_rotation_select(&exo_app.rot, p[EXO_SELECT_PERIOD_OFF_PERIOD])) {
            result = EXO_RESULT_BAD_ARGUMENT;
        }
        break;
    case EXO_FRAME_AUTO_ROTATION:
        if (p[EXO_AUTO_ROTATION_OFF_ENABLE] > 1u) {
            result = EXO_RESULT_BAD_ARGUMENT;
        } else {
            exo_rotation_set_auto(&exo_app.rot, p[EXO_AUTO_ROTATION_OFF_ENABLE]);
        }
        break;
    case EXO_FRAME_PING:     /* answered with a pong */
    case EXO_FRAME_GET_INFO: /* answered with the info frame */
        break;
    case EXO_FRAME_HEARTBEAT:
        break;
    case EXO_FRAME_SET_DECIMATION:
        if (p[EXO_SET_DECIMATION_OFF_DECIMATION] == 0) {
            result = EXO_RESULT_BAD_ARGUMENT;
        } else {
            exo_app.decimation = p[EXO_SET_DECIMATION_OFF_DECIMATION];
            exo_app.decim_count = 0;
        }
        break;
    default:
        break;
    }
    c->result = result;
}

static void send_replies(void) {
    if (!cmds_acted) {
        return;
    }
    for (uint8_t k = 0; k < n_cmds; k++) {
        const cmd_t *c = &cmds[k];
        if (c->known && c->type == EXO_FRAME_PING) {
            uint8_t *q = payload();
            memcpy(&q[EXO_PONG_OFF_TOKEN], &c->p[EXO_PING_OFF_TOKEN], 4u); /* as received */
            (void)send_frame(EXO_FRAME_PONG, EXO_PONG_LEN);
        } else if (c->known && c->type == EXO_FRAME_GET_INFO) {
            send_info();
        } else {
            send_ack(c->type, c->seq, c->result);
        }
    }
    n_cmds = 0;
    cmds_acted = 0;
}

/* Acts on the commands exo_app_poll checked since the last tick, in arrival order. */
static void dispatch_commands(void) {
    if (hal_uart_rx_overflow()) {
        exo_fault_raise(&exo_app.faults, EXO_FAULT_RX_OVERFLOW, 0xFFFFu, exo_app.tick);
    }
    for (uint8_t k = 0; k < n_cmds; k++) {
        handle_command(&cmds[k]);
    }
    cmds_acted = 1;
}

void exo_app_poll(void) {
    if (cmds_acted) {
        return; /* the replies of the last tick's commands are not out yet */
    }
#if defined(EXO_CAN)
    {
        uint16_t id;
        uint8_t d[8], dlc;
        static uint8_t frame[EXO_CAN_RX_MAX];
        /* the controller is polled in idle time (SPI traffic); this only takes what the
         * poll put in the RX ring */
        while (n_cmds < CMD_QUEUE && hal_can_read(&id, d, &dlc)) {
            uint8_t m = exo_can_receive(&exo_app.can, id, d, dlc, frame);
            if (m) {
                check_frame(frame, m);
            }
        }
    }
#endif
    /* a byte at a time, so that a full queue leaves the rest in the ring for later */
    uint8_t b;
    while (n_cmds < CMD_QUEUE && hal_uart_read(&b, 1u) > 0) {
        if (b != 0) {
            if (rx_len < RX_ENC_MAX) {
                rx_enc[rx_len++] = b;
            } else {
                rx_overlong = 1;
            }
            continue;
        }
        if (rx_overlong) {
            exo_app.count.overlong++;
        } else if (rx_len > 0) {
            int m = exo_cobs_decode(rx_enc, rx_len, rx_raw, sizeof rx_raw);
            if (m < 0) {
                exo_app.count.bad_cobs++;
            } else {
                check_frame(rx_raw, (uint8_t)m);
            }
        }
        rx_len = 0;
        rx_overlong = 0;
    }
}

static uint32_t tables_crc(void) {
    const uint8_t *t = (const uint8_t *)hal_tables();
    uint32_t crc = 0xFFFFFFFFul;
    for (uint16_t i = 0; i < EXO_TABLES_BYTES; i++) {
        uint8_t b = hal_flash_u8(&t[i]);
        crc = exo_crc32_update(crc, &b, 1);
        if ((i & 0xFFu) == 0) {
            hal_watchdog_kick(); /* large tables take longer than the watchdog period */
        }
    }
    return crc ^ 0xFFFFFFFFul;
}

void exo_app_boot(uint8_t reset_cause) {
    hal_outputs_off();
    const exo_tables_t *T = hal_tables();
    memset(&exo_app, 0, sizeof exo_app);
    rx_len = 0;
    rx_overlong = 0;
    tel_pending = 0;
    n_cmds = 0;
    cmds_acted = 0;
    exo_sensors_pending = 0;
    exo_app.reset_cause = reset_cause;
    exo_app.decimation = EXO_TELEMETRY_DECIMATION;
    exo_app.safe = 1;
    exo_app.sensors_ok = 1;
    exo_app.tick_us = hal_micros();
    exo_faults_clear_all(&exo_app.faults);
    exo_rotation_reset(&exo_app.rot, T);
    exo_control_init(&exo_app.ctl, T);
#if defined(EXO_CAN)
    exo_can_reset(&exo_app.can);
#endif
    exo_app.table_crc = tables_crc();
    if (exo_app.table_crc != EXO_TABLES_CRC) {
        enter_fault(EXO_FAULT_TABLE_CRC, 0xFFFFu);
    }
    load_gains();
    if (reset_cause & HAL_RESET_WATCHDOG) {
        enter_fault(EXO_FAULT_WATCHDOG_RESET, 0xFFFFu);
    }
    send_info();
}

void exo_app_tick(uint8_t ticks_elapsed) {
    const exo_tables_t *T = hal_tables();
    exo_app.tick += ticks_elapsed ? ticks_elapsed : 1u;
    exo_app.tick_us = hal_micros();
    hal_watchdog_kick();
    if (ticks_elapsed > 1) {
        enter_fault(EXO_FAULT_OVERRUN, (uint16_t)(ticks_elapsed - 1u));
    }
    dispatch_commands();
    if (exo_app.running && EXO_HEARTBEAT_TICKS > 0 && ++exo_app.hb_ticks > EXO_HEARTBEAT_TICKS) {
        enter_fault(EXO_FAULT_HEARTBEAT_LOST, 0xFFFFu);
    }
    if (!hal_sensors_wait()) {
        exo_sensor_predict_all(&exo_app.ctl);
    } else {
        estimate();
    }
#if defined(EXO_NUMBER_FORMAT_FLOAT)
    exo_app.gain_period = exo_app.rot.period;
#else
    /* the active gain buffer's period: a switch (the schedule's, or a period selected by a
     * command) applies from the tick after the idle time that made its buffer active
     * (stage_gains); a copy inside the step would add ~22 000 cycles and miss the next
     * sampling sequence */
    const uint8_t k_loaded = exo_app.ctl.k->k_loaded; /* set by the boot's load_gains */
    exo_app.gain_period = k_loaded ? (uint8_t)(k_loaded - 1u) : exo_app.rot.period;
#endif
    const uint8_t n_bad = exo_app.ctl.e.n_bad; /* sensors of this tick outside the window */
    exo_app.sensors_ok = (uint8_t)(n_bad == 0);
    if (n_bad) {
        enter_fault(EXO_FAULT_SENSOR_RANGE, exo_app.ctl.e.first_bad);
    }
    if (exo_app.running) {
        /* u = -K x only while running: stopped, u is 0 whatever it computes, and the ~6 800
         * cycles are better left to the idle time (a command arriving during the step adds
         * its receive interrupts to it) */
#if EXO_SWITCH_SLEW > 0
        /* A period switch while running: the new gains' force starts from the last one and
         * moves by at most EXO_SWITCH_SLEW a tick (codegen _switch_slew), until it has caught
         * up with u = -K x (a tick in which no ESA needed the limit) or EXO_SWITCH_MAX_TICKS
         * passed.  Only transition ticks pay for it (the copy and the compares); static, so
         * that the other ticks do not set up a stack frame for it. */
        static int16_t u_prev[EXO_NU];
        if (exo_app.gain_applied && exo_app.gain_applied != (uint8_t)(exo_app.gain_period + 1u)) {
            exo_app.slew_left = EXO_SWITCH_MAX_TICKS;
        }
        if (exo_app.slew_left) {
            for (uint8_t r = 0; r < EXO_NU; r++) {
                u_prev[r] = exo_app.ctl.u[r]; /* the last tick's forces */
            }
        }
#endif
        exo_gain_product(&exo_app.ctl, T, exo_app.gain_period);
#if EXO_SWITCH_SLEW > 0
        if (exo_app.slew_left) {
            exo_app.slew_left = exo_slew_limit(exo_app.ctl.u, u_prev)
                                    ? (uint8_t)(exo_app.slew_left - 1u) : 0u;
        }
#endif
        if (exo_app.safe) {
            /* only hal_outputs_off, in the ticks that set safe, takes the enable low */
            exo_app.safe = 0;
            hal_enable_write(1);
        }
        /* unrolled, constant channels: as a loop it cost ~15 cycles a channel more; each
         * duty goes to its bridge as it is converted (hal_pwm_set, inline) */
        const uint16_t gain = exo_app.ctl.duty_gain;
        const uint32_t offset = exo_app.ctl.duty_offset;
#define EXO_DUTY_OF(r) \
    do { \
        uint8_t rev; \
        const uint16_t duty = exo_duty_saturated(gain, offset, exo_app.ctl.u[r], &rev); \
        hal_pwm_set(r, duty, rev); \
    } while (0)
        EXO_DUTY_OF(0);
#if EXO_NU > 1
        EXO_DUTY_OF(1);
#endif
#if EXO_NU > 2
        EXO_DUTY_OF(2);
#endif
#if EXO_NU > 3
        EXO_DUTY_OF(3);
#endif
#if EXO_NU > 4
        EXO_DUTY_OF(4);
#endif
#if EXO_NU > 5
        EXO_DUTY_OF(5);
#endif
#if EXO_NU > 6
        EXO_DUTY_OF(6);
#endif
#if EXO_NU > 7
        EXO_DUTY_OF(7);
#endif
#if EXO_NU > 8
        EXO_DUTY_OF(8);
#endif
#if EXO_NU > 9
#error "more ESAs than the unrolled duty conversion knows"
#endif
#undef EXO_DUTY_OF
#if EXO_SWITCH_SLEW > 0
        exo_app.gain_applied = (uint8_t)(exo_app.gain_period + 1u);
#endif
        exo_rotation_tick(&exo_app.rot, T);
    } else {
        exo_app.safe = 1;
        hal_outputs_off();
        for (uint8_t r = 0; r < EXO_NU; r++) {
            exo_app.ctl.u[r] = 0;
        }
#if EXO_SWITCH_SLEW > 0
        exo_app.gain_applied = 0; /* the next start begins from zero force, not a switch */
        exo_app.slew_left = 0;
#endif
    }
    if (++exo_app.decim_count >= exo_app.decimation) {
        exo_app.decim_count = 0;
        if (tel_pending) {
            exo_app.count.tx_dropped++; /* the previous one never got its idle time */
        }
        tel_pending = 1; /* the frame is built in the idle time after this tick */
    }
    hal_sensors_release();
}

/* Inside the step, once the sequence is complete (hal_sensors_wait): the estimate, u = -K x
 * and the outputs are one measured step.  The next sequence starts after this step
 * (hal_sensors_release): the counts do not change under it. */
static void estimate(void) {
    if (!exo_sensors_pending) {
        return;
    }
    exo_sensors_pending = 0;
    exo_estimate(&exo_app.ctl, exo_sensor_counts);
}
