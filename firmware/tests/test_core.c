/* Native unit tests of the portable core, with the SIL back end as its HAL.  Built and run
 * by `make test` (tests/test_firmware_core.py drives it with a generated fixture design:
 * two periods with a short dwell, a heartbeat timeout), under ASan and UBSan.
 * Prints one line per check; exits 1 if any failed. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "app.h"
#include "control.h"
#include "hal_sil.h"
#include "protocol.h"
#include "sil_api.h"

static int failures;
static int checks;

#define CHECK(cond, ...)                                                                    \
    do {                                                                                    \
        checks++;                                                                           \
        if (!(cond)) {                                                                      \
            failures++;                                                                     \
            printf("FAIL %s:%d: ", __FILE__, __LINE__);                                     \
            printf(__VA_ARGS__);                                                            \
            printf("\n");                                                                   \
        }                                                                                   \
    } while (0)

static uint32_t rng_state = 12345u;
static uint32_t rnd(void) {
    rng_state = rng_state * 1664525u + 1013904223u;
    return rng_state >> 8;
}

/* ------------------------------------------------------------------ protocol */
static void test_crc32(void) {
    const uint8_t v[] = "123456789";
    CHECK(exo_crc32(v, 9) == 0xCBF43926ul, "CRC-32 check value: %08lx",
          (unsigned long)exo_crc32(v, 9));
    CHECK(exo_crc32(v, 0) == 0, "CRC-32 of nothing");
    const uint8_t q[] = "The quick brown fox jumps over the lazy dog";
    CHECK(exo_crc32(q, 43) == 0x414FA339ul, "CRC-32 of the fox");
    /* incremental = one shot */
    uint32_t c = exo_crc32_update(0xFFFFFFFFul, q, 10);
    c = exo_crc32_update(c, q + 10, 33) ^ 0xFFFFFFFFul;
    CHECK(c == 0x414FA339ul, "CRC-32 in two parts");
    printf("ok crc32\n");
}

static void test_cobs(void) {
    static uint8_t in[700], enc[720], out[700];
    const size_t lens[] = {0, 1, 2, 253, 254, 255, 256, 508, 600};
    for (size_t t = 0; t < sizeof lens / sizeof lens[0]; t++) {
        for (int zeros = 0; zeros < 3; zeros++) {
            size_t n = lens[t];
            for (size_t i = 0; i < n; i++) {
                uint8_t nz = (uint8_t)(1 + rnd() % 255);
                in[i] = zeros == 2 ? 0 : (uint8_t)(zeros == 1 && rnd() % 4 == 0 ? 0 : nz);
            }
            size_t m = exo_cobs_encode(in, n, enc);
            CHECK(m <= n + n / 254 + 2, "COBS overhead n=%zu m=%zu", n, m);
            CHECK(enc[m - 1] == 0, "COBS delimiter");
            int zero_inside = 0;
            for (size_t i = 0; i + 1 < m; i++) {
                zero_inside |= enc[i] == 0;
            }
            CHECK(!zero_inside, "COBS output has no zero before the delimiter (n=%zu)", n);
            int d = exo_cobs_decode(enc, m - 1, out, sizeof out);
            CHECK(d == (int)n && memcmp(in, out, n) == 0, "COBS round trip n=%zu zeros=%d d=%d",
                  n, zeros, d);
        }
    }
    const uint8_t past_end[] = {0x05, 'a', 'b'};
    CHECK(exo_cobs_decode(past_end, 3, out, sizeof out) < 0, "COBS code past the end");
    const uint8_t zero_in[] = {0x03, 'a', 0x00};
    CHECK(exo_cobs_decode(zero_in, 3, out, sizeof out) < 0, "COBS zero inside");
    const uint8_t big[] = {0x04, 1, 2, 3};
    CHECK(exo_cobs_decode(big, 4, out, 2) < 0, "COBS output larger than the buffer");
    printf("ok cobs\n");
}

/* ------------------------------------------------------------------ control */
static const exo_tables_t *T;

static double k_real(uint8_t p, uint8_t r, uint8_t j) {
#if defined(EXO_NUMBER_FORMAT_FLOAT)
    return T->K[p][r][j];
#elif EXO_GAIN_BITS == 8
    /* the velocity half weighted by 2^EXO_K_VEL_SHIFT */
    return T->K[p][r][j] * (j < EXO_NMASS ? 1.0 : pow(2.0, EXO_K_VEL_SHIFT)) /
           pow(2.0, T->K_shift[p]);
#else
    return T->K[p][r][j] / pow(2.0, T->K_shift[p]);
#endif
}

static void test_gain_product(void) {
    exo_control_t c;
    memset(&c, 0, sizeof c);
    int worst = 0;
    for (int trial = 0; trial < 2000; trial++) {
        uint8_t p = (uint8_t)(trial % EXO_NP);
        for (uint8_t j = 0; j < EXO_NX; j++) {
            int16_t lim = j < EXO_NMASS ? T->pos_limit : T->vel_limit;
            /* small states mostly (no saturation), the full range sometimes */
            int32_t span = trial % 4 == 0 ? lim : lim / 64;
            c.x[j] = (int16_t)((int32_t)(rnd() % (2u * (uint32_t)span + 1u)) - span);
        }
        exo_gain_product(&c, T, p);
        for (uint8_t r = 0; r < EXO_NU; r++) {
            double ref = 0.0;
            for (uint8_t j = 0; j < EXO_NX; j++) {
                ref -= k_real(p, r, j) * c.x[j];
            }
            if (!(T->mask[p] & (1u << r))) {
                CHECK(c.u[r] == 0, "inactive ESA %u of period %u gets %d", r, p, c.u[r]);
                continue;
            }
            double sat = ref > EXO_FORCE_LIMIT ? EXO_FORCE_LIMIT
                         : (ref < -EXO_FORCE_LIMIT ? -EXO_FORCE_LIMIT : ref);
            int err = (int)fabs(c.u[r] - sat);
            worst = err > worst ? err : worst;
        }
    }
    /* the same quantised gains in double: only the final rounding differs */
    CHECK(worst <= 1, "fixed-point product vs double reference: %d LSB", worst);
    printf("ok gain_product worst=%d LSB\n", worst);
}

static void test_saturation_and_duty(void) {
    exo_control_t c;
    memset(&c, 0, sizeof c);
    uint8_t p = 0;
    uint8_t r = 0;
    while (!(T->mask[p] & (1u << r))) {
        r++;
    }
    /* every state at the limit, signed to push u_r the same way: must saturate */
    for (uint8_t j = 0; j < EXO_NX; j++) {
        int16_t lim = j < EXO_NMASS ? T->pos_limit : T->vel_limit;
        c.x[j] = k_real(p, r, j) > 0 ? lim : (int16_t)-lim;
    }
    exo_gain_product(&c, T, p);
    CHECK(c.u[r] == -EXO_FORCE_LIMIT, "saturation low: %d", c.u[r]);
    for (uint8_t j = 0; j < EXO_NX; j++) {
        c.x[j] = (int16_t)-c.x[j];
    }
    exo_gain_product(&c, T, p);
    CHECK(c.u[r] == EXO_FORCE_LIMIT, "saturation high: %d", c.u[r]);
    uint8_t rev;
    CHECK(exo_force_to_duty(EXO_FORCE_LIMIT, T, &rev) == EXO_PWM_TOP && rev == 0,
          "full force is full duty");
    CHECK(exo_force_to_duty((int16_t)-EXO_FORCE_LIMIT, T, &rev) == EXO_PWM_TOP && rev == 1,
          "full negative force is full duty, reversed");
    CHECK(exo_force_to_duty(0, T, &rev) == 0 && rev == 0, "zero force: bridge off, no offset");
    uint16_t d1 = exo_force_to_duty(1, T, &rev);
    CHECK(!EXO_COMPENSATE_OFFSET || d1 > 0, "a non-zero command gets the offset added back");
    uint16_t prev = 0;
    int monotone = 1;
    for (int32_t u = 1; u <= EXO_FORCE_LIMIT; u += 97) {
        uint16_t d = exo_force_to_duty((int16_t)u, T, &rev);
        monotone &= d >= prev;
        prev = d;
    }
    CHECK(monotone, "duty grows with force");
    /* the step's conversion leaves out both clamps for saturated forces: same duty */
    const uint16_t gain = (uint16_t)T->duty_gain;
    const uint32_t offset = (uint32_t)T->duty_offset;
    int same = 1;
    for (int32_t u = -EXO_FORCE_LIMIT; u <= EXO_FORCE_LIMIT; u++) {
        uint8_t r1, r2;
        uint16_t d = exo_duty_saturated(gain, offset, (int16_t)u, &r1);
        same &= d == exo_force_to_duty((int16_t)u, T, &r2) && r1 == r2 && d <= EXO_PWM_TOP;
    }
    CHECK(same, "unclamped duty of a saturated force equals the clamped map's");
    printf("ok saturation_and_duty\n");
}

static void test_estimator_step(void) {
    exo_estimator_t e;
    exo_estimator_load(&e, T);
    const double tsv = T->est[0] / 65536.0, a = T->est[1] / 65536.0, b = T->est[2] / 65536.0;
    int16_t x = 0, v = 0;
    double xf = 0.0, vf = 0.0;
    const int16_t y = 3000;
    double worst = 0.0;
    for (int k = 0; k < 400; k++) {
        exo_estimator_update(&e, &x, &v, y, 1);
        double pred = xf + tsv * vf;
        double r = y - pred;
        xf = pred + a * r;
        vf = vf + b * r;
        double err = fabs(x - xf);
        worst = err > worst ? err : worst;
    }
    CHECK(abs(x - y) <= 1, "estimator settles on the step: x=%d y=%d", x, y);
    CHECK(abs(v) <= 2, "velocity returns to zero: v=%d", v);
    CHECK(worst <= 4.0, "fixed-point estimator vs double: %.2f LSB", worst);
    /* predict only: a constant velocity moves the position by Ts v per tick */
    x = 0;
    v = 1000;
    exo_estimator_update(&e, &x, &v, 0, 0);
    CHECK(abs(x - (int)lround(tsv * 1000)) <= 1 && v == 1000, "prediction: x=%d", x);
    printf("ok estimator worst=%.2f LSB\n", worst);
}

/* ------------------------------------------------------------------ app over the SIL API */
static uint16_t host_seq;

static void send_cmd(uint8_t type, const uint8_t *payload, uint8_t len) {
    uint8_t raw[32], enc[40];
    raw[0] = EXO_PROTO_VERSION;
    raw[1] = type;
    exo_put_u16(&raw[2], host_seq++);
    exo_put_u32(&raw[4], 0);
    if (len) {
        memcpy(&raw[8], payload, len);
    }
    exo_put_u32(&raw[8 + len], exo_crc32(raw, 8u + len));
    size_t m = exo_cobs_encode(raw, 12u + len, enc);
    sil_uart_write(enc, m);
}

/* Drain the UART; count frames by type and remember the last fault_event / ack. */
typedef struct {
    int n[256];
    uint16_t fault_event_bit;
    uint8_t ack_type, ack_result;
    int bad;
} frames_t;

static void drain(frames_t *f) {
    static uint8_t buf[8192], raw[300];
    size_t n = sil_uart_read(buf, sizeof buf);
    size_t start = 0;
    for (size_t i = 0; i < n; i++) {
        if (buf[i] != 0) {
            continue;
        }
        int m = exo_cobs_decode(&buf[start], i - start, raw, sizeof raw);
        start = i + 1;
        if (m < 12 || exo_crc32(raw, (size_t)m - 4) != exo_get_u32(&raw[m - 4])) {
            f->bad++;
            continue;
        }
        f->n[raw[1]]++;
        if (raw[1] == EXO_FRAME_FAULT_EVENT) {
            f->fault_event_bit = exo_get_u16(&raw[8]);
        } else if (raw[1] == EXO_FRAME_ACK) {
            f->ack_type = raw[8];
            f->ack_result = raw[11];
        }
    }
}

static uint16_t adc_mid[16];

static int outputs_off(void) {
    int16_t duty[8];
    uint8_t dir[8], en;
    sil_get_outputs(duty, dir, &en);
    int any = en;
    for (int i = 0; i < 8; i++) {
        any |= duty[i] != 0 || dir[i] != 0;
    }
    return !any;
}

static uint16_t fault_bits(void) {
    uint16_t f;
    sil_get_state(NULL, NULL, &f, NULL, NULL);
    return f;
}

static void boot_and_start(frames_t *fr) {
    memset(fr, 0, sizeof *fr);
    sil_reset(SIL_RESET_POWER_ON);
    sil_set_adc(adc_mid);
    sil_tick();
    send_cmd(EXO_FRAME_START, NULL, 0);
    sil_tick();
    drain(fr);
}

/* A displaced state so that the running drive commands a force (outputs visibly on). */
static void displace(void) {
    uint16_t adc[16];
    memcpy(adc, adc_mid, sizeof adc);
    adc[0] = (uint16_t)(adc_mid[0] + 200);
    sil_set_adc(adc);
}

static void test_boot_and_commands(void) {
    frames_t fr;
    memset(&fr, 0, sizeof fr);
    sil_reset(SIL_RESET_POWER_ON);
    drain(&fr);
    CHECK(fr.n[EXO_FRAME_INFO] == 1, "one info frame at boot");
    CHECK(fault_bits() == 0, "no fault after a clean power-on: %04x", fault_bits());
    sil_set_adc(adc_mid);
    sil_tick();
    CHECK(outputs_off(), "stopped after boot: outputs off");
    send_cmd(EXO_FRAME_START, NULL, 0);
    displace();
    sil_tick();
    sil_tick();
    drain(&fr);
    CHECK(fr.ack_type == EXO_FRAME_START && fr.ack_result == EXO_RESULT_OK, "start acked");
    CHECK(!outputs_off(), "running: some output is on");
    uint8_t flags;
    sil_get_state(NULL, NULL, NULL, NULL, &flags);
    CHECK(flags & EXO_FLAG_RUNNING, "running flag");
    uint8_t tok[4] = {1, 2, 3, 4};
    send_cmd(EXO_FRAME_PING, tok, 4);
    sil_tick();
    drain(&fr);
    CHECK(fr.n[EXO_FRAME_PONG] == 1, "ping answered");
    uint8_t bad_p = EXO_NP;
    send_cmd(EXO_FRAME_SELECT_PERIOD, &bad_p, 1);
    sil_tick();
    drain(&fr);
    CHECK(fr.ack_result == EXO_RESULT_BAD_ARGUMENT, "select of a period that does not exist");
    send_cmd(0x7E, NULL, 0);
    sil_tick();
    drain(&fr);
    CHECK(fr.ack_result == EXO_RESULT_UNKNOWN_COMMAND, "unknown command answered");
#if EXO_NP > 1 && !defined(EXO_NUMBER_FORMAT_FLOAT)
    {
        /* a commanded switch: its tick keeps the gains in SRAM, the new table is copied
         * into the second buffer a row per idle time after it, and it applies from the
         * tick after the copy is complete (the spare buffer may already hold it: the
         * schedule's next period is copied ahead of its switch) */
        uint8_t p_old = exo_app.rot.period, p_new = (uint8_t)((p_old + 1u) % EXO_NP);
        CHECK(exo_gains_active(&exo_app.ctl)->k_loaded == p_old + 1u,
              "the running period's gains are in SRAM");
        send_cmd(EXO_FRAME_SELECT_PERIOD, &p_new, 1);
        sil_tick();
        drain(&fr);
        CHECK(fr.ack_type == EXO_FRAME_SELECT_PERIOD && fr.ack_result == EXO_RESULT_OK,
              "select acked");
        CHECK(exo_app.rot.period == p_new && exo_app.gain_period == p_old,
              "the select's own tick applies the loaded gains (%u, %u)", exo_app.rot.period,
              exo_app.gain_period);
        unsigned waited = 0;
        while (exo_gains_active(&exo_app.ctl)->k_loaded != p_new + 1u && waited <= EXO_KRAM_ROWS) {
            CHECK(exo_app.gain_period == p_old, "the old gains apply until the copy is done");
            sil_tick();
            waited++;
        }
        CHECK(exo_gains_active(&exo_app.ctl)->k_loaded == p_new + 1u,
              "the new table is active within a row per tick (%u ticks)", waited);
        CHECK(exo_gains_spare(&exo_app.ctl)->k_loaded == p_old + 1u,
              "the old table stays in the spare buffer");
        sil_tick();
        CHECK(exo_app.gain_period == p_new, "the new gains apply from the next tick");
        CHECK(fault_bits() == 0, "no fault from the switch: %04x", fault_bits());
    }
#endif
    uint8_t dec = 1;
    send_cmd(EXO_FRAME_SET_DECIMATION, &dec, 1);
    sil_tick();
    drain(&fr);
    int before = fr.n[EXO_FRAME_TELEMETRY];
    for (int k = 0; k < 10; k++) {
        sil_tick();
    }
    drain(&fr);
    CHECK(fr.n[EXO_FRAME_TELEMETRY] - before == 10, "decimation 1: telemetry every tick");
    CHECK(fr.bad == 0, "every frame the firmware sent decodes");
    send_cmd(EXO_FRAME_STOP, NULL, 0);
    sil_tick();
    CHECK(outputs_off(), "stop: outputs off within the tick");
    printf("ok boot_and_commands\n");
}

static void test_rotation(void) {
    exo_rotation_t r;
    exo_rotation_reset(&r, T);
    uint8_t p0 = r.period;
    uint32_t dwell = T->dwell_ticks[0];
    for (uint32_t k = 0; k + 1 < dwell; k++) {
        exo_rotation_tick(&r, T);
    }
    CHECK(r.period == p0, "still in the first entry before its dwell");
    exo_rotation_tick(&r, T);
    CHECK(r.period == T->order[1 % EXO_N_ORDER], "next entry after the dwell: %u", r.period);
    CHECK(exo_rotation_select(&r, 0) && !r.automatic && r.period == 0, "select holds");
    for (int k = 0; k < 100; k++) {
        exo_rotation_tick(&r, T);
    }
    CHECK(r.period == 0, "held period does not rotate");
    CHECK(!exo_rotation_select(&r, EXO_NP), "no period EXO_NP");
    printf("ok rotation (dwell %lu ticks)\n", (unsigned long)dwell);
}

static void expect_safe_fault(const char *what, uint16_t bit, frames_t *fr) {
    drain(fr);
    CHECK(outputs_off(), "%s: outputs off within one tick", what);
    CHECK(fault_bits() & bit, "%s: fault bit %04x latched (have %04x)", what, bit, fault_bits());
    CHECK(fr->n[EXO_FRAME_FAULT_EVENT] >= 1 && (fr->fault_event_bit & bit),
          "%s: fault_event frame sent", what);
    uint8_t flags;
    sil_get_state(NULL, NULL, NULL, NULL, &flags);
    CHECK((flags & EXO_FLAG_SAFE) && !(flags & EXO_FLAG_RUNNING), "%s: safe flag", what);
    send_cmd(EXO_FRAME_START, NULL, 0);
    sil_tick();
    drain(fr);
    CHECK(fr->ack_result == EXO_RESULT_REFUSED_IN_FAULT, "%s: start refused while latched", what);
}

static void test_faults(void) {
    frames_t fr;
    /* sensor out of range */
    boot_and_start(&fr);
    displace();
    sil_tick();
    CHECK(!outputs_off(), "running before the sensor fault");
    uint16_t adc[16];
    memcpy(adc, adc_mid, sizeof adc);
    adc[EXO_NMASS > 3 ? 3 : 0] = 1023;
    sil_set_adc(adc);
    sil_tick();
    expect_safe_fault("sensor range", EXO_FAULT_SENSOR_RANGE, &fr);
    sil_set_adc(adc_mid);
    sil_tick();
    send_cmd(EXO_FRAME_STOP, NULL, 0);
    sil_tick();
    CHECK(fault_bits() == 0, "stop clears the sensor fault once the sensor is back");

    /* table CRC */
    sil_corrupt_table(7);
    memset(&fr, 0, sizeof fr);
    sil_reset(SIL_RESET_POWER_ON);
    sil_set_adc(adc_mid);
    sil_tick();
    expect_safe_fault("table CRC", EXO_FAULT_TABLE_CRC, &fr);
    send_cmd(EXO_FRAME_STOP, NULL, 0);
    sil_tick();
    CHECK(fault_bits() & EXO_FAULT_TABLE_CRC, "a bad table stays a fault after stop");

    /* watchdog reset */
    memset(&fr, 0, sizeof fr);
    sil_reset(SIL_RESET_WATCHDOG);
    sil_set_adc(adc_mid);
    sil_tick();
    expect_safe_fault("watchdog reset", EXO_FAULT_WATCHDOG_RESET, &fr);

    /* overrun */
    boot_and_start(&fr);
    displace();
    sil_tick();
    CHECK(!outputs_off(), "running before the overrun");
    sil_inject_overrun(2);
    sil_tick();
    expect_safe_fault("overrun", EXO_FAULT_OVERRUN, &fr);

#if EXO_HEARTBEAT_TICKS > 0
    boot_and_start(&fr);
    displace();
    for (uint32_t k = 0; k + 1 < EXO_HEARTBEAT_TICKS; k++) {
        sil_tick();
    }
    CHECK(!outputs_off() && !(fault_bits() & EXO_FAULT_HEARTBEAT_LOST), "alive within timeout");
    send_cmd(EXO_FRAME_HEARTBEAT, NULL, 0);
    for (uint32_t k = 0; k < EXO_HEARTBEAT_TICKS; k++) {
        sil_tick();
    }
    CHECK(!outputs_off(), "a heartbeat keeps the drive alive");
    sil_tick();
    expect_safe_fault("heartbeat lost", EXO_FAULT_HEARTBEAT_LOST, &fr);
    printf("ok faults (heartbeat after %lu ticks)\n", (unsigned long)EXO_HEARTBEAT_TICKS);
#else
    printf("ok faults (no heartbeat in this design)\n");
#endif
}

static void test_bad_frames(void) {
    frames_t fr;
    memset(&fr, 0, sizeof fr);
    sil_reset(SIL_RESET_POWER_ON);
    uint8_t garbage[300];
    for (size_t i = 0; i < sizeof garbage; i++) {
        garbage[i] = (uint8_t)(rnd() | 1u);
    }
    sil_uart_write(garbage, 100);
    const uint8_t z = 0;
    sil_uart_write(&z, 1);
    sil_tick();
    uint16_t c[7];
    sil_get_counters(c);
    CHECK(c[5] == 1, "an overlong frame is counted once: %u", c[5]);
    uint8_t raw[16] = {EXO_PROTO_VERSION, EXO_FRAME_START, 0, 0, 0, 0, 0, 0};
    exo_put_u32(&raw[8], exo_crc32(raw, 8) ^ 1u);
    uint8_t enc[24];
    size_t m = exo_cobs_encode(raw, 12, enc);
    sil_uart_write(enc, m);
    raw[0] = EXO_PROTO_VERSION + 1u;
    exo_put_u32(&raw[8], exo_crc32(raw, 8));
    m = exo_cobs_encode(raw, 12, enc);
    sil_uart_write(enc, m);
    sil_tick();
    sil_get_counters(c);
    CHECK(c[1] == 1 && c[2] == 1, "bad CRC and bad version counted: %u %u", c[1], c[2]);
    uint8_t flags;
    sil_get_state(NULL, NULL, NULL, NULL, &flags);
    CHECK(!(flags & EXO_FLAG_RUNNING), "no bad frame started the drive");
    sil_uart_write(garbage, 300); /* more than the RX ring holds in one tick */
    sil_tick();
    CHECK(fault_bits() & EXO_FAULT_RX_OVERFLOW, "RX overflow reported");
    printf("ok bad_frames\n");
}

int main(void) {
    sil_reset(SIL_RESET_POWER_ON);
    T = &hal_sil.tables;
    for (int i = 0; i < 16; i++) {
        adc_mid[i] = (uint16_t)(T->adc_zero >> EXO_POS_SHIFT);
    }
    test_crc32();
    test_cobs();
    test_gain_product();
    test_saturation_and_duty();
    test_estimator_step();
    test_rotation();
    test_boot_and_commands();
    test_faults();
    test_bad_frames();
    printf("%d checks, %d failures\n", checks, failures);
    return failures ? 1 : 0;
}
