/* Flash-table accessors of the AVR back end, inline: they sit in the gain product's inner
 * loop, where a call per read would cost more than the multiply. */
#ifndef HAL_FLASH_H_
#define HAL_FLASH_H_

#include <avr/pgmspace.h>
#include <stdint.h>

static inline uint8_t hal_flash_u8(const uint8_t *p) { return pgm_read_byte(p); }
static inline int16_t hal_flash_i16(const int16_t *p) { return (int16_t)pgm_read_word(p); }
static inline uint16_t hal_flash_u16(const uint16_t *p) { return pgm_read_word(p); }
static inline uint32_t hal_flash_u32(const uint32_t *p) { return pgm_read_dword(p); }
static inline int32_t hal_flash_i32(const int32_t *p) { return (int32_t)pgm_read_dword(p); }
static inline float hal_flash_f32(const float *p) { return pgm_read_float(p); }

/* sum_j k[j] * x[j] with k int16 in flash, x int16 in RAM, n >= 1, as int32 (the caller
 * bounds it).  The gain product's inner loop: avr-gcc's C version calls __mulhisi3 and keeps
 * the pointers in memory (~45 cycles a term); this one is 31 cycles a term: AVR201's signed
 * 16x16 multiply-accumulate (4 hardware multiplies) with post-increment loads. */
static inline int32_t hal_flash_dot_i16(const int16_t *k, const int16_t *x, uint8_t n) {
    int32_t acc = 0;
    int16_t kv, xv;
    uint8_t z;
    __asm__ __volatile__(
        "clr %[z]\n\t"
        "1:\n\t"
        "lpm %A[kv], Z+\n\t"
        "lpm %B[kv], Z+\n\t"
        "ld %A[xv], X+\n\t"
        "ld %B[xv], X+\n\t"
        "muls %B[kv], %B[xv]\n\t" /* kh * xh, signed, at bit 16 */
        "add %C[acc], r0\n\t"
        "adc %D[acc], r1\n\t"
        "mul %A[kv], %A[xv]\n\t" /* kl * xl, unsigned, at bit 0 */
        "add %A[acc], r0\n\t"
        "adc %B[acc], r1\n\t"
        "adc %C[acc], %[z]\n\t"
        "adc %D[acc], %[z]\n\t"
        "mulsu %B[kv], %A[xv]\n\t" /* kh * xl at bit 8; C = its sign */
        "sbc %D[acc], %[z]\n\t"
        "add %B[acc], r0\n\t"
        "adc %C[acc], r1\n\t"
        "adc %D[acc], %[z]\n\t"
        "mulsu %B[xv], %A[kv]\n\t" /* xh * kl at bit 8 */
        "sbc %D[acc], %[z]\n\t"
        "add %B[acc], r0\n\t"
        "adc %C[acc], r1\n\t"
        "adc %D[acc], %[z]\n\t"
        "dec %[n]\n\t"
        "brne 1b\n\t"
        "clr __zero_reg__\n\t"
        : [acc] "+r"(acc), [n] "+r"(n), [kv] "=&a"(kv), [xv] "=&a"(xv), [z] "=&r"(z),
          "+z"(k), "+x"(x)
        :
        : "memory");
    return acc;
}

#if defined(EXO_GAIN_BITS) && EXO_GAIN_BITS == 8
#if EXO_FORCE_LIMIT != 16384
#error "the 8-bit gain kernel's clamp tests bit 15 of v + EXO_FORCE_LIMIT: it needs 2^14"
#endif
#if EXO_K_VEL_SHIFT < 0 || EXO_K_VEL_SHIFT > 7
#error "EXO_K_VEL_SHIFT must lie in 0..7"
#endif
/* The gain product's kernel for 8-bit gains (EXO_GAIN_BITS 8): every group of G = 4 or 2
 * rows of the loaded period, each in one pass over x.  blk (int16 words): the first group's
 * G, then per group its block, in the order the one pointer Z walks it (bytes):
 *   the velocity gains, k'[G (j - EXO_NMASS) + h] = m + 128 as uint8 (EXO_NMASS <= j < EXO_NX),
 *   the G rows' starting values (uint32, little-endian),
 *   the position gains, k'[G j + h] = m + 128 as uint8 (j < EXO_NMASS),
 *   a tail word (low byte the shift q, high byte the next group's G, 0 after the last),
 *   G result words:
 * a_h = 2^e sum_{j >= NMASS} k'_hj x'_j + start[h] + sum_{j < NMASS} k'_hj x'_j - W
 * modulo 2^32, x' = x + 2^15, W = 128 (2^e sum_{j >= NMASS} x'_j + sum_{j < NMASS} x'_j),
 * e = EXO_K_VEL_SHIFT, and result[h] = -clamp(floor(a_h / 2^q), +-EXO_FORCE_LIMIT), where
 * floor(a / 2^q) is taken as the low three bytes of floor(a / 2^q) for q < 4, the top three
 * of a 2^(8 - q) (modulo 2^32) for 4 <= q < 8, of a / 2^(q - 8) for q >= 8: exact when
 * -2^31 <= a 2^max(0, 8 - q) < 2^31 (the quantiser's bound keeps every row inside for states
 * inside the clamps).  The caller's start -2^15 (sum_pos m + 2^e sum_vel m) (+ the rounding
 * of the shift) cancels the offsets: k' x' = m x + 2^15 m + 128 x'.  The portable reference
 * in the SIL back end (hal_gain_rows) computes the same bits.  Why this shape, 13 cycles a
 * term + 5 per state per group (+ 3-4 per state once), against 23 + 5 (+ 3) for 16-bit
 * gains:
 * - an 8-bit gain times a 16-bit x' is two MULs, both unsigned (the offsets): k' x'l added at
 *   bit 0 (4 adds), k' x'h at bit 8 (3 adds);
 * - the velocity half is weighted by 2^e (Horner): it is summed first, from the first term's
 *   products (MOVW, no clear), then the accumulators (and the running sum of x') shift left by
 *   e, the starting values are added and the position half follows; X walks x[NMASS..NX),
 *   steps back to x[0] and ends at x[NMASS], where the next group starts;
 * - W (the same for every row) is summed during the first group's pass and subtracted once a
 *   row; 2^e S_vel + S_pos is needed modulo 2^25 only (W = 2^7 S modulo 2^32);
 * - 4 <= q < 8 (the common case: real designs quantise to q ~ 5) shifts the group's
 *   accumulators left by 8 - q in one loop (19 cycles a bit for 4 rows), q < 4 right by q
 *   and a byte up, q > 8 the top three bytes right by q - 8; then the byte-shift clamp and
 *   negation per row, in registers;
 * - no loop over the states, no branch: the bodies are repeated (.rept), ~10 KB of flash for
 *   the four of them (4 or 2 rows, each with and without the sum of x');
 * - one call for all groups (the caller's registers are saved once).
 * 8 rows x 32 states, q = 6, e = 1: 4 232 cycles with the call and the row outputs (simavr,
 * bench/firmware_cycles.py), against 6 739 for 16-bit gains; 4 163 (q = 8) to 4 381 (q = 15)
 * over q; each bit of e costs 16 cycles a group of 4. */
#define HAL_STR2(v) #v
#define HAL_STR(v) HAL_STR2(v)
#define HAL_LIM_STR HAL_STR(EXO_FORCE_LIMIT)
/* x_j + 2^15 into xv, once per state for the G rows */
#define HAL_G8_LOAD_X \
    "ld %A[xv], X+\n\t" \
    "ld %B[xv], X+\n\t" \
    "subi %B[xv], 0x80\n\t"
/* S = x'_j at the first state (s3 s2 cleared), then S += x'_j: 3 bytes over the velocity
 * half (EXO_NMASS x' < 2^24), 4 over the position half (after the shift by e) */
#define HAL_G8_SUM_FIRST \
    "movw %[s0], %A[xv]\n\t" \
    "movw %[s2], %A[zz]\n\t"
#define HAL_G8_SUM3 \
    "add %[s0], %A[xv]\n\t" \
    "adc %[s1], %B[xv]\n\t" \
    "adc %[s2], %A[zz]\n\t"
#define HAL_G8_SUM4 HAL_G8_SUM3 "adc %[s3], %A[zz]\n\t"
/* acc = k' (next gain) * xv: the first term, no clear (k' x'h <= 0xFE01: no carry into D) */
#define HAL_G8_MAC_FIRST(acc) \
    "ld %[k], Z+\n\t" \
    "mul %[k], %A[xv]\n\t" \
    "movw %A[" #acc "], r0\n\t" \
    "mul %[k], %B[xv]\n\t" \
    "movw %C[" #acc "], %A[zz]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t"
/* acc += k' (next gain) * xv, both unsigned */
#define HAL_G8_MAC(acc) \
    "ld %[k], Z+\n\t" \
    "mul %[k], %A[xv]\n\t" \
    "add %A[" #acc "], r0\n\t" \
    "adc %B[" #acc "], r1\n\t" \
    "adc %C[" #acc "], %A[zz]\n\t" \
    "adc %D[" #acc "], %A[zz]\n\t" \
    "mul %[k], %B[xv]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t" \
    "adc %D[" #acc "], %A[zz]\n\t"
#define HAL_G8_SHL(acc) \
    "lsl %A[" #acc "]\n\t" \
    "rol %B[" #acc "]\n\t" \
    "rol %C[" #acc "]\n\t" \
    "rol %D[" #acc "]\n\t"
#define HAL_G8_SHL_S \
    "lsl %[s0]\n\t" \
    "rol %[s1]\n\t" \
    "rol %[s2]\n\t" \
    "rol %[s3]\n\t"
/* the top three bytes (floor(a / 2^8)) one bit right */
#define HAL_G8_ASR3(acc) \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t"
/* a one bit right (q < 4), then its low three bytes into the top three */
#define HAL_G8_ASR4(acc) \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    "ror %A[" #acc "]\n\t"
#define HAL_G8_MOVE(acc) \
    "mov %D[" #acc "], %C[" #acc "]\n\t" \
    "mov %C[" #acc "], %B[" #acc "]\n\t" \
    "mov %B[" #acc "], %A[" #acc "]\n\t"
/* acc += the row's starting value (next 4 bytes) */
#define HAL_G8_ADD_START(acc) \
    "ld %[k], Z+\n\t" \
    "add %A[" #acc "], %[k]\n\t" \
    "ld %[k], Z+\n\t" \
    "adc %B[" #acc "], %[k]\n\t" \
    "ld %[k], Z+\n\t" \
    "adc %C[" #acc "], %[k]\n\t" \
    "ld %[k], Z+\n\t" \
    "adc %D[" #acc "], %[k]\n\t"
/* S (s3 s2 s1 s0) -> W = 2^7 S modulo 2^32, whose bytes are (s3, s0, s1, s2) afterwards (CLR
 * keeps the carry) */
#define HAL_G8_S_TO_W \
    "lsr %[s3]\n\t" \
    "ror %[s2]\n\t" \
    "ror %[s1]\n\t" \
    "ror %[s0]\n\t" \
    "clr %[s3]\n\t" \
    "ror %[s3]\n\t"
#define HAL_G8_SUB_W(acc) \
    "sub %A[" #acc "], %[s3]\n\t" \
    "sbc %B[" #acc "], %[s0]\n\t" \
    "sbc %C[" #acc "], %[s1]\n\t" \
    "sbc %D[" #acc "], %[s2]\n\t"
/* from x[EXO_NX] back to x[0], between the halves */
#define HAL_G8_REWIND_X \
    "subi r26, lo8(%[xb])\n\t" \
    "sbci r27, hi8(%[xb])\n\t"
/* After a byte shift: the accumulator's bytes B..D hold v = floor(a / 2^q); clamp v to
 * [-LIM, LIM] by testing t = v + LIM against [0, 2 LIM) (LIM = 2^14: t's bit 15 is t >= 2 LIM,
 * where v >= LIM gives -LIM either way), store -v at Z+ (k holds hi8(LIM); %A[xv] and %B[xv]
 * are free by now): 15 cycles a row in range */
#define HAL_G8_CLAMP(acc) \
    "add %C[" #acc "], %[k]\n\t"          /* t = v + LIM (LIM's low byte is 0) */ \
    "adc %D[" #acc "], %A[zz]\n\t" \
    "brne 5f\n\t"                          /* t >= 2^16 or t < 0: out of range */ \
    "sbrc %C[" #acc "], 7\n\t"             /* t >= 2 LIM: v >= LIM */ \
    "rjmp 6f\n\t" \
    "clr %A[xv]\n\t"                       /* -v = LIM - t */ \
    "sub %A[xv], %B[" #acc "]\n\t" \
    "mov %B[xv], %[k]\n\t" \
    "sbc %B[xv], %C[" #acc "]\n\t" \
    "rjmp 7f\n\t" \
    "5:\n\t" \
    "brge 6f\n\t"          /* t >= 2^16 (S: the sign even if t overflowed 24 bits) */ \
    "ldi %A[xv], lo8(" HAL_LIM_STR ")\n\t" /* t < 0: v < -LIM, force LIM */ \
    "ldi %B[xv], hi8(" HAL_LIM_STR ")\n\t" \
    "rjmp 7f\n\t" \
    "6:\n\t"                               /* v >= LIM: -LIM */ \
    "ldi %A[xv], lo8(-" HAL_LIM_STR ")\n\t" \
    "ldi %B[xv], hi8(-" HAL_LIM_STR ")\n\t" \
    "7:\n\t" \
    "st Z+, %A[xv]\n\t" \
    "st Z+, %B[xv]\n\t"
/* After a group's pass (Z at its tail word): acc -= W on every row, q into k, the next
 * group's G into t, the byte shift of the group's rows, a bit of every row a pass: left by
 * 8 - q for 4 <= q < 8; for q < 4, right by q and a byte move up (4 q + 3 cycles a row
 * against 32 - 4 q); for q > 8, the top three bytes right by q - 8 */
#define HAL_G8_SHIFT(SHL_ROWS, ASR_ROWS, ASR4_ROWS, MOVE_ROWS) \
    "ld %[k], Z+\n\t" \
    "ld %[t], Z+\n\t" \
    "subi %[k], 8\n\t" \
    "brcc 2f\n\t"               /* q >= 8 */ \
    "cpi %[k], 0xFC\n\t"        /* k = q - 8: q < 4 */ \
    "brlo 4f\n\t" \
    "1:\n\t" \
    SHL_ROWS \
    "inc %[k]\n\t" \
    "brne 1b\n\t" \
    "rjmp 3f\n\t" \
    "4:\n\t" \
    "subi %[k], 0xF8\n\t"       /* k = q */ \
    "breq 9f\n\t" \
    "8:\n\t" \
    ASR4_ROWS \
    "dec %[k]\n\t" \
    "brne 8b\n\t" \
    "9:\n\t" \
    MOVE_ROWS \
    "rjmp 3f\n\t" \
    "2:\n\t" \
    "breq 3f\n\t"               /* q = 8: the bytes as they are */ \
    ASR_ROWS \
    "dec %[k]\n\t" \
    "brne 2b\n\t" \
    "3:\n\t" \
    "ldi %[k], hi8(" HAL_LIM_STR ")\n\t" /* for HAL_G8_CLAMP */
#define HAL_G8_END4 \
    HAL_G8_SUB_W(a0) HAL_G8_SUB_W(a1) HAL_G8_SUB_W(a2) HAL_G8_SUB_W(a3) \
    HAL_G8_SHIFT(HAL_G8_SHL(a0) HAL_G8_SHL(a1) HAL_G8_SHL(a2) HAL_G8_SHL(a3), \
                 HAL_G8_ASR3(a0) HAL_G8_ASR3(a1) HAL_G8_ASR3(a2) HAL_G8_ASR3(a3), \
                 HAL_G8_ASR4(a0) HAL_G8_ASR4(a1) HAL_G8_ASR4(a2) HAL_G8_ASR4(a3), \
                 HAL_G8_MOVE(a0) HAL_G8_MOVE(a1) HAL_G8_MOVE(a2) HAL_G8_MOVE(a3)) \
    HAL_G8_CLAMP(a0) HAL_G8_CLAMP(a1) HAL_G8_CLAMP(a2) HAL_G8_CLAMP(a3)
#define HAL_G8_END2 \
    HAL_G8_SUB_W(a0) HAL_G8_SUB_W(a1) \
    HAL_G8_SHIFT(HAL_G8_SHL(a0) HAL_G8_SHL(a1), HAL_G8_ASR3(a0) HAL_G8_ASR3(a1), \
                 HAL_G8_ASR4(a0) HAL_G8_ASR4(a1), HAL_G8_MOVE(a0) HAL_G8_MOVE(a1)) \
    HAL_G8_CLAMP(a0) HAL_G8_CLAMP(a1)
/* A group's pass over x, G = 4 or 2 (MACS_FIRST, MACS: its rows' terms), with the sum of x'
 * (SF, S3, S4, SHS) or without (empty) */
#define HAL_G8_PASS(MACS_FIRST, MACS, SHL_ROWS, STARTS, SF, S3, S4, SHS) \
    HAL_G8_LOAD_X SF MACS_FIRST \
    ".rept %[nm] - 1\n\t" \
    HAL_G8_LOAD_X S3 MACS \
    ".endr\n\t" \
    ".rept " HAL_STR(EXO_K_VEL_SHIFT) "\n\t" \
    SHL_ROWS SHS \
    ".endr\n\t" \
    STARTS \
    HAL_G8_REWIND_X \
    ".rept %[nm]\n\t" \
    HAL_G8_LOAD_X S4 MACS \
    ".endr\n\t"
#define HAL_G8_PASS4(SF, S3, S4, SHS) \
    HAL_G8_PASS(HAL_G8_MAC_FIRST(a0) HAL_G8_MAC_FIRST(a1) HAL_G8_MAC_FIRST(a2) \
                HAL_G8_MAC_FIRST(a3), \
                HAL_G8_MAC(a0) HAL_G8_MAC(a1) HAL_G8_MAC(a2) HAL_G8_MAC(a3), \
                HAL_G8_SHL(a0) HAL_G8_SHL(a1) HAL_G8_SHL(a2) HAL_G8_SHL(a3), \
                HAL_G8_ADD_START(a0) HAL_G8_ADD_START(a1) HAL_G8_ADD_START(a2) \
                HAL_G8_ADD_START(a3), SF, S3, S4, SHS)
#define HAL_G8_PASS2(SF, S3, S4, SHS) \
    HAL_G8_PASS(HAL_G8_MAC_FIRST(a0) HAL_G8_MAC_FIRST(a1), HAL_G8_MAC(a0) HAL_G8_MAC(a1), \
                HAL_G8_SHL(a0) HAL_G8_SHL(a1), HAL_G8_ADD_START(a0) HAL_G8_ADD_START(a1), \
                SF, S3, S4, SHS)
#define HAL_G8_NO_SUM

static __attribute__((noinline, unused)) void hal_gain_rows(int16_t *blk, const int16_t *x) {
    /* every register but X and Z, placed by hand (as the 16-bit kernel's): k, t and xv take
     * LDI / CPI / SUBI, so they sit in r16..r31; zz is a zero pair (MOVW clears two bytes) */
    register int32_t a0 __asm__("r2"), a1 __asm__("r6"), a2 __asm__("r10"), a3 __asm__("r14");
    register uint8_t k __asm__("r18"), t __asm__("r19");
    register int16_t xv __asm__("r20"), zz __asm__("r22");
    register uint8_t s0 __asm__("r24"), s1 __asm__("r25"), s2 __asm__("r28"), s3 __asm__("r29");
    __asm__ __volatile__(
        "clr %A[zz]\n\t"
        "clr %B[zz]\n\t"
        "subi r26, lo8(-(%[xm]))\n\t" /* X = &x[EXO_NMASS]: the velocity half first */
        "sbci r27, hi8(-(%[xm]))\n\t"
        "ld %[k], Z+\n\t" /* the first group's G */
        "ld %[t], Z+\n\t"
        "cpi %[k], 4\n\t"
        "breq 11f\n\t"
        "jmp 15f\n\t"
        "11:\n\t"           /* the first group, of 4, sums x' */
        HAL_G8_PASS4(HAL_G8_SUM_FIRST, HAL_G8_SUM3, HAL_G8_SUM4, HAL_G8_SHL_S)
        HAL_G8_S_TO_W
        HAL_G8_END4
        "10:\n\t"           /* t: the next group's G, 0 at the end */
        "cpi %[t], 4\n\t"
        "breq 14f\n\t"
        "jmp 13f\n\t"
        "14:\n\t"
        HAL_G8_PASS4(HAL_G8_NO_SUM, HAL_G8_NO_SUM, HAL_G8_NO_SUM, HAL_G8_NO_SUM)
        HAL_G8_END4
        "jmp 10b\n\t"
        "13:\n\t"
        "cpi %[t], 2\n\t"
        "breq 12f\n\t"
        "jmp 19f\n\t"
        "12:\n\t"
        HAL_G8_PASS2(HAL_G8_NO_SUM, HAL_G8_NO_SUM, HAL_G8_NO_SUM, HAL_G8_NO_SUM)
        HAL_G8_END2
        "jmp 10b\n\t"
        "15:\n\t"           /* the first group is of 2 (or there is none) */
        "cpi %[k], 2\n\t"
        "breq 16f\n\t"
        "jmp 19f\n\t"
        "16:\n\t"
        HAL_G8_PASS2(HAL_G8_SUM_FIRST, HAL_G8_SUM3, HAL_G8_SUM4, HAL_G8_SHL_S)
        HAL_G8_S_TO_W
        HAL_G8_END2
        "jmp 10b\n\t"
        "19:\n\t"
        "clr __zero_reg__\n\t"
        : [a0] "=&r"(a0), [a1] "=&r"(a1), [a2] "=&r"(a2), [a3] "=&r"(a3), [k] "=&d"(k),
          [t] "=&d"(t), [xv] "=&d"(xv), [zz] "=&r"(zz), [s0] "=&r"(s0), [s1] "=&r"(s1),
          [s2] "=&r"(s2), [s3] "=&r"(s3), "+z"(blk), "+x"(x)
        : [nm] "i"(EXO_NMASS), [xb] "i"(2 * EXO_NX), [xm] "i"(2 * EXO_NMASS)
        : "memory");
}
#undef HAL_G8_NO_SUM
#undef HAL_G8_PASS2
#undef HAL_G8_PASS4
#undef HAL_G8_PASS
#undef HAL_G8_END2
#undef HAL_G8_END4
#undef HAL_G8_SHIFT
#undef HAL_G8_CLAMP
#undef HAL_G8_REWIND_X
#undef HAL_G8_SUB_W
#undef HAL_G8_S_TO_W
#undef HAL_G8_ADD_START
#undef HAL_G8_MOVE
#undef HAL_G8_ASR4
#undef HAL_G8_ASR3
#undef HAL_G8_SHL_S
#undef HAL_G8_SHL
#undef HAL_G8_MAC
#undef HAL_G8_MAC_FIRST
#undef HAL_G8_SUM4
#undef HAL_G8_SUM3
#undef HAL_G8_SUM_FIRST
#undef HAL_G8_LOAD_X
#undef HAL_LIM_STR
#undef HAL_STR
#undef HAL_STR2
#else /* 16-bit gains */
/* The gain product's kernel: every group of G = 4 or 2 rows of the loaded period, each in
 * one pass over x.  blk (int16 words): the first group's G, then per group its block: the
 * G rows' starting values (uint32, little-endian), their gains interleaved and offset,
 * k'[G j + h] = k + 2^15 as uint16 (j < EXO_NX), a tail word (low byte the shift q, high
 * byte the next group's G, 0 after the last), then G result words:
 * result[h] = -floor(a_h / 2^q) clamped to +-EXO_FORCE_LIMIT with
 * a_h = bias[h] + sum_j k[G j + h] * (x[j] + 2^15) modulo 2^32.  The portable reference in
 * the SIL back end (hal_gain_rows) computes the same bits.  Why this shape, 23 cycles a
 * term + 5 per state per group (+ 3 per state once) (vs 35 a term for hal_flash_dot_i16):
 * - SRAM gains (the core copies the period's rows): LD is 2 cycles, LPM 3;
 * - x_j is loaded (and offset) once for the G rows;
 * - x' = x + 2^15 and k' = k + 2^15 are unsigned, so all four partial products are plain
 *   MULs with no sign correction; sum_j k' x' = sum_j k x' + 2^15 S, S = sum_j x'_j, so
 *   2^15 S (the same for every row) is subtracted once a row: S is summed during the first
 *   group's pass (3 cycles a state, in the 3 registers the loop leaves), against the 256
 *   sign corrections (SBC) of 8 x 32 signed gains;
 * - k'h * x'h (bits 16-31) and k'l * x'l (bits 0-15) do not overlap: they are added as one
 *   32-bit word (MOVW + 4 adds instead of 2 + 4);
 * - no loop counter, no branch: the bodies are repeated n times (.rept), ~12 KB of flash
 *   for the three of them (4 rows summing S, 4 rows, 2 rows);
 * - the shift, clamp and negation run on the accumulators while they are still in
 *   registers; everything the kernel reads or writes besides x lies in the block, in the
 *   order the one pointer Z walks it: the loop needs all 30 allocatable registers, and
 *   avr-gcc finds no room for a second pointer or for q (nor for accumulators that are
 *   inputs as well as outputs);
 * - one call for all groups: the caller's registers are saved once (~75 cycles a call).
 * The caller's bias -2^15 * sum_j k[G j + h] (+ the rounding of the shift) cancels the x
 * offset exactly. */
/* the G accumulators from the block */
#define HAL_GAIN_LOAD_ACC(acc) \
    "ld %A[" #acc "], Z+\n\t" \
    "ld %B[" #acc "], Z+\n\t" \
    "ld %C[" #acc "], Z+\n\t" \
    "ld %D[" #acc "], Z+\n\t"
/* x_j + 2^15 into xv, once per state for the G rows */
#define HAL_DOT_LOAD_X \
    "ld %A[xv], X+\n\t" \
    "ld %B[xv], X+\n\t" \
    "subi %B[xv], 0x80\n\t"
/* the same, and S += x'_j (24 bits: 32 states of < 2^16) */
#define HAL_DOT_LOAD_X_SUM \
    HAL_DOT_LOAD_X \
    "add %[s0], %A[xv]\n\t" \
    "adc %[s1], %B[xv]\n\t" \
    "adc %[s2], %[z]\n\t"
/* acc += k' (next gain) * xv, both unsigned, the partial products added in place */
#define HAL_DOT_MAC(acc) \
    "ld %A[kv], Z+\n\t" \
    "ld %B[kv], Z+\n\t" \
    "mul %A[kv], %A[xv]\n\t" \
    "movw %A[t], r0\n\t" \
    "mul %B[kv], %B[xv]\n\t" \
    "add %A[" #acc "], %A[t]\n\t" \
    "adc %B[" #acc "], %B[t]\n\t" \
    "adc %C[" #acc "], r0\n\t" \
    "adc %D[" #acc "], r1\n\t" \
    "mul %B[kv], %A[xv]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t" \
    "adc %D[" #acc "], %[z]\n\t" \
    "mul %A[kv], %B[xv]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t" \
    "adc %D[" #acc "], %[z]\n\t"
/* S (s2 s1 s0) -> 2^15 S modulo 2^32, whose bytes are (0, s2, s0, s1) afterwards (CLR
 * keeps the carry) */
#define HAL_GAIN_S_TO_W \
    "lsr %[s2]\n\t" \
    "ror %[s1]\n\t" \
    "ror %[s0]\n\t" \
    "clr %[s2]\n\t" \
    "ror %[s2]\n\t"
/* acc -= 2^15 S */
#define HAL_GAIN_SUB_W(acc) \
    "sub %B[" #acc "], %[s2]\n\t" \
    "sbc %C[" #acc "], %[s0]\n\t" \
    "sbc %D[" #acc "], %[s1]\n\t"
/* After the loop (Z points at the group's tail word): q into %A[xv], the next group's G
 * into %A[t]. */
#define HAL_GAIN_LOAD_Q \
    "ld %A[xv], Z+\n\t" \
    "ld %A[t], Z+\n\t"
/* The next result word = -floor(acc / 2^q) clamped to +-EXO_FORCE_LIMIT, written at Z+.  Floor shift by q: whole
 * bytes first (moves), then a loop of 7 cycles a bit; then the clamp on the 32-bit value
 * and the 16-bit negation.  %A[kv] counts, %B[kv] and %B[xv] hold constants. */
#define HAL_GAIN_OUT(acc) \
    "mov %A[kv], %A[xv]\n\t" \
    "cpi %A[kv], 16\n\t" \
    "brlo 1f\n\t" \
    "movw %A[" #acc "], %C[" #acc "]\n\t" \
    "clr %C[" #acc "]\n\t" \
    "sbrc %B[" #acc "], 7\n\t" \
    "com %C[" #acc "]\n\t" \
    "mov %D[" #acc "], %C[" #acc "]\n\t" \
    "subi %A[kv], 16\n\t" \
    "1:\n\t" \
    "cpi %A[kv], 8\n\t" \
    "brlo 2f\n\t" \
    "mov %A[" #acc "], %B[" #acc "]\n\t" \
    "mov %B[" #acc "], %C[" #acc "]\n\t" \
    "mov %C[" #acc "], %D[" #acc "]\n\t" \
    "lsl %D[" #acc "]\n\t" \
    "sbc %D[" #acc "], %D[" #acc "]\n\t" \
    "subi %A[kv], 8\n\t" \
    "2:\n\t" \
    "tst %A[kv]\n\t" \
    "breq 4f\n\t" \
    "3:\n\t" \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    "ror %A[" #acc "]\n\t" \
    "dec %A[kv]\n\t" \
    "brne 3b\n\t" \
    "4:\n\t" \
    "ldi %B[kv], lo8(" HAL_LIM_STR " + 1)\n\t" \
    "ldi %B[xv], hi8(" HAL_LIM_STR " + 1)\n\t" \
    "cp %A[" #acc "], %B[kv]\n\t" \
    "cpc %B[" #acc "], %B[xv]\n\t" \
    "cpc %C[" #acc "], %[z]\n\t" \
    "cpc %D[" #acc "], %[z]\n\t" \
    "brlt 5f\n\t" \
    "ldi %B[kv], lo8(-" HAL_LIM_STR ")\n\t" /* acc > LIM: -LIM */ \
    "ldi %B[xv], hi8(-" HAL_LIM_STR ")\n\t" \
    "rjmp 7f\n\t" \
    "5:\n\t" \
    "ldi %B[kv], lo8(-" HAL_LIM_STR ")\n\t" \
    "ldi %B[xv], hi8(-" HAL_LIM_STR ")\n\t" \
    "cp %A[" #acc "], %B[kv]\n\t" \
    "cpc %B[" #acc "], %B[xv]\n\t" \
    "ldi %B[kv], 0xFF\n\t" \
    "cpc %C[" #acc "], %B[kv]\n\t" \
    "cpc %D[" #acc "], %B[kv]\n\t" \
    "brge 6f\n\t" \
    "ldi %B[kv], lo8(" HAL_LIM_STR ")\n\t" /* acc < -LIM: LIM */ \
    "ldi %B[xv], hi8(" HAL_LIM_STR ")\n\t" \
    "rjmp 7f\n\t" \
    "6:\n\t" \
    "clr %B[kv]\n\t" \
    "clr %B[xv]\n\t" \
    "sub %B[kv], %A[" #acc "]\n\t" \
    "sbc %B[xv], %B[" #acc "]\n\t" \
    "7:\n\t" \
    "st Z+, %B[kv]\n\t" \
    "st Z+, %B[xv]\n\t"
/* After a byte shift (q >= 8): the accumulator's bytes B..D hold v = floor(a / 2^q);
 * clamp v to [-LIM, LIM] by testing t = v + LIM against [0, 2 LIM], store -v. */
#define HAL_GAIN_CLAMP_HI(acc) \
    "ldi %B[xv], hi8(" HAL_LIM_STR ")\n\t" /* t = v + LIM (LIM's low byte is 0) */ \
    "add %C[" #acc "], %B[xv]\n\t" \
    "adc %D[" #acc "], %[z]\n\t" \
    "brne 5f\n\t"                          /* t >= 2^16 or t < 0: out of range */ \
    "ldi %B[kv], lo8(2 * " HAL_LIM_STR " + 1)\n\t" \
    "cp %B[" #acc "], %B[kv]\n\t" \
    "ldi %B[kv], hi8(2 * " HAL_LIM_STR " + 1)\n\t" \
    "cpc %C[" #acc "], %B[kv]\n\t" \
    "brsh 6f\n\t"                          /* t > 2 LIM: v > LIM */ \
    "clr %B[kv]\n\t"                       /* -v = LIM - t */ \
    "sub %B[kv], %B[" #acc "]\n\t" \
    "sbc %B[xv], %C[" #acc "]\n\t" \
    "rjmp 7f\n\t" \
    "5:\n\t" \
    "brge 6f\n\t"          /* t >= 2^16 (S: the sign even if t overflowed 24 bits) */ \
    "ldi %B[kv], lo8(" HAL_LIM_STR ")\n\t" /* t < 0: v < -LIM, force LIM */ \
    "rjmp 7f\n\t" \
    "6:\n\t"                               /* v > LIM: force -LIM */ \
    "ldi %B[kv], lo8(-" HAL_LIM_STR ")\n\t" \
    "ldi %B[xv], hi8(-" HAL_LIM_STR ")\n\t" \
    "7:\n\t" \
    "st Z+, %B[kv]\n\t" \
    "st Z+, %B[xv]\n\t"
#if defined(EXO_K_SHIFT_ALL)
#if EXO_K_SHIFT_ALL < 8 || EXO_K_SHIFT_ALL >= 16 || (EXO_FORCE_LIMIT & 0xFF) != 0
#error "the unrolled shift needs 8 <= EXO_K_SHIFT_ALL < 16 and a force limit with low byte 0"
#endif
/* Every period shifts by the same q, 8 <= q < 16 (codegen): the accumulator's top three
 * bytes are a >> 8 exactly (a 24-bit value), the remaining q - 8 bits are shifted out
 * unrolled, and the clamp tests t = v + LIM against [0, 2 LIM] (v = floor(a / 2^q)): 29
 * cycles a row against ~53 for the general shift above. */
#undef HAL_GAIN_OUT
#define HAL_GAIN_OUT(acc) \
    ".rept " HAL_STR(EXO_K_SHIFT_ALL) " - 8\n\t" \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    ".endr\n\t" \
    HAL_GAIN_CLAMP_HI(acc)
#endif
#if !defined(EXO_K_SHIFT_ALL) && defined(EXO_K_SHIFT_8_15)
#if (EXO_FORCE_LIMIT & 0xFF) != 0
#error "the byte shift needs a force limit with low byte 0"
#endif
/* The periods' shifts differ but all lie in 8..15 (codegen; a rotation design quantises
 * each period's gains on its own): as the unrolled shift, the top three bytes are a >> 8
 * and the clamp is the same, with the q - 8 remaining bits shifted one (if odd), then two
 * a pass (9 cycles): ~40 cycles a row for q = 12 against ~66 for the general shift (8 rows:
 * ~200 cycles of a rotation design's step). */
#undef HAL_GAIN_OUT
#define HAL_GAIN_OUT(acc) \
    "mov %A[kv], %A[xv]\n\t" \
    "subi %A[kv], 8\n\t" \
    "sbrs %A[kv], 0\n\t"   /* an odd count: one bit first */ \
    "rjmp 2f\n\t" \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    "2:\n\t" \
    "lsr %A[kv]\n\t"       /* then two bits a pass */ \
    "breq 4f\n\t" \
    "3:\n\t" \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    "asr %D[" #acc "]\n\t" \
    "ror %C[" #acc "]\n\t" \
    "ror %B[" #acc "]\n\t" \
    "dec %A[kv]\n\t" \
    "brne 3b\n\t" \
    "4:\n\t" \
    HAL_GAIN_CLAMP_HI(acc)
#endif
#define HAL_DOT2_STATE HAL_DOT_LOAD_X HAL_DOT_MAC(a0) HAL_DOT_MAC(a1)
#define HAL_DOT4_STATE HAL_DOT_LOAD_X HAL_DOT_MAC(a0) HAL_DOT_MAC(a1) HAL_DOT_MAC(a2) HAL_DOT_MAC(a3)
/* the force limit, pasted into the assembly text */
#define HAL_STR2(v) #v
#define HAL_STR(v) HAL_STR2(v)
#define HAL_LIM_STR HAL_STR(EXO_FORCE_LIMIT)

/* After a group: back to x[0] for the next one. */
#define HAL_GAIN_REWIND_X \
    "subi r26, lo8(%[xb])\n\t" \
    "sbci r27, hi8(%[xb])\n\t"

#define HAL_DOT4_STATE_SUM HAL_DOT_LOAD_X_SUM HAL_DOT_MAC(a0) HAL_DOT_MAC(a1) HAL_DOT_MAC(a2) \
    HAL_DOT_MAC(a3)
#define HAL_GAIN_END4(next) \
    "clr __zero_reg__\n\t" \
    HAL_GAIN_LOAD_Q \
    HAL_GAIN_SUB_W(a0) HAL_GAIN_OUT(a0) \
    HAL_GAIN_SUB_W(a1) HAL_GAIN_OUT(a1) \
    HAL_GAIN_SUB_W(a2) HAL_GAIN_OUT(a2) \
    HAL_GAIN_SUB_W(a3) HAL_GAIN_OUT(a3) \
    HAL_GAIN_REWIND_X \
    "mov %A[kv], %A[t]\n\t" \
    "jmp " next "\n\t"

static __attribute__((noinline, unused)) void hal_gain_rows(int16_t *blk, const int16_t *x) {
    /* every register but X and Z, placed by hand: avr-gcc's allocator does not find the
     * assignment on its own (MUL's operands need r16-r23 for nothing here, but kv and xv
     * are kept there for the LDI/CPI/SUBI on them) */
    register int32_t a0 __asm__("r2"), a1 __asm__("r6"), a2 __asm__("r10"), a3 __asm__("r14");
    register int16_t kv __asm__("r18"), xv __asm__("r20"), t __asm__("r22");
    register uint8_t z __asm__("r24"), s0 __asm__("r25"), s1 __asm__("r28"), s2 __asm__("r29");
    __asm__ __volatile__(
        "clr %[z]\n\t"
        "clr %[s0]\n\t"
        "clr %[s1]\n\t"
        "clr %[s2]\n\t"
        "ld %A[kv], Z+\n\t" /* the first group's G */
        "ld %B[kv], Z+\n\t"
        "cpi %A[kv], 4\n\t"
        "breq 11f\n\t"
        "cpi %A[kv], 2\n\t"
        "breq 15f\n\t"
        "jmp 19f\n\t"
        "15:\n\t"           /* one group of 2: S in a pass of its own */
        "ldi %B[kv], %[n]\n\t"
        "16:\n\t"
        HAL_DOT_LOAD_X_SUM
        "dec %B[kv]\n\t"
        "brne 16b\n\t"
        HAL_GAIN_REWIND_X
        HAL_GAIN_S_TO_W
        "jmp 12f\n\t"
        "11:\n\t"           /* the first group of 4 sums S */
        HAL_GAIN_LOAD_ACC(a0)
        HAL_GAIN_LOAD_ACC(a1)
        HAL_GAIN_LOAD_ACC(a2)
        HAL_GAIN_LOAD_ACC(a3)
        ".rept %[n]\n\t"
        HAL_DOT4_STATE_SUM
        ".endr\n\t"
        HAL_GAIN_S_TO_W
        HAL_GAIN_END4("10f")
        "10:\n\t"           /* %A[kv]: the next group's G, 0 at the end */
        "cpi %A[kv], 2\n\t"
        "brne 13f\n\t"
        "jmp 12f\n\t"
        "13:\n\t"
        "cpi %A[kv], 4\n\t"
        "breq 14f\n\t"
        "jmp 19f\n\t"
        "14:\n\t"
        HAL_GAIN_LOAD_ACC(a0)
        HAL_GAIN_LOAD_ACC(a1)
        HAL_GAIN_LOAD_ACC(a2)
        HAL_GAIN_LOAD_ACC(a3)
        ".rept %[n]\n\t"
        HAL_DOT4_STATE
        ".endr\n\t"
        HAL_GAIN_END4("10b")
        "12:\n\t"
        HAL_GAIN_LOAD_ACC(a0)
        HAL_GAIN_LOAD_ACC(a1)
        ".rept %[n]\n\t"
        HAL_DOT2_STATE
        ".endr\n\t"
        "clr __zero_reg__\n\t"
        HAL_GAIN_LOAD_Q
        HAL_GAIN_SUB_W(a0) HAL_GAIN_OUT(a0)
        HAL_GAIN_SUB_W(a1) HAL_GAIN_OUT(a1)
        HAL_GAIN_REWIND_X
        "mov %A[kv], %A[t]\n\t"
        "jmp 10b\n\t"
        "19:\n\t"
        : [a0] "=&r"(a0), [a1] "=&r"(a1), [a2] "=&r"(a2), [a3] "=&r"(a3), [kv] "=&a"(kv),
          [xv] "=&a"(xv), [t] "=&r"(t), [z] "=&r"(z), [s0] "=&r"(s0), [s1] "=&r"(s1),
          [s2] "=&r"(s2), "+z"(blk), "+x"(x)
        : [n] "i"(EXO_NX), [xb] "i"(2 * EXO_NX)
        : "memory");
}
#undef HAL_GAIN_END4
#undef HAL_DOT4_STATE_SUM
#undef HAL_GAIN_SUB_W
#undef HAL_GAIN_S_TO_W
#undef HAL_DOT_LOAD_X_SUM
#undef HAL_GAIN_REWIND_X
#undef HAL_LIM_STR
#undef HAL_STR
#undef HAL_STR2
#undef HAL_DOT2_STATE
#undef HAL_DOT4_STATE
#undef HAL_GAIN_OUT
#undef HAL_GAIN_LOAD_Q
#undef HAL_GAIN_LOAD_ACC
#undef HAL_DOT_MAC
#undef HAL_DOT_LOAD_X
#endif /* EXO_GAIN_BITS */

/* n words from src to dst, n a constant (the gain results into u, 4 at a time): LD X+ /
 * ST Z+, 4 cycles a byte, where avr-gcc's word copies through X took 14 cycles a word.
 * Written out, not .rept: gcc sizes an asm by its lines when it picks branch forms. */
#define HAL_COPY_BYTE "ld __tmp_reg__, X+\n\tst Z+, __tmp_reg__\n\t"
#define HAL_COPY_WORD HAL_COPY_BYTE HAL_COPY_BYTE
static inline __attribute__((always_inline)) void hal_copy_words(int16_t *dst,
                                                                 const int16_t *src,
                                                                 uint8_t n) {
    if (n == 4u) {
        __asm__ __volatile__(HAL_COPY_WORD HAL_COPY_WORD HAL_COPY_WORD HAL_COPY_WORD
                             : "+x"(src), "+z"(dst)
                             :
                             : "memory");
        return;
    }
    for (uint8_t i = 0; i < n; i++) {
        __asm__ __volatile__(HAL_COPY_WORD : "+x"(src), "+z"(dst) : : "memory");
    }
}
#undef HAL_COPY_WORD
#undef HAL_COPY_BYTE

/* a * b + c modulo 2^32, all unsigned: the force -> duty map, 8 channels a tick.  avr-gcc
 * calls __umulhisi3 and adds after it (~35 cycles); inline, the four products go straight
 * into c (22 cycles). */
static inline uint32_t hal_mul_u16_add(uint16_t a, uint16_t b, uint32_t c) {
    uint8_t z;
    __asm__(
        "clr %[z]\n\t"
        "mul %A[a], %A[b]\n\t"
        "add %A[c], r0\n\t"
        "adc %B[c], r1\n\t"
        "adc %C[c], %[z]\n\t"
        "adc %D[c], %[z]\n\t"
        "mul %B[a], %B[b]\n\t"
        "add %C[c], r0\n\t"
        "adc %D[c], r1\n\t"
        "mul %B[a], %A[b]\n\t"
        "add %B[c], r0\n\t"
        "adc %C[c], r1\n\t"
        "adc %D[c], %[z]\n\t"
        "mul %A[a], %B[b]\n\t"
        "add %B[c], r0\n\t"
        "adc %C[c], r1\n\t"
        "adc %D[c], %[z]\n\t"
        "clr __zero_reg__\n\t"
        : [c] "+r"(c), [z] "=&r"(z)
        : [a] "r"(a), [b] "r"(b));
    return c;
}

/* round(a * b / 2^16) for a signed, b unsigned: the estimator's rescaling.  avr-gcc calls
 * __usmulhisi3 and shifts a 32-bit value (~45 cycles); this is 4 multiplies, 21 cycles. */
static inline int16_t hal_mul_q16(int16_t a, uint16_t b) {
    int16_t res;
    uint8_t t1, z, k;
    __asm__(
        "clr %[z]\n\t"
        "mul %A[a], %A[b]\n\t"   /* al * bl: bytes 0-1, only byte 1 matters */
        "mov %[t1], r1\n\t"
        "mulsu %B[a], %B[b]\n\t" /* ah * bh, signed: bytes 2-3 */
        "movw %A[res], r0\n\t"
        "mul %A[a], %B[b]\n\t"   /* al * bh at byte 1 */
        "add %[t1], r0\n\t"
        "adc %A[res], r1\n\t"
        "adc %B[res], %[z]\n\t"
        "mulsu %B[a], %A[b]\n\t" /* ah * bl, signed, at byte 1; C = its sign */
        "sbc %B[res], %[z]\n\t"
        "add %[t1], r0\n\t"
        "adc %A[res], r1\n\t"
        "adc %B[res], %[z]\n\t"
        "ldi %[k], 0x80\n\t"     /* + 2^15: round to nearest */
        "add %[t1], %[k]\n\t"
        "adc %A[res], %[z]\n\t"
        "adc %B[res], %[z]\n\t"
        "clr __zero_reg__\n\t"
        : [res] "=&r"(res), [t1] "=&r"(t1), [z] "=&r"(z), [k] "=&d"(k)
        : [a] "a"(a), [b] "a"(b));
    return res;
}

#endif /* HAL_FLASH_H_ */
