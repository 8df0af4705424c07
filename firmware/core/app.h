/* The firmware application: boot, one control tick, commands and telemetry.  Portable C; a
 * back end's main loop (hal/avr/main.c) or harness (hal/sil/sil_api.c) calls it. */
#ifndef EXO_CORE_APP_H_
#define EXO_CORE_APP_H_

#include <stdint.h>

#include "can_link.h"
#include "control.h"
#include "exo_protocol.h"
#include "faults.h"
#include "rotation.h"

/* Telemetry `flags` bits (protocol.toml). */
#define EXO_FLAG_RUNNING 0x01u
#define EXO_FLAG_AUTO 0x02u
#define EXO_FLAG_SAFE 0x04u
#define EXO_FLAG_HEARTBEAT 0x08u

/* Frames dropped by the receiver, by kind (protocol.toml, top comment). */
typedef struct {
    uint16_t bad_cobs, bad_crc, bad_version, bad_type, bad_length, overlong;
    uint16_t tx_dropped; /* frames not sent because the TX ring was full */
} exo_counters_t;

typedef struct {
    exo_control_t ctl;
    exo_rotation_t rot;
    exo_faults_t faults;
    exo_counters_t count;
    uint32_t tick;          /* control ticks since boot */
    uint32_t tick_us;       /* hal_micros() at this tick */
    uint32_t table_crc;     /* as computed at boot */
    uint32_t hb_ticks;      /* ticks since the last valid host frame */
    uint16_t tx_seq;
    uint8_t running;
    uint8_t safe;           /* outputs are off this tick */
    uint8_t decimation;
    uint8_t decim_count;
    uint8_t reset_cause;
    uint8_t sensors_ok;     /* every sensor was inside the window at the last tick */
    uint8_t gain_period;    /* the period whose gains the last step applied */
#if EXO_SWITCH_SLEW > 0
    uint8_t gain_applied;   /* gain_period + 1 once a running step applied it, else 0 */
    uint8_t slew_left;      /* ticks the force slew limit may still last after a switch */
#endif
#if defined(EXO_CAN)
    exo_can_t can;
#endif
} exo_app_t;

extern exo_app_t exo_app;

/* Boot: verify the tables' CRC, latch a watchdog-reset fault, send the info frame. */
void exo_app_boot(uint8_t reset_cause);
/* One control tick.  ticks_elapsed > 1 means ticks were missed: an overrun fault.  Acts on
 * the commands exo_app_poll checked, runs the estimator on the sensor sequence that ended
 * before it, u = -K x, ends with the outputs written and, every `decimation` ticks, the
 * telemetry frame marked due. */
void exo_app_tick(uint8_t ticks_elapsed);
/* Work that may wait for the idle time after a tick; call it after exo_app_tick, before
 * anything changes the state the tick left (the next tick): the due
 * telemetry frame (built from that state, CRC, COBS, queued), the gain table of a period the
 * tick switched to, the replies to this tick's commands (acted on in the tick), then the
 * fault_event frames of faults that latched (the drive is already safe). */
void exo_app_background(void);
/* Idle time before a tick: decode and check the frames received since the last call (COBS,
 * CRC, version, length), so that the tick only acts on them.  The back end calls it while it
 * waits for the tick (AVR main loop) or right before it (SIL). */
void exo_app_poll(void);
uint8_t exo_app_flags(void);

#endif /* EXO_CORE_APP_H_ */
