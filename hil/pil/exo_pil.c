/*
 * exo-pil: processor-in-the-loop harness for the exomuscle firmware.
 *
 * Runs the real AVR image (an ELF, an Intel hex, and/or the Arduino Mega's stk500v2 boot
 * loader) on simavr's ATmega2560 at 16 MHz and gives it the world it would see on the board:
 *
 *   - UART0 on a pseudo-terminal of our own (not simavr's uart_pty: that one runs a thread and
 *     symlinks a fixed /tmp path, which collides between runs and is not deterministic);
 *   - the Mega's auto-reset: opening the port pulses DTR -> RESET on the board; a pty has no
 *     DTR, so --reset-on-open resets the CPU when a process opens the slave side;
 *   - BOOTRST programmed (the Mega's high fuse 0xD8): with --bootloader the CPU starts at
 *     the boot section, byte address 0x3E000, as it does after every reset of a real Mega;
 *   - --realtime keeps simulated time at wall time, so the boot loader's time-outs mean what
 *     they mean on the board while avrdude talks to it;
 *   - all 16 ADC channels (simavr 1.6 keeps only 0-7): the ADC model keeps its conversion
 *     timing and interrupt, the harness takes over the ADCL/ADCH reads and latches the
 *     channel selected by ADMUX and ADCSRB.MUX5 when the conversion starts (sample and hold);
 *   - a plant in lockstep through two pipes: every --substep cycles the harness sends the
 *     timer and port registers and blocks until the plant answers with 16 ADC codes;
 *   - measurements: cycles of each call of --step-symbol (entry until its return address is
 *     popped), latency of every interrupt (flag raised -> vector taken), the lowest stack
 *     pointer seen, and the painted stack read back at the end.
 *
 * The result is a JSON report (--report FILE).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <getopt.h>
#include <poll.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/inotify.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include <gelf.h>
#include <libelf.h>

#include <avr_adc.h>
#include <avr_uart.h>
#include <sim_avr.h>
#include <sim_elf.h>
#include <sim_hex.h>
#include <sim_interrupts.h>
#include <sim_io.h>
#include <sim_regbit.h>
#include <sim_irq.h>
#include <sim_time.h>

#define MCU_NAME "atmega2560"
#define F_CPU_HZ 16000000u
#define BOOT_SECTION_BYTE_ADDR 0x3E000u /* BOOTSZ=00, 4096 words, datasheet table 29-13 */
#define RAMEND_ADDR 0x21FFu
#define SRAM_START 0x200u
#define DATA_OFFSET 0x800000u /* avr-gcc puts SRAM symbols at 0x800000 + address */

/* ATmega2560 data-space addresses (datasheet "Register Summary"). */
#define R_SPL 0x5D
#define R_SPH 0x5E
#define R_MCUSR 0x54
#define MCUSR_EXTRF 0x02
#define R_ADCL 0x78
#define R_ADCH 0x79
#define R_ADCSRB 0x7B
#define R_ADMUX 0x7C
#define ADMUX_ADLAR 0x20
#define ADCSRB_MUX5 0x08

#define N_ADC 16
#define N_TIMERS 4
#define N_PORTS 11
static const uint16_t TIMER_BASE[N_TIMERS] = {0x80, 0x90, 0xA0, 0x120}; /* timers 1,3,4,5 */
/* PORTA..PORTL without I; DDRx is PORTx - 1. */
static const uint16_t PORT_ADDR[N_PORTS] = {0x22, 0x25, 0x28, 0x2B, 0x2E, 0x31,
                                            0x34, 0x102, 0x105, 0x108, 0x10B};

/* Lockstep messages, little-endian, fixed size (see hil/pil/plant_link.py). */
#define MSG_TO_PLANT_MAGIC 0x50584F45u   /* "EOXP" */
#define MSG_FROM_PLANT_MAGIC 0x41584F45u /* "EOXA" */
#define TO_PLANT_LEN (4 + 8 + N_TIMERS * 10 + 2 * N_PORTS + 2)
#define FROM_PLANT_LEN (4 + 2 * N_ADC + 1 + 2)
#define MAX_PIPE_UART 4096u /* bytes per exchange; 1 Mbaud fills ~50 per 0.5 ms substep */

#define UART_RING 65536u
#define MAX_VECTORS 64

typedef struct {
    uint8_t data[UART_RING];
    size_t head, tail; /* head: next write, tail: next read; empty when equal */
} ring_t;

static size_t ring_len(const ring_t *r) { return (r->head - r->tail) & (UART_RING - 1); }
static int ring_put(ring_t *r, uint8_t b)
{
    if (ring_len(r) == UART_RING - 1)
        return 0;
    r->data[r->head] = b;
    r->head = (r->head + 1) & (UART_RING - 1);
    return 1;
}

typedef struct {
    uint32_t addr, size;
    char name[64];
} sym_t;

typedef struct {
    /* options */
    const char *elf, *hex, *bootloader, *pty_link, *report, *step_symbol;
    int reset_on_open, realtime, plant_in, plant_out, paint_byte, uart_pipe;
    uint64_t max_cycles, substep;
    int sync_vector, synced;
    uint64_t tick_cycles;
    /* actuation latency: tick interrupt -> the step's last PWM compare register write */
    avr_cycle_count_t tick_at, last_pwm_write;
    uint32_t *act_lat;
    uint64_t step_start_lat_max, steps_past_next_tick;
    avr_cycle_count_t step_tick;
    size_t n_act, cap_act;
    uint32_t adc_phase[N_ADC][64]; /* conversions by channel and substep of the tick */
    avr_cycle_count_t sync_cycle;
    uint16_t adc_const;
    /* simulator */
    avr_t *avr;
    elf_firmware_t fw;
    int have_elf;
    uint32_t step_addr, heap_start;
    /* pty */
    int master, inotify;
    char slave[128];
    int slave_open, reset_pending;
    ring_t tx, rx; /* tx: AVR -> host, rx: host -> AVR */
    int uart_xon;
    uint64_t bytes_to_host, bytes_from_host, bytes_dropped;
    /* adc */
    uint16_t adc_code[N_ADC];
    uint16_t adc_latched;
    uint8_t adc_latched_valid, adc_latched_ch;
    /* provenance: which lockstep exchange produced the code each channel last delivered */
    uint32_t adc_latched_ex, adc_read_ex[N_ADC];
    const char *provenance;
    FILE *prov;
    uint64_t adc_conversions, adc_high_channel_conversions;
    /* time */
    struct timespec wall0;
    avr_cycle_count_t realtime_cycle0;
    /* plant */
    uint64_t plant_steps;
    int plant_stop;
    /* step measurement */
    int in_step;
    uint16_t step_sp;
    avr_cycle_count_t step_t0;
    uint32_t *step_cycles;
    size_t n_steps, cap_steps;
    /* interrupts */
    avr_cycle_count_t pending_at[MAX_VECTORS];
    uint64_t isr_count[MAX_VECTORS], isr_worst[MAX_VECTORS];
    uint16_t min_sp;
    uint64_t resets;
    /* ELF symbols: functions (for the step profile) and objects (for --read-symbol) */
    sym_t *funcs;
    size_t n_funcs;
    sym_t *objs;
    size_t n_objs;
    uint64_t *func_cycles; /* cycles spent in each function while inside the step */
    /* the same for the step in progress and for the longest step: the worst case is what
     * the budget is about, and the mean profile hides what only some steps do */
    uint32_t *cur_func_cycles, *max_func_cycles;
    uint32_t max_step;
    avr_cycle_count_t prof_last;
    size_t prof_func;
    const char *read_syms[16];
    size_t n_read_syms;
    struct timespec cpu0;
    /* boot loader: when the CPU first left the boot section after the last reset */
    int boot_watch;
    avr_cycle_count_t reset_cycle, app_entry_after;
    uint64_t app_entries;
} harness_t;

static harness_t H;
/* compare registers as committed by their low-byte write (see hook_pwm_writes) */
#define N_OCR (N_TIMERS * 3)
static struct {
    avr_io_write_t c;
    void *param;
} ocr_orig[N_OCR];
static uint16_t ocr_committed[N_OCR];
static volatile sig_atomic_t g_stop, g_signo;
static volatile pid_t g_sender;

/* Who stopped us goes into the report: a stray kill is otherwise indistinguishable from a
 * normal end. */
static void on_signal(int sig, siginfo_t *info, void *ctx)
{
    (void)ctx;
    g_signo = sig;
    g_sender = info ? info->si_pid : 0;
    g_stop = 1;
}

static void die(const char *msg)
{
    fprintf(stderr, "exo-pil: %s\n", msg);
    exit(2);
}

static uint64_t wall_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000u + (uint64_t)t.tv_nsec;
}

/* ------------------------------------------------------------------ pseudo-terminal */

static void pty_open(void)
{
    H.master = posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK);
    if (H.master < 0 || grantpt(H.master) || unlockpt(H.master))
        die("cannot allocate a pseudo-terminal");
    if (ptsname_r(H.master, H.slave, sizeof H.slave))
        die("ptsname failed");
    /* On Linux termios set through the master apply to the slave: make it raw up front so a
     * reader that does not configure the port (cat, a test) sees the bytes unchanged. */
    struct termios t;
    if (tcgetattr(H.master, &t) == 0) {
        cfmakeraw(&t);
        tcsetattr(H.master, TCSANOW, &t);
    }
    /* Until the slave has been opened once the master reports no hang-up, so the first real
     * open would not be seen as an edge: open and close it once now. */
    int s = open(H.slave, O_RDWR | O_NOCTTY);
    if (s >= 0)
        close(s);
    /* Every open of the slave is an inotify IN_OPEN event, queued: a close and reopen
     * between two polls (avrdude, then the next tool) still resets the board. */
    H.inotify = inotify_init1(IN_NONBLOCK | IN_CLOEXEC);
    if (H.inotify >= 0 && inotify_add_watch(H.inotify, H.slave, IN_OPEN) < 0) {
        close(H.inotify);
        H.inotify = -1;
    }
    if (H.pty_link) {
        unlink(H.pty_link);
        if (symlink(H.slave, H.pty_link))
            die("cannot create the --pty-link symlink");
    }
    fprintf(stderr, "exo-pil: uart0 on %s\n", H.slave);
}

/* The master reports POLLHUP while no process holds the slave open: that edge is the
 * moment a real Mega sees DTR fall when the host opens /dev/ttyACM0. */
static void pty_service(void)
{
    struct pollfd p = {.fd = H.master, .events = POLLIN | POLLOUT};
    if (poll(&p, 1, 0) < 0)
        return;
    int open_now = !(p.revents & POLLHUP);
    if (H.inotify >= 0) {
        char ev[4096] __attribute__((aligned(__alignof__(struct inotify_event))));
        ssize_t n;
        while ((n = read(H.inotify, ev, sizeof ev)) > 0)
            for (char *q = ev; q < ev + n; q += sizeof(struct inotify_event) +
                                                 ((struct inotify_event *)q)->len)
                if ((((struct inotify_event *)q)->mask & IN_OPEN) && H.reset_on_open)
                    H.reset_pending = 1;
    } else if (open_now && !H.slave_open && H.reset_on_open) {
        H.reset_pending = 1;
    }
    if (!open_now && H.slave_open) {
        /* Bytes still queued for a host that left are lost, as they are on the board. */
        H.bytes_dropped += ring_len(&H.tx);
        H.tx.tail = H.tx.head;
    }
    H.slave_open = open_now;
    if (!open_now)
        return;
    if (p.revents & POLLIN) {
        uint8_t buf[4096];
        size_t room = UART_RING - 1 - ring_len(&H.rx);
        if (room > sizeof buf)
            room = sizeof buf;
        ssize_t n = read(H.master, buf, room);
        for (ssize_t i = 0; i < n; i++)
            ring_put(&H.rx, buf[i]);
    }
    while (ring_len(&H.tx)) {
        size_t n = ring_len(&H.tx);
        size_t contiguous = UART_RING - H.tx.tail;
        if (n > contiguous)
            n = contiguous;
        ssize_t w = write(H.master, H.tx.data + H.tx.tail, n);
        if (w <= 0)
            break;
        H.tx.tail = (H.tx.tail + (size_t)w) & (UART_RING - 1);
    }
}

static void uart_feed(void)
{
    avr_irq_t *in = avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    while (H.uart_xon && ring_len(&H.rx)) {
        uint8_t b = H.rx.data[H.rx.tail];
        H.rx.tail = (H.rx.tail + 1) & (UART_RING - 1);
        H.bytes_from_host++;
        avr_raise_irq(in, b);
    }
}

static void uart_out_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)param;
    if (!H.slave_open && !H.uart_pipe) {
        H.bytes_dropped++;
        return;
    }
    if (!ring_put(&H.tx, (uint8_t)value))
        H.bytes_dropped++;
    else
        H.bytes_to_host++;
}

static void uart_xon_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    H.uart_xon = 1;
    uart_feed();
}

static void uart_xoff_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    H.uart_xon = 0;
}

/* ------------------------------------------------------------------ ADC, all 16 channels */

static uint8_t adc_channel(void)
{
    uint8_t mux = H.avr->data[R_ADMUX] & 0x1F;
    if (H.avr->data[R_ADCSRB] & ADCSRB_MUX5)
        mux |= 0x20;
    /* Single-ended inputs: MUX5:0 = 0x00-0x07 -> ADC0-7, 0x20-0x27 -> ADC8-15 (table 26-4). */
    if (mux < 8)
        return mux;
    if (mux >= 0x20 && mux < 0x28)
        return (uint8_t)(8 + (mux - 0x20));
    return 0xFF;
}

/* simavr raises OUT_TRIGGER when a conversion starts: that is when the hardware samples. */
static void adc_start_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    (void)value;
    (void)param;
    uint8_t ch = adc_channel();
    H.adc_latched = ch < N_ADC ? H.adc_code[ch] : 0;
    H.adc_latched_valid = 1;
    H.adc_latched_ch = ch;
    H.adc_latched_ex = H.plant_steps ? (uint32_t)(H.plant_steps - 1) : 0;
    H.adc_conversions++;
    /* Where in the control period each channel is sampled, in substeps after the tick. */
    if (H.synced && H.tick_cycles && ch < N_ADC) {
        uint64_t idx = ((H.avr->cycle - H.sync_cycle) % H.tick_cycles) / H.substep;
        if (idx < 64)
            H.adc_phase[ch][idx]++;
    }
    if (ch >= 8 && ch < N_ADC)
        H.adc_high_channel_conversions++;
}

static uint8_t adc_read_hook(struct avr_t *avr, avr_io_addr_t addr, void *param)
{
    (void)param;
    if (H.adc_latched_ch < N_ADC)
        H.adc_read_ex[H.adc_latched_ch] = H.adc_latched_ex;
    uint16_t v = H.adc_latched & 0x3FF;
    if (avr->data[R_ADMUX] & ADMUX_ADLAR)
        v = (uint16_t)(v << 6);
    avr->data[R_ADCL] = (uint8_t)v;
    avr->data[R_ADCH] = (uint8_t)(v >> 8);
    return avr->data[addr];
}

/* ------------------------------------------------------------------ plant lockstep */

static void write_full(int fd, const uint8_t *b, size_t n)
{
    while (n) {
        ssize_t w = write(fd, b, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            die("plant pipe closed (write)");
        b += w;
        n -= (size_t)w;
    }
}

static int read_full(int fd, uint8_t *b, size_t n)
{
    while (n) {
        ssize_t r = read(fd, b, n);
        if (r < 0 && errno == EINTR)
            continue;
        if (r <= 0)
            return -1;
        b += r;
        n -= (size_t)r;
    }
    return 0;
}

static void put_u16(uint8_t **p, uint16_t v)
{
    (*p)[0] = (uint8_t)v;
    (*p)[1] = (uint8_t)(v >> 8);
    *p += 2;
}

static uint16_t reg16(uint16_t addr)
{
    return (uint16_t)(H.avr->data[addr] | (H.avr->data[addr + 1] << 8));
}

static void plant_exchange(void)
{
    uint8_t msg[TO_PLANT_LEN], *p = msg;
    uint32_t m = MSG_TO_PLANT_MAGIC;
    for (int i = 0; i < 4; i++)
        *p++ = (uint8_t)(m >> (8 * i));
    for (int i = 0; i < 8; i++)
        *p++ = (uint8_t)(H.avr->cycle >> (8 * i));
    for (int t = 0; t < N_TIMERS; t++) {
        uint16_t b = TIMER_BASE[t];
        *p++ = H.avr->data[b + 0];     /* TCCRnA */
        *p++ = H.avr->data[b + 1];     /* TCCRnB */
        put_u16(&p, ocr_committed[3 * t + 0]); /* OCRnA, as committed */
        put_u16(&p, ocr_committed[3 * t + 1]); /* OCRnB */
        put_u16(&p, ocr_committed[3 * t + 2]); /* OCRnC */
        put_u16(&p, reg16(b + 0x06)); /* ICRn */
    }
    for (int i = 0; i < N_PORTS; i++)
        *p++ = H.avr->data[PORT_ADDR[i]];
    for (int i = 0; i < N_PORTS; i++)
        *p++ = H.avr->data[PORT_ADDR[i] - 1];
    /* In --uart-pipe mode the firmware's bytes travel with the lockstep messages, so what the
     * host side sees is tied to simulated time, not to pipe scheduling. */
    uint16_t ntx = 0;
    if (H.uart_pipe) {
        size_t n = ring_len(&H.tx);
        ntx = (uint16_t)(n > MAX_PIPE_UART ? MAX_PIPE_UART : n);
    }
    put_u16(&p, ntx);
    write_full(H.plant_out, msg, sizeof msg);
    if (ntx) {
        uint8_t buf[MAX_PIPE_UART];
        for (uint16_t i = 0; i < ntx; i++) {
            buf[i] = H.tx.data[H.tx.tail];
            H.tx.tail = (H.tx.tail + 1) & (UART_RING - 1);
        }
        write_full(H.plant_out, buf, ntx);
    }

    uint8_t r[FROM_PLANT_LEN];
    if (read_full(H.plant_in, r, sizeof r))
        die("plant pipe closed (read)");
    uint32_t magic = (uint32_t)r[0] | (uint32_t)r[1] << 8 | (uint32_t)r[2] << 16 |
                     (uint32_t)r[3] << 24;
    if (magic != MSG_FROM_PLANT_MAGIC)
        die("plant answered with a bad magic number");
    for (int i = 0; i < N_ADC; i++)
        H.adc_code[i] = (uint16_t)(r[4 + 2 * i] | (r[5 + 2 * i] << 8));
    if (r[4 + 2 * N_ADC])
        H.plant_stop = 1;
    uint16_t nrx = (uint16_t)(r[5 + 2 * N_ADC] | (r[6 + 2 * N_ADC] << 8));
    if (nrx > MAX_PIPE_UART)
        die("plant sent more UART bytes than one exchange may carry");
    if (nrx) {
        uint8_t buf[MAX_PIPE_UART];
        if (read_full(H.plant_in, buf, nrx))
            die("plant pipe closed (read)");
        for (uint16_t i = 0; i < nrx; i++)
            if (!ring_put(&H.rx, buf[i]))
                die("UART receive ring overflow");
        uart_feed();
    }
    H.plant_steps++;
}

static avr_cycle_count_t plant_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)avr;
    (void)param;
    plant_exchange();
    return when + H.substep;
}

/* ------------------------------------------------------------------ host services */

static avr_cycle_count_t service_timer(struct avr_t *avr, avr_cycle_count_t when, void *param)
{
    (void)param;
    if (!H.uart_pipe)
        pty_service();
    uart_feed();
    if (H.realtime) {
        uint64_t sim = avr_cycles_to_nsec(avr, avr->cycle - H.realtime_cycle0);
        uint64_t wall = wall_ns() - ((uint64_t)H.wall0.tv_sec * 1000000000u +
                                     (uint64_t)H.wall0.tv_nsec);
        if (sim > wall + 1000000u) {
            uint64_t d = sim - wall;
            struct timespec ts = {.tv_sec = (time_t)(d / 1000000000u),
                                  .tv_nsec = (long)(d % 1000000000u)};
            nanosleep(&ts, NULL);
        }
    }
    /* Every millisecond of simulated time; at 1 Mbaud that is 100 bytes, well inside the
     * 64-byte UART FIFO refill the XON hook does in between. */
    return when + avr_usec_to_cycles(avr, 1000);
}

/* simavr's default sleep callback usleep()s for the simulated sleep time, which ties a
 * firmware that sleeps between ticks to wall time. Time is ours: --realtime throttles in
 * service_timer, otherwise a sleep costs no wall time at all. */
static void fast_sleep(struct avr_t *avr, avr_cycle_count_t how_long)
{
    (void)avr;
    (void)how_long;
}

/* ------------------------------------------------------------------ interrupt latency */

static void push_actuation(void)
{
    if (!H.tick_at || H.last_pwm_write < H.tick_at)
        return;
    if (H.n_act == H.cap_act) {
        H.cap_act = H.cap_act ? 2 * H.cap_act : 4096;
        H.act_lat = realloc(H.act_lat, H.cap_act * sizeof *H.act_lat);
        if (!H.act_lat)
            die("out of memory");
    }
    H.act_lat[H.n_act++] = (uint32_t)(H.last_pwm_write - H.tick_at);
}

static void int_pending_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    uintptr_t v = (uintptr_t)param;
    /* --sync-vector: the plant's grid starts at the firmware's first control tick, so every
     * tick falls on a lockstep boundary (as in SIL, where the plant steps tick to tick). */
    if (value && H.sync_vector && (int)v == H.sync_vector) {
        push_actuation();
        H.tick_at = H.avr->cycle;
    }
    if (value && H.sync_vector && (int)v == H.sync_vector && !H.synced && H.plant_in >= 0) {
        H.synced = 1;
        H.sync_cycle = H.avr->cycle;
        avr_cycle_timer_cancel(H.avr, plant_timer, NULL);
        plant_exchange();
        avr_cycle_timer_register(H.avr, H.substep, plant_timer, NULL);
    }
    /* Latency counts from a flag raised with its interrupt enabled (a UDRE flag waiting for
     * the firmware to set UDRIE is not a latency), in steady state (after the first step:
     * boot runs with interrupts off by design). */
    if (value && v < MAX_VECTORS && H.pending_at[v] == 0 && (!H.step_addr || H.n_steps)) {
        avr_int_vector_t *vec = NULL;
        for (int i = 0; i < H.avr->interrupts.vector_count; i++)
            if (H.avr->interrupts.vector[i] && H.avr->interrupts.vector[i]->vector == v)
                vec = H.avr->interrupts.vector[i];
        if (vec && avr_regbit_get(H.avr, vec->enable))
            H.pending_at[v] = H.avr->cycle ? H.avr->cycle : 1;
    }
}

static void int_running_hook(struct avr_irq_t *irq, uint32_t value, void *param)
{
    (void)irq;
    uintptr_t v = (uintptr_t)param;
    if (!value || v >= MAX_VECTORS)
        return;
    if (H.pending_at[v]) {
        uint64_t lat = H.avr->cycle - H.pending_at[v];
        if (lat > H.isr_worst[v])
            H.isr_worst[v] = lat;
    }
    H.pending_at[v] = 0;
    H.isr_count[v]++;
}

/* The compare registers as the timer holds them.  A 16-bit OCR is written high byte first
 * (to the TEMP register on the chip) and takes effect with the low byte; simavr stores the
 * high byte in place at once, so a snapshot between the two instructions would read a value
 * the hardware never has (new high, old low).  The harness wraps simavr's own low-byte
 * handler (rather than sharing the address: simavr 1.6 allows 4 shared addresses in all)
 * and records the pair when the low byte commits it. */

static uint16_t ocr_low_addr(int i) { return (uint16_t)(TIMER_BASE[i / 3] + 0x08 + 2 * (i % 3)); }

static void ocr_low_write(struct avr_t *avr, avr_io_addr_t addr, uint8_t v, void *param)
{
    int i = (int)(uintptr_t)param;
    if (ocr_orig[i].c)
        ocr_orig[i].c(avr, addr, v, ocr_orig[i].param);
    else
        avr->data[addr] = v;
    ocr_committed[i] = (uint16_t)(avr->data[addr] | (avr->data[addr + 1] << 8));
    if (i >= 3) /* timers 3, 4, 5 drive the bridges; timer 1 is the tick */
        H.last_pwm_write = avr->cycle;
}

static void hook_pwm_writes(void)
{
    for (int i = 0; i < N_OCR; i++) {
        avr_io_addr_t io = AVR_DATA_TO_IO(ocr_low_addr(i));
        ocr_orig[i].c = H.avr->io[io].w.c;
        ocr_orig[i].param = H.avr->io[io].w.param;
        H.avr->io[io].w.c = ocr_low_write;
        H.avr->io[io].w.param = (void *)(uintptr_t)i;
        ocr_committed[i] = (uint16_t)(H.avr->data[ocr_low_addr(i)] |
                                      (H.avr->data[ocr_low_addr(i) + 1] << 8));
    }
}

static void hook_interrupts(void)
{
    for (uintptr_t v = 1; v < MAX_VECTORS; v++) {
        avr_irq_t *irq = avr_get_interrupt_irq(H.avr, (uint8_t)v);
        if (!irq)
            continue;
        avr_irq_register_notify(irq + AVR_INT_IRQ_PENDING, int_pending_hook, (void *)v);
        avr_irq_register_notify(irq + AVR_INT_IRQ_RUNNING, int_running_hook, (void *)v);
    }
}

/* ------------------------------------------------------------------ set-up */

static void load_hex(const char *file)
{
    ihex_chunk_p chunks = NULL;
    int n = read_ihex_chunks(file, &chunks);
    if (n <= 0) {
        fprintf(stderr, "exo-pil: cannot read Intel hex %s\n", file);
        exit(2);
    }
    for (int i = 0; i < n; i++) {
        if (chunks[i].baseaddr + chunks[i].size > H.avr->flashend + 1)
            die("hex record outside the ATmega2560's flash");
        avr_loadcode(H.avr, chunks[i].data, chunks[i].size, chunks[i].baseaddr);
    }
    free_ihex_chunks(chunks);
}

/* simavr 1.6 appends .data right after .text in flash, but the linker places it at its own
 * load address (LMA), after any other flash section such as the .mmcu block AVR_MCU() adds.
 * The start-up code copies .data from the LMA, so with 1.6's layout every initialised
 * variable would read as garbage. Load every flash segment at its physical address, exactly
 * as avr-objcopy writes the .hex that is flashed. */
static void load_elf_segments(const char *file)
{
    if (elf_version(EV_CURRENT) == EV_NONE)
        die("libelf is unusable");
    int fd = open(file, O_RDONLY);
    if (fd < 0)
        die("cannot open the ELF");
    Elf *e = elf_begin(fd, ELF_C_READ, NULL);
    size_t n = 0;
    if (!e || elf_getphdrnum(e, &n))
        die("cannot read the ELF program headers");
    for (size_t i = 0; i < n; i++) {
        GElf_Phdr ph;
        if (!gelf_getphdr(e, (int)i, &ph) || ph.p_type != PT_LOAD || ph.p_filesz == 0)
            continue;
        if (ph.p_paddr >= DATA_OFFSET) /* SRAM (.bss) and EEPROM (0x810000) images */
            continue;
        if (ph.p_paddr + ph.p_filesz > (uint64_t)H.avr->flashend + 1)
            die("ELF segment outside the ATmega2560's flash");
        if (pread(fd, H.avr->flash + ph.p_paddr, ph.p_filesz, (off_t)ph.p_offset) !=
            (ssize_t)ph.p_filesz)
            die("short read from the ELF");
    }
    elf_end(e);
    close(fd);
}

static int cmp_sym(const void *a, const void *b)
{
    const sym_t *x = a, *y = b;
    return (x->addr > y->addr) - (x->addr < y->addr);
}

/* Functions and objects from the ELF's symbol table, with their sizes (simavr's own table
 * has neither sizes nor types). */
static void load_elf_symbols(const char *file)
{
    int fd = open(file, O_RDONLY);
    Elf *e = fd >= 0 ? elf_begin(fd, ELF_C_READ, NULL) : NULL;
    if (!e)
        die("cannot read the ELF symbols");
    Elf_Scn *scn = NULL;
    while ((scn = elf_nextscn(e, scn)) != NULL) {
        GElf_Shdr sh;
        if (!gelf_getshdr(scn, &sh) || sh.sh_type != SHT_SYMTAB)
            continue;
        Elf_Data *d = elf_getdata(scn, NULL);
        size_t n = sh.sh_entsize ? sh.sh_size / sh.sh_entsize : 0;
        H.funcs = calloc(n + 1, sizeof *H.funcs);
        H.objs = calloc(n + 1, sizeof *H.objs);
        if (!H.funcs || !H.objs)
            die("out of memory");
        for (size_t i = 0; i < n; i++) {
            GElf_Sym sym;
            if (!gelf_getsym(d, (int)i, &sym))
                continue;
            const char *name = elf_strptr(e, sh.sh_link, sym.st_name);
            if (!name || !*name)
                continue;
            int type = GELF_ST_TYPE(sym.st_info);
            sym_t *t = NULL;
            /* libgcc's assembler routines (__mulsi3, __udivmodsi4, ...) are NOTYPE labels. */
            /* Absolute NOTYPE symbols (__stack = RAMEND, sizes) are numbers, not code. */
            if ((type == STT_FUNC || type == STT_NOTYPE) && sym.st_value < DATA_OFFSET &&
                sym.st_shndx != SHN_ABS && strncmp(name, ".L", 2))
                t = &H.funcs[H.n_funcs++];
            else if (type == STT_OBJECT || type == STT_NOTYPE)
                t = &H.objs[H.n_objs++];
            if (!t)
                continue;
            t->addr = (uint32_t)sym.st_value;
            t->size = (uint32_t)sym.st_size;
            snprintf(t->name, sizeof t->name, "%s", name);
        }
    }
    elf_end(e);
    close(fd);
    qsort(H.funcs, H.n_funcs, sizeof *H.funcs, cmp_sym);
    H.func_cycles = calloc(H.n_funcs + 1, sizeof *H.func_cycles);
    H.cur_func_cycles = calloc(H.n_funcs + 1, sizeof *H.cur_func_cycles);
    H.max_func_cycles = calloc(H.n_funcs + 1, sizeof *H.max_func_cycles);
    if (!H.func_cycles || !H.cur_func_cycles || !H.max_func_cycles)
        die("out of memory");
}

/* Index of the function holding byte address pc, or n_funcs when none does. */
static size_t func_at(uint32_t pc)
{
    size_t lo = 0, hi = H.n_funcs;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (H.funcs[mid].addr <= pc)
            lo = mid + 1;
        else
            hi = mid;
    }
    if (lo == 0)
        return H.n_funcs;
    /* A sized symbol covers its bytes; an unsized label runs to the next symbol. */
    size_t i = lo - 1;
    while (i > 0 && H.funcs[i].size == 0 && H.funcs[i - 1].addr == H.funcs[i].addr)
        i--;
    const sym_t *f = &H.funcs[i];
    if (f->size)
        return pc < f->addr + f->size ? i : H.n_funcs;
    return i;
}

static const sym_t *find_obj(const char *name)
{
    for (size_t i = 0; i < H.n_objs; i++)
        if (!strcmp(H.objs[i].name, name))
            return &H.objs[i];
    return NULL;
}

static void find_symbols(void)
{
    if (!H.have_elf)
        return;
    load_elf_symbols(H.elf);
    for (size_t i = 0; i < H.n_funcs; i++)
        if (H.step_symbol && !strcmp(H.funcs[i].name, H.step_symbol))
            H.step_addr = H.funcs[i].addr;
    const sym_t *heap = find_obj("__heap_start");
    if (!heap)
        heap = find_obj("_end");
    if (heap)
        H.heap_start = heap->addr >= DATA_OFFSET ? heap->addr - DATA_OFFSET : heap->addr;
    if (H.step_symbol && !H.step_addr) {
        fprintf(stderr, "exo-pil: symbol %s not found in %s\n", H.step_symbol, H.elf);
        exit(2);
    }
    for (size_t i = 0; i < H.n_read_syms; i++) {
        const sym_t *o = find_obj(H.read_syms[i]);
        if (!o || o->addr < DATA_OFFSET || o->size == 0 || o->size > 8) {
            fprintf(stderr, "exo-pil: --read-symbol %s: no SRAM object of 1..8 bytes by that "
                            "name in %s\n", H.read_syms[i], H.elf);
            exit(2);
        }
    }
}

static void arm_timers(void)
{
    avr_cycle_timer_register(H.avr, avr_usec_to_cycles(H.avr, 1000), service_timer, NULL);
    if (H.plant_in >= 0 && (!H.sync_vector || H.synced))
        avr_cycle_timer_register(H.avr, H.substep, plant_timer, NULL);
}

static void configure_uart(void)
{
    uint32_t f = 0;
    avr_ioctl(H.avr, AVR_IOCTL_UART_GET_FLAGS('0'), &f);
    /* No console echo, and no usleep() when the firmware polls RXC: wall time is ours. */
    f &= ~(uint32_t)(AVR_UART_FLAG_STDIO | AVR_UART_FLAG_POLL_SLEEP);
    avr_ioctl(H.avr, AVR_IOCTL_UART_SET_FLAGS('0'), &f);
}

static void cpu_reset(int external)
{
    avr_reset(H.avr);
    H.avr->pc = H.avr->reset_pc;
    if (external)
        H.avr->data[R_MCUSR] |= MCUSR_EXTRF;
    H.rx.tail = H.rx.head; /* a reset does not undo bytes on the wire, but none are in flight */
    H.uart_xon = 1;
    configure_uart();
    memset(H.pending_at, 0, sizeof H.pending_at);
    H.in_step = 0;
    H.realtime_cycle0 = H.reset_cycle = H.avr->cycle;
    H.boot_watch = H.bootloader != NULL;
    clock_gettime(CLOCK_MONOTONIC, &H.wall0);
    arm_timers();
    H.resets++;
}

static void setup(void)
{
    H.avr = avr_make_mcu_by_name(MCU_NAME);
    if (!H.avr)
        die("simavr has no " MCU_NAME);
    avr_init(H.avr);
    H.avr->frequency = F_CPU_HZ;
    H.avr->vcc = H.avr->avcc = H.avr->aref = 5000;
    H.avr->log = LOG_ERROR;
    H.avr->sleep = fast_sleep;
    /* The Mega's fuses as shipped: low 0xFF, high 0xD8 (BOOTRST, 4 KW boot), ext 0xFD. */
    H.avr->fuse[0] = 0xFF;
    H.avr->fuse[1] = 0xD8;
    H.avr->fuse[2] = 0xFD;

    if (H.elf) {
        if (elf_read_firmware(H.elf, &H.fw)) {
            fprintf(stderr, "exo-pil: cannot read ELF %s\n", H.elf);
            exit(2);
        }
        if (H.fw.mmcu[0] && strcmp(H.fw.mmcu, MCU_NAME)) {
            fprintf(stderr, "exo-pil: %s is built for %s, not " MCU_NAME "\n", H.elf, H.fw.mmcu);
            exit(2);
        }
        H.have_elf = 1;
        H.fw.frequency = F_CPU_HZ;
        avr_load_firmware(H.avr, &H.fw);
        load_elf_segments(H.elf);
        H.avr->frequency = F_CPU_HZ;
    }
    if (H.hex)
        load_hex(H.hex);
    if (H.bootloader) {
        load_hex(H.bootloader);
        H.avr->reset_pc = BOOT_SECTION_BYTE_ADDR;
    }
    /* An image loaded from hex gives simavr no code end; without one it reports every jump
     * into erased flash as a crash, which on the board is a harmless walk to the boot loader. */
    if (H.hex || H.bootloader)
        H.avr->codeend = H.avr->flashend;
    find_symbols();

    avr_irq_t *uirq = avr_io_getirq(H.avr, AVR_IOCTL_UART_GETIRQ('0'), 0);
    avr_irq_register_notify(uirq + UART_IRQ_OUTPUT, uart_out_hook, NULL);
    avr_irq_register_notify(uirq + UART_IRQ_OUT_XON, uart_xon_hook, NULL);
    avr_irq_register_notify(uirq + UART_IRQ_OUT_XOFF, uart_xoff_hook, NULL);

    avr_irq_t *airq = avr_io_getirq(H.avr, AVR_IOCTL_ADC_GETIRQ, 0);
    avr_irq_register_notify(airq + ADC_IRQ_OUT_TRIGGER, adc_start_hook, NULL);
    /* simavr 1.6's ADCL/ADCH handlers index an 8-entry table; the harness serves the result
     * registers itself. The io table is public in sim_avr.h, so take the slot directly. */
    H.avr->io[AVR_DATA_TO_IO(R_ADCL)].r.c = adc_read_hook;
    H.avr->io[AVR_DATA_TO_IO(R_ADCL)].r.param = NULL;
    H.avr->io[AVR_DATA_TO_IO(R_ADCH)].r.c = adc_read_hook;
    H.avr->io[AVR_DATA_TO_IO(R_ADCH)].r.param = NULL;
    for (int i = 0; i < N_ADC; i++)
        H.adc_code[i] = H.adc_const;

    hook_interrupts();
    hook_pwm_writes();
    if (!H.uart_pipe)
        pty_open();
    H.min_sp = 0xFFFF;
    cpu_reset(0);
    H.resets = 0;
    H.avr->data[R_MCUSR] = 0x01; /* power-on reset */
    /* The plant's state at t = 0 is what the first conversions see. */
    if (H.plant_in >= 0)
        plant_exchange();
}

/* ------------------------------------------------------------------ report */

static int cmp_u32(const void *a, const void *b)
{
    uint32_t x = *(const uint32_t *)a, y = *(const uint32_t *)b;
    return (x > y) - (x < y);
}

static int cmp_prof(const void *a, const void *b)
{
    uint64_t x = H.func_cycles[*(const size_t *)a], y = H.func_cycles[*(const size_t *)b];
    return (x < y) - (x > y);
}

static int cmp_prof_max(const void *a, const void *b)
{
    uint32_t x = H.max_func_cycles[*(const size_t *)a], y = H.max_func_cycles[*(const size_t *)b];
    return (x < y) - (x > y);
}

static void write_report(const char *reason, double wall_s)
{
    struct timespec c1;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &c1);
    double cpu_s = (double)(c1.tv_sec - H.cpu0.tv_sec) + 1e-9 * (double)(c1.tv_nsec - H.cpu0.tv_nsec);
    FILE *f = H.report ? fopen(H.report, "w") : stderr;
    if (!f)
        die("cannot write the report");
    double mcps = wall_s > 0 ? (double)H.avr->cycle / wall_s / 1e6 : 0.0;
    fprintf(f, "{\n  \"exit\": \"%s\",\n  \"cycles\": %llu,\n  \"wall_s\": %.6f,\n", reason,
            (unsigned long long)H.avr->cycle, wall_s);
    fprintf(f, "  \"mcycles_per_s\": %.3f,\n  \"f_cpu\": %u,\n  \"pc\": %u,\n", mcps, F_CPU_HZ,
            (unsigned)H.avr->pc);
    /* Per CPU second as well: the wall figure drops when other work shares the cores. */
    fprintf(f, "  \"cpu_s\": %.6f,\n  \"mcycles_per_cpu_s\": %.3f,\n", cpu_s,
            cpu_s > 0 ? (double)H.avr->cycle / cpu_s / 1e6 : 0.0);
    fprintf(f, "  \"signal\": {\"number\": %d, \"sender_pid\": %d},\n", (int)g_signo,
            (int)g_sender);
    fprintf(f, "  \"resets\": %llu,\n  \"pty\": \"%s\",\n", (unsigned long long)H.resets, H.slave);
    fprintf(f, "  \"uart\": {\"to_host\": %llu, \"from_host\": %llu, \"dropped\": %llu},\n",
            (unsigned long long)H.bytes_to_host, (unsigned long long)H.bytes_from_host,
            (unsigned long long)H.bytes_dropped);
    fprintf(f, "  \"adc\": {\"conversions\": %llu, \"channels_8_15\": %llu},\n",
            (unsigned long long)H.adc_conversions,
            (unsigned long long)H.adc_high_channel_conversions);
    fprintf(f, "  \"adc_phase\": [");
    for (int ch = 0; ch < N_ADC; ch++) {
        fprintf(f, "%s[", ch ? ", " : "");
        size_t n = H.tick_cycles && H.substep ? (size_t)((H.tick_cycles + H.substep - 1) / H.substep) : 0;
        for (size_t i = 0; i < n && i < 64; i++)
            fprintf(f, "%s%u", i ? ", " : "", H.adc_phase[ch][i]);
        fprintf(f, "]");
    }
    fprintf(f, "],\n");
    fprintf(f, "  \"plant_steps\": %llu,\n  \"sync_cycle\": %llu,\n",
            (unsigned long long)H.plant_steps, (unsigned long long)H.sync_cycle);
    fprintf(f, "  \"boot\": {\"app_entries\": %llu, \"app_entry_after_reset_cycles\": %llu},\n",
            (unsigned long long)H.app_entries, (unsigned long long)H.app_entry_after);

    uint32_t smin = 0, smed = 0, smax = 0;
    uint64_t ssum = 0;
    if (H.n_steps) {
        for (size_t i = 0; i < H.n_steps; i++)
            ssum += H.step_cycles[i];
        qsort(H.step_cycles, H.n_steps, sizeof *H.step_cycles, cmp_u32);
        smin = H.step_cycles[0];
        smed = H.step_cycles[H.n_steps / 2];
        smax = H.step_cycles[H.n_steps - 1];
    }
    fprintf(f, "  \"step\": {\"symbol\": \"%s\", \"addr\": %u, \"count\": %zu, \"min\": %u, "
               "\"median\": %u, \"max\": %u, \"total\": %llu},\n",
            H.step_symbol ? H.step_symbol : "", (unsigned)H.step_addr, H.n_steps, smin, smed,
            smax, (unsigned long long)ssum);

    uint32_t amin = 0, amed = 0, amax = 0;
    if (H.n_act) {
        qsort(H.act_lat, H.n_act, sizeof *H.act_lat, cmp_u32);
        amin = H.act_lat[0];
        amed = H.act_lat[H.n_act / 2];
        amax = H.act_lat[H.n_act - 1];
    }
    fprintf(f, "  \"step_start_latency_max\": %llu,\n  \"steps_past_next_tick\": %llu,\n",
            (unsigned long long)H.step_start_lat_max, (unsigned long long)H.steps_past_next_tick);
    fprintf(f, "  \"actuation_latency\": {\"count\": %zu, \"min\": %u, \"median\": %u, "
               "\"max\": %u},\n", H.n_act, amin, amed, amax);
    fprintf(f, "  \"step_profile\": [");
    if (H.func_cycles && H.n_steps) {
        size_t *idx = malloc((H.n_funcs + 1) * sizeof *idx);
        if (!idx)
            die("out of memory");
        for (size_t i = 0; i <= H.n_funcs; i++)
            idx[i] = i;
        qsort(idx, H.n_funcs + 1, sizeof *idx, cmp_prof);
        for (size_t i = 0; i < 25 && i <= H.n_funcs && H.func_cycles[idx[i]]; i++)
            fprintf(f, "%s{\"function\": \"%s\", \"cycles_per_step\": %.1f}", i ? ", " : "",
                    idx[i] < H.n_funcs ? H.funcs[idx[i]].name : "?",
                    (double)H.func_cycles[idx[i]] / (double)H.n_steps);
        fprintf(f, "],\n  \"max_step_profile\": [");
        qsort(idx, H.n_funcs + 1, sizeof *idx, cmp_prof_max);
        for (size_t i = 0; i < 25 && i <= H.n_funcs && H.max_func_cycles[idx[i]]; i++)
            fprintf(f, "%s{\"function\": \"%s\", \"cycles\": %u}", i ? ", " : "",
                    idx[i] < H.n_funcs ? H.funcs[idx[i]].name : "?",
                    (unsigned)H.max_func_cycles[idx[i]]);
        free(idx);
    } else {
        fprintf(f, "],\n  \"max_step_profile\": [");
    }
    fprintf(f, "],\n");
    fprintf(f, "  \"symbols\": {");
    for (size_t i = 0; i < H.n_read_syms; i++) {
        const sym_t *o = find_obj(H.read_syms[i]);
        uint64_t v = 0;
        for (uint32_t b = 0; o && b < o->size; b++)
            v |= (uint64_t)H.avr->data[o->addr - DATA_OFFSET + b] << (8 * b);
        fprintf(f, "%s\"%s\": %llu", i ? ", " : "", H.read_syms[i], (unsigned long long)v);
    }
    fprintf(f, "},\n");
    fprintf(f, "  \"interrupts\": {");
    int first = 1;
    for (int v = 1; v < MAX_VECTORS; v++) {
        if (!H.isr_count[v])
            continue;
        fprintf(f, "%s\"%d\": {\"count\": %llu, \"worst_latency\": %llu}", first ? "" : ", ", v,
                (unsigned long long)H.isr_count[v], (unsigned long long)H.isr_worst[v]);
        first = 0;
    }
    fprintf(f, "},\n");

    /* Painted stack: the first byte above the heap start that lost the paint is as deep as the
     * stack ever went (from the firmware's own paint, so it covers the time before the harness
     * could watch, and is what the firmware itself would report). */
    long painted_depth = -1;
    if (H.paint_byte >= 0 && H.heap_start >= SRAM_START && H.heap_start <= RAMEND_ADDR) {
        uint32_t a = H.heap_start;
        while (a <= RAMEND_ADDR && H.avr->data[a] == (uint8_t)H.paint_byte)
            a++;
        painted_depth = (long)(RAMEND_ADDR - a + 1);
    }
    fprintf(f, "  \"stack\": {\"min_sp\": %u, \"max_depth\": %u, \"heap_start\": %u, "
               "\"painted_depth\": %ld, \"paint_byte\": %d}\n}\n",
            (unsigned)H.min_sp, H.min_sp <= RAMEND_ADDR ? (unsigned)(RAMEND_ADDR - H.min_sp) : 0u,
            (unsigned)H.heap_start, painted_depth, H.paint_byte);
    if (f != stderr)
        fclose(f);
}

/* ------------------------------------------------------------------ main */

static void usage(void)
{
    fprintf(stderr,
            "usage: exo-pil [--elf FILE] [--hex FILE] [--bootloader HEX] [--pty-link PATH]\n"
            "               [--reset-on-open] [--realtime] [--cycles N] [--seconds S]\n"
            "               [--plant-fds IN,OUT] [--substep CYCLES] [--adc-const CODE]\n"
            "               [--step-symbol NAME] [--paint-byte B] [--report FILE]\n"
            "               [--uart-pipe] [--read-symbol NAME]... [--sync-vector N]\n"
            "               [--tick-cycles N] [--provenance FILE]\n");
    exit(2);
}

int main(int argc, char **argv)
{
    static const struct option opts[] = {
        {"elf", required_argument, 0, 'e'},         {"hex", required_argument, 0, 'x'},
        {"bootloader", required_argument, 0, 'b'},  {"pty-link", required_argument, 0, 'l'},
        {"reset-on-open", no_argument, 0, 'r'},     {"realtime", no_argument, 0, 't'},
        {"cycles", required_argument, 0, 'c'},      {"seconds", required_argument, 0, 's'},
        {"plant-fds", required_argument, 0, 'p'},   {"substep", required_argument, 0, 'n'},
        {"adc-const", required_argument, 0, 'a'},   {"step-symbol", required_argument, 0, 'y'},
        {"paint-byte", required_argument, 0, 'k'},  {"report", required_argument, 0, 'o'},
        {"uart-pipe", no_argument, 0, 'u'},         {"read-symbol", required_argument, 0, 'R'},
        {"sync-vector", required_argument, 0, 'V'}, {"tick-cycles", required_argument, 0, 'T'},
        {"provenance", required_argument, 0, 'P'},  {0, 0, 0, 0}};
    H.plant_in = H.plant_out = -1;
    H.paint_byte = -1;
    H.substep = F_CPU_HZ / 2000; /* 0.5 ms */
    int c;
    while ((c = getopt_long(argc, argv, "", opts, NULL)) != -1) {
        switch (c) {
        case 'e': H.elf = optarg; break;
        case 'x': H.hex = optarg; break;
        case 'b': H.bootloader = optarg; break;
        case 'l': H.pty_link = optarg; break;
        case 'r': H.reset_on_open = 1; break;
        case 't': H.realtime = 1; break;
        case 'c': H.max_cycles = strtoull(optarg, NULL, 0); break;
        case 's': H.max_cycles = (uint64_t)(strtod(optarg, NULL) * F_CPU_HZ); break;
        case 'p':
            if (sscanf(optarg, "%d,%d", &H.plant_in, &H.plant_out) != 2)
                usage();
            break;
        case 'n': H.substep = strtoull(optarg, NULL, 0); break;
        case 'a': H.adc_const = (uint16_t)strtoul(optarg, NULL, 0); break;
        case 'y': H.step_symbol = optarg; break;
        case 'k': H.paint_byte = (int)strtol(optarg, NULL, 0); break;
        case 'o': H.report = optarg; break;
        case 'u': H.uart_pipe = 1; break;
        case 'V': H.sync_vector = (int)strtol(optarg, NULL, 0); break;
        case 'T': H.tick_cycles = strtoull(optarg, NULL, 0); break;
        case 'P': H.provenance = optarg; break;
        case 'R':
            if (H.n_read_syms == sizeof H.read_syms / sizeof H.read_syms[0])
                die("too many --read-symbol options");
            H.read_syms[H.n_read_syms++] = optarg;
            break;
        default: usage();
        }
    }
    if (!H.elf && !H.hex && !H.bootloader)
        usage();
    if (H.step_symbol && !H.elf)
        die("--step-symbol needs --elf (symbols come from the ELF)");
    if (H.substep == 0)
        die("--substep must be positive");
    if (H.uart_pipe && H.plant_in < 0)
        die("--uart-pipe needs --plant-fds");

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_sigaction = on_signal;
    sa.sa_flags = SA_SIGINFO;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGHUP, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    if (H.provenance && !(H.prov = fopen(H.provenance, "wb")))
        die("cannot write the --provenance file");
    setup();

    const char *reason = "cycles";
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &H.cpu0);
    uint64_t t0 = wall_ns();
    for (;;) {
        int st = avr_run(H.avr);
        uint16_t sp = (uint16_t)(H.avr->data[R_SPL] | (H.avr->data[R_SPH] << 8));
        if (sp < H.min_sp && sp >= SRAM_START)
            H.min_sp = sp;
        if (H.boot_watch && H.avr->pc < BOOT_SECTION_BYTE_ADDR) {
            H.boot_watch = 0;
            H.app_entries++;
            H.app_entry_after = H.avr->cycle - H.reset_cycle;
        }
        if (H.step_addr) {
            if (H.in_step) {
                /* Charge the cycles since the last instruction to where it ran. */
                H.func_cycles[H.prof_func] += H.avr->cycle - H.prof_last;
                H.cur_func_cycles[H.prof_func] += (uint32_t)(H.avr->cycle - H.prof_last);
                H.prof_last = H.avr->cycle;
                H.prof_func = func_at(H.avr->pc);
            }
            if (!H.in_step && H.avr->pc == H.step_addr) {
                H.in_step = 1;
                H.step_sp = sp;
                H.step_t0 = H.prof_last = H.avr->cycle;
                H.step_tick = H.tick_at;
                if (H.tick_at && H.avr->cycle - H.tick_at > H.step_start_lat_max)
                    H.step_start_lat_max = H.avr->cycle - H.tick_at;
                H.prof_func = func_at(H.avr->pc);
            } else if (H.in_step && sp > H.step_sp) {
                /* The return address popped: the call is over. */
                if (H.n_steps == H.cap_steps) {
                    H.cap_steps = H.cap_steps ? 2 * H.cap_steps : 4096;
                    H.step_cycles = realloc(H.step_cycles, H.cap_steps * sizeof *H.step_cycles);
                    if (!H.step_cycles)
                        die("out of memory");
                }
                H.step_cycles[H.n_steps++] = (uint32_t)(H.avr->cycle - H.step_t0);
                if (H.step_cycles[H.n_steps - 1] > H.max_step) {
                    H.max_step = H.step_cycles[H.n_steps - 1];
                    memcpy(H.max_func_cycles, H.cur_func_cycles,
                           (H.n_funcs + 1) * sizeof *H.max_func_cycles);
                }
                memset(H.cur_func_cycles, 0, (H.n_funcs + 1) * sizeof *H.cur_func_cycles);
                /* --provenance: per step, its start cycle and, per channel, the exchange whose
                 * code the step could have read last (what the ADC ISR had fetched). */
                if (H.prov) {
                    uint64_t t0 = H.step_t0;
                    fwrite(&t0, sizeof t0, 1, H.prov);
                    fwrite(H.adc_read_ex, sizeof H.adc_read_ex, 1, H.prov);
                }
                /* The next tick came while this step still ran: it is served late or lost. */
                if (H.step_tick && H.tick_cycles && H.avr->cycle > H.step_tick + H.tick_cycles)
                    H.steps_past_next_tick++;
                H.in_step = 0;
            }
        }
        if (st == cpu_Done) {
            reason = "done";
            break;
        }
        if (st == cpu_Crashed) {
            reason = "crashed";
            break;
        }
        if (H.max_cycles && H.avr->cycle >= H.max_cycles)
            break;
        if (g_stop) {
            reason = "signal";
            break;
        }
        if (H.plant_stop) {
            reason = "plant";
            break;
        }
        if (H.reset_pending) {
            H.reset_pending = 0;
            cpu_reset(1);
        }
    }
    if (!H.uart_pipe)
        pty_service(); /* the last bytes the firmware sent */
    else if (strcmp(reason, "signal"))
        plant_exchange(); /* the same, through the pipe; the plant's answer is moot */
    double wall_s = (double)(wall_ns() - t0) / 1e9;
    if (H.prov)
        fclose(H.prov);
    write_report(reason, wall_s);
    if (H.pty_link && !H.uart_pipe)
        unlink(H.pty_link);
    return !strcmp(reason, "crashed") ? 1 : 0;
}
