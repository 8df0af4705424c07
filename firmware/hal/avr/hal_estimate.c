/* The estimator of every sensor (hal.h: hal_estimate) in assembly: 143 cycles a sensor
 * inside the window with nothing clamped (POS_SHIFT 5), where avr-gcc's C (exo_sat_add16,
 * hal_mul_q16 inline, the constants in a struct) took ~280.  The portable reference in the
 * SIL back end (hal/sil/hal_estimate.c) computes the same bits;
 * tests/test_firmware_avr_arith.py runs both on the same cases.  Why this shape:
 * - unrolled over the sensors (.rept), the sensor's index an assembler constant (first_bad),
 *   no loop counter: every register is taken;
 * - the 16 x 16 products are round(s * k / 2^16) from 4 hardware multiplies, 20 cycles: the
 *   signed operand's high byte and the constants must be in r16-r23 for MULSU, so tsv, a, b
 *   stay there and v's or r's high byte is in r23;
 * - the constants used more than once a sensor (the position limits) and the window are in
 *   registers; adc_zero is read from the struct (LDD, Z+k) where it is used, 2 cycles a
 *   byte: no register is left for it;
 * - each saturation is a branch-free common path (12 cycles) with the rare clamps inline
 *   after it, so that no branch needs a far target;
 * - the velocity's clamp is INT16_MAX (hal.h): the overflow test alone, 7 cycles (20 with a
 *   limit pair read from memory);
 * - x and v through Y (v at Y + 2 EXO_NMASS, LDD/STD), the counts through X (LD X+);
 * - the registers are named in the text and clobbered, not operands: asm takes at most 30. */
#include "hal.h"

#include <stddef.h>

#if EXO_POS_SHIFT < 4
/* the quantiser's POS_SHIFT holds twice the window's half-width (at most 1023 counts of the
 * 10-bit ADC) in int16: 4 or more */
#error "hal_estimate's shift expects EXO_POS_SHIFT >= 4"
#endif
#if 2u * EXO_NMASS + 1u > 63u
#error "the velocities must lie within LDD's 63-byte displacement of the positions"
#endif

/* Registers (pairs low, high).  tsv, a, b and the high byte of the signed factor (C_H)
 * in r16-r23, MULSU's operands; C also takes LDI/CPI/ANDI. */
#define PL_L "r2"
#define PL_H "r3"
#define NPL_L "r4"
#define NPL_H "r5"
#define LO_L "r6"
#define LO_H "r7"
#define HI_L "r8"
#define HI_H "r9"
#define ZR "r10"
#define T1 "r11"
#define RES_L "r12"
#define RES_H "r13"
#define XX_L "r14"
#define XX_H "r15"
#define TSV_L "r16"
#define TSV_H "r17"
#define KA_L "r18"
#define KA_H "r19"
#define KB_L "r20"
#define KB_H "r21"
#define C_L "r22"
#define C_H "r23"
#define V_L "r24"
#define V_H "r25"

/* RES = floor((s * k + 2^15) / 2^16), s = (sh, sl) signed, k unsigned: bytes 2-3 from
 * sh * kh, the two cross products at byte 1 (MULSU's carry is the sign of its product), the
 * high byte of sl * kl, then the rounding bit (bit 15). 20 cycles. */
#define MULQ16(sl, sh, k) \
    "mul " sl ", " k##_L "\n\t" \
    "mov " T1 ", r1\n\t" \
    "mulsu " sh ", " k##_H "\n\t" \
    "movw " RES_L ", r0\n\t" \
    "mul " sl ", " k##_H "\n\t" \
    "add " T1 ", r0\n\t" \
    "adc " RES_L ", r1\n\t" \
    "adc " RES_H ", " ZR "\n\t" \
    "mulsu " sh ", " k##_L "\n\t" \
    "sbc " RES_H ", " ZR "\n\t" \
    "add " T1 ", r0\n\t" \
    "adc " RES_L ", r1\n\t" \
    "adc " RES_H ", " ZR "\n\t" \
    "lsl " T1 "\n\t" \
    "adc " RES_L ", " ZR "\n\t" \
    "adc " RES_H ", " ZR "\n\t"

/* d = sat(d + RES, lim) with lim and -lim in register pairs: on an int16 overflow the
 * wrapped sum has the sign opposite to the operands' (then +-lim by d's sign).  12 cycles
 * when nothing clamps. */
#define SAT(d, lim, nlim) \
    "add " d##_L ", " RES_L "\n\t" \
    "adc " d##_H ", " RES_H "\n\t" \
    "brvc 1f\n\t" \
    "sbrc " d##_H ", 7\n\t" \
    "rjmp 4f\n\t" \
    "movw " d##_L ", " nlim##_L "\n\t" \
    "rjmp 3f\n\t" \
    "4:\n\t" \
    "movw " d##_L ", " lim##_L "\n\t" \
    "rjmp 3f\n\t" \
    "1:\n\t" \
    "cp " lim##_L ", " d##_L "\n\t" \
    "cpc " lim##_H ", " d##_H "\n\t" \
    "brge 2f\n\t" \
    "movw " d##_L ", " lim##_L "\n\t" \
    "rjmp 3f\n\t" \
    "2:\n\t" \
    "cp " d##_L ", " nlim##_L "\n\t" \
    "cpc " d##_H ", " nlim##_H "\n\t" \
    "brge 3f\n\t" \
    "movw " d##_L ", " nlim##_L "\n\t" \
    "3:\n\t"

/* d = sat(d + RES, INT16_MAX), d an upper pair: the overflow, and -2^15 to -32767.  7
 * cycles when nothing clamps. */
#define SAT_MAX(d) \
    "add " d##_L ", " RES_L "\n\t" \
    "adc " d##_H ", " RES_H "\n\t" \
    "brvc 1f\n\t" \
    "sbrc " d##_H ", 7\n\t" \
    "rjmp 4f\n\t" \
    "ldi " d##_L ", 0x01\n\t" \
    "ldi " d##_H ", 0x80\n\t" \
    "rjmp 3f\n\t" \
    "4:\n\t" \
    "ldi " d##_L ", 0xFF\n\t" \
    "ldi " d##_H ", 0x7F\n\t" \
    "rjmp 3f\n\t" \
    "1:\n\t" \
    "cpi " d##_L ", 0x00\n\t" \
    "brne 3f\n\t" \
    "cpi " d##_H ", 0x80\n\t" \
    "brne 3f\n\t" \
    "ldi " d##_L ", 0x01\n\t" \
    "3:\n\t"

/* C <<= EXO_POS_SHIFT (modulo 2^16): a byte move from 8 bits, else SWAP for 4 at once */
#define SHIFT_C \
    ".if %[s] >= 8\n\t" \
    "mov " C_H ", " C_L "\n\t" \
    "clr " C_L "\n\t" \
    ".rept %[s] - 8\n\t" \
    "lsl " C_H "\n\t" \
    ".endr\n\t" \
    ".elseif %[s] >= 4\n\t" \
    "swap " C_H "\n\t" \
    "swap " C_L "\n\t" \
    "andi " C_H ", 0xF0\n\t" \
    "eor " C_H ", " C_L "\n\t" \
    "andi " C_L ", 0xF0\n\t" \
    "eor " C_H ", " C_L "\n\t" \
    ".rept %[s] - 4\n\t" \
    "lsl " C_L "\n\t" \
    "rol " C_H "\n\t" \
    ".endr\n\t" \
    ".endif\n\t"

#define LDD_PAIR(r, off) "ldd " r##_L ", Z+%[" #off "]\n\t" "ldd " r##_H ", Z+%[" #off "]+1\n\t"

/* One sensor (the assembler constant hal_est_i its index) */
#define SENSOR \
    /* predict: p = sat(x + round(v tsv), plim), in XX */ \
    "ldd " V_L ", Y+%[dv]\n\t" \
    "ldd " V_H ", Y+%[dv]+1\n\t" \
    "mov " C_H ", " V_H "\n\t" \
    MULQ16(V_L, C_H, TSV) \
    "ld " XX_L ", Y\n\t" \
    "ldd " XX_H ", Y+1\n\t" \
    SAT(XX, PL, NPL) \
    /* the count and its range check */ \
    "ld " C_L ", X+\n\t" \
    "ld " C_H ", X+\n\t" \
    "cp " C_L ", " LO_L "\n\t" \
    "cpc " C_H ", " LO_H "\n\t" \
    "brsh 1f\n\t" \
    "rjmp 7f\n\t" \
    "1:\n\t" \
    "cp " HI_L ", " C_L "\n\t" \
    "cpc " HI_H ", " C_H "\n\t" \
    "brsh 1f\n\t" \
    "rjmp 7f\n\t" \
    "1:\n\t" \
    /* y = count * 2^s - zero */ \
    SHIFT_C \
    "ldd " T1 ", Z+%[o_z]\n\t" \
    "sub " C_L ", " T1 "\n\t" \
    "ldd " T1 ", Z+%[o_z]+1\n\t" \
    "sbc " C_H ", " T1 "\n\t" \
    /* r = sat(y - p, INT16_MAX), in C */ \
    "sub " C_L ", " XX_L "\n\t" \
    "sbc " C_H ", " XX_H "\n\t" \
    "brvc 1f\n\t" \
    "sbrc " C_H ", 7\n\t" \
    "rjmp 4f\n\t" \
    "ldi " C_L ", 0x01\n\t" \
    "ldi " C_H ", 0x80\n\t" \
    "rjmp 2f\n\t" \
    "4:\n\t" \
    "ldi " C_L ", 0xFF\n\t" \
    "ldi " C_H ", 0x7F\n\t" \
    "rjmp 2f\n\t" \
    "1:\n\t" \
    "cpi " C_L ", 0x00\n\t" \
    "brne 2f\n\t" \
    "cpi " C_H ", 0x80\n\t" \
    "brne 2f\n\t" \
    "ldi " C_L ", 0x01\n\t" \
    "2:\n\t" \
    /* correct: x = sat(p + round(r a), plim), v = sat(v + round(r b), vlim) */ \
    MULQ16(C_L, C_H, KA) \
    SAT(XX, PL, NPL) \
    MULQ16(C_L, C_H, KB) \
    SAT_MAX(V) \
    "rjmp 8f\n\t" \
    /* out of the window: predicted only, counted */ \
    "7:\n\t" \
    "ldd " T1 ", Z+%[o_nb]\n\t" \
    "cpse " T1 ", " ZR "\n\t" \
    "rjmp 6f\n\t" \
    "ldi " C_L ", hal_est_i\n\t" \
    "std Z+%[o_fb], " C_L "\n\t" \
    "std Z+%[o_fb]+1, " ZR "\n\t" \
    "6:\n\t" \
    "inc " T1 "\n\t" \
    "std Z+%[o_nb], " T1 "\n\t" \
    "8:\n\t" \
    "std Y+%[dv], " V_L "\n\t" \
    "std Y+%[dv]+1, " V_H "\n\t" \
    "st Y+, " XX_L "\n\t" \
    "st Y+, " XX_H "\n\t" \
    ".set hal_est_i, hal_est_i + 1\n\t"

void hal_estimate(hal_est_t *e, int16_t *x, const volatile uint16_t *counts) {
    __asm__ __volatile__(
        "clr " ZR "\n\t"
        LDD_PAIR(TSV, o_tsv)
        LDD_PAIR(KA, o_a)
        LDD_PAIR(KB, o_b)
        LDD_PAIR(PL, o_pl)
        LDD_PAIR(NPL, o_npl)
        LDD_PAIR(LO, o_lo)
        LDD_PAIR(HI, o_hi)
        "std Z+%[o_nb], " ZR "\n\t"
        "ldi " C_L ", 0xFF\n\t"
        "std Z+%[o_fb], " C_L "\n\t"
        "std Z+%[o_fb]+1, " C_L "\n\t"
        ".set hal_est_i, 0\n\t"
        ".rept %[n]\n\t"
        SENSOR
        ".endr\n\t"
        "clr __zero_reg__\n\t"
        : "+x"(counts), "+y"(x)
        : "z"(e), [n] "i"(EXO_NMASS), [s] "i"(EXO_POS_SHIFT), [dv] "i"(2 * EXO_NMASS),
          [o_tsv] "i"(offsetof(hal_est_t, tsv)), [o_a] "i"(offsetof(hal_est_t, a)),
          [o_b] "i"(offsetof(hal_est_t, b)), [o_pl] "i"(offsetof(hal_est_t, pos_limit)),
          [o_npl] "i"(offsetof(hal_est_t, neg_pos_limit)),
          [o_lo] "i"(offsetof(hal_est_t, adc_lo)), [o_hi] "i"(offsetof(hal_est_t, adc_hi)),
          [o_z] "i"(offsetof(hal_est_t, adc_zero)), [o_nb] "i"(offsetof(hal_est_t, n_bad)),
          [o_fb] "i"(offsetof(hal_est_t, first_bad))
        : "r0", "r2", "r3", "r4", "r5", "r6", "r7", "r8", "r9", "r10", "r11", "r12", "r13",
          "r14", "r15", "r16", "r17", "r18", "r19", "r20", "r21", "r22", "r23", "r24",
          "r25", "memory");
}
