/* Runs a PIL build of the firmware (make avr PIL=1) in simavr and measures each control step
 * exactly: the cycles from the entry of exo_app_tick to the return into main.  Prints the
 * number of steps, min / median / max cycles, and the painted stack's free bytes as the
 * firmware measured them (hal_avr_stack_free).  A measuring aid for the firmware's tests and
 * report; the full PIL harness (plant, UART bridge, ADC 8-15) is hil/pil.
 *
 * usage: avr_cycles ELF MS ENTRY_PC RETURN_PC STACK_FREE_ADDR   (byte addresses, data
 * address without the 0x800000 offset) */
#include <stdio.h>
#include <stdlib.h>

#include <simavr/sim_avr.h>
#include <simavr/sim_elf.h>

#define MAX_STEPS 100000

static unsigned long long steps[MAX_STEPS];

static int cmp(const void *a, const void *b) {
    unsigned long long x = *(const unsigned long long *)a, y = *(const unsigned long long *)b;
    return x < y ? -1 : x > y;
}

int main(int argc, char **argv) {
    if (argc != 6) {
        fprintf(stderr, "usage: %s ELF MS ENTRY_PC RETURN_PC STACK_FREE_ADDR\n", argv[0]);
        return 2;
    }
    static elf_firmware_t f; /* zero-initialised */
    if (elf_read_firmware(argv[1], &f) != 0) {
        fprintf(stderr, "cannot read %s\n", argv[1]);
        return 2;
    }
    avr_t *avr = avr_make_mcu_by_name(f.mmcu);
    if (!avr) {
        fprintf(stderr, "unknown mcu '%s' (is the ELF a PIL build with AVR_MCU?)\n", f.mmcu);
        return 2;
    }
    avr_init(avr);
    avr_load_firmware(avr, &f);
    unsigned long long end = strtoull(argv[2], 0, 0) * 16000ull;
    unsigned long entry = strtoul(argv[3], 0, 0), ret = strtoul(argv[4], 0, 0);
    unsigned long a_free = strtoul(argv[5], 0, 0);
    unsigned long long t0 = 0;
    int n = 0, state = cpu_Running;
    while (avr->cycle < end && state != cpu_Done && state != cpu_Crashed) {
        state = avr_run(avr);
        if (avr->pc == entry) {
            t0 = avr->cycle;
        } else if (avr->pc == ret && t0 && n < MAX_STEPS) {
            steps[n++] = avr->cycle - t0;
            t0 = 0;
        }
    }
    if (n == 0) {
        fprintf(stderr, "no control step completed (state %d)\n", state);
        return 1;
    }
    unsigned free_bytes = (unsigned)avr->data[a_free] | ((unsigned)avr->data[a_free + 1] << 8);
    qsort(steps, (size_t)n, sizeof steps[0], cmp);
    printf("steps %d min %llu median %llu max %llu stack_free %u state %d\n", n, steps[0],
           steps[n / 2], steps[n - 1], free_bytes, state);
    return state == cpu_Crashed ? 1 : 0;
}
