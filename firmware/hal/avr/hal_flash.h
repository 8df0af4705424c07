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

/* The gain product's kernels: for h < G (G = 2, 4):
 * acc[h] += sum_j k[G j + h] * (x[j] + 2^15) modulo 2^32, j < EXO_NX, k the G rows
 * interleaved in SRAM (the loop over j is unrolled by the assembler).  The portable
 * reference in the SIL back end computes the same bits.  Why this shape, 24 cycles a term +
 * 5 per state per group (vs 35 a term for hal_flash_dot_i16):
 * - SRAM gains (the core copies the period's rows): LD is 2 cycles, LPM 3;
 * - x_j is loaded (and offset) once for the G rows;
 * - x + 2^15 is unsigned, so kl * x'l and kl * x'h are plain MULs, and only kh * x'l needs
 *   the sign correction (SBC) of a signed product added in the middle of the accumulator;
 * - kh * x'h (signed, bits 16-31) and kl * x'l (unsigned, bits 0-15) do not overlap: they
 *   are added as one 32-bit word (MOVW + 4 adds instead of 2 + 4);
 * - no loop counter, no branch: the body is repeated n times (.rept), 2.4 KB of flash.
 * The caller's starting value -2^15 * sum_j k[G j + h] cancels the offset exactly.
 * G = 4 keeps 16 accumulator bytes in registers (29 of the 30 allocatable ones), which is
 * why the functions are out of line: the caller's values are saved once, around it. */
/* x_j + 2^15 into xv, once per state for the G rows */
#define HAL_DOT_LOAD_X \
    "ld %A[xv], X+\n\t" \
    "ld %B[xv], X+\n\t" \
    "subi %B[xv], 0x80\n\t"
/* acc += k (next gain, signed) * xv (unsigned), the partial products added in place */
#define HAL_DOT_MAC(acc) \
    "ld %A[kv], Z+\n\t" \
    "ld %B[kv], Z+\n\t" \
    "mul %A[kv], %A[xv]\n\t" \
    "movw %A[t], r0\n\t" \
    "mulsu %B[kv], %B[xv]\n\t" \
    "add %A[" #acc "], %A[t]\n\t" \
    "adc %B[" #acc "], %B[t]\n\t" \
    "adc %C[" #acc "], r0\n\t" \
    "adc %D[" #acc "], r1\n\t" \
    "mulsu %B[kv], %A[xv]\n\t" \
    "sbc %D[" #acc "], %[z]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t" \
    "adc %D[" #acc "], %[z]\n\t" \
    "mul %A[kv], %B[xv]\n\t" \
    "add %B[" #acc "], r0\n\t" \
    "adc %C[" #acc "], r1\n\t" \
    "adc %D[" #acc "], %[z]\n\t"
#define HAL_DOT2_STATE HAL_DOT_LOAD_X HAL_DOT_MAC(a0) HAL_DOT_MAC(a1)
#define HAL_DOT4_STATE HAL_DOT_LOAD_X HAL_DOT_MAC(a0) HAL_DOT_MAC(a1) HAL_DOT_MAC(a2) HAL_DOT_MAC(a3)

static __attribute__((noinline, unused)) void hal_dot2_i16(const int16_t *k, const int16_t *x,
                                                           int32_t *acc) {
    int32_t a0 = acc[0], a1 = acc[1];
    int16_t kv, xv, t;
    uint8_t z;
    __asm__ __volatile__(
        "clr %[z]\n\t"
        ".rept %[n]\n\t"
        HAL_DOT2_STATE
        ".endr\n\t"
        "clr __zero_reg__\n\t"
        : [a0] "+r"(a0), [a1] "+r"(a1), [kv] "=&a"(kv), [xv] "=&a"(xv), [t] "=&r"(t),
          [z] "=&r"(z), "+z"(k), "+x"(x)
        : [n] "i"(EXO_NX)
        : "memory");
    acc[0] = a0;
    acc[1] = a1;
}

static __attribute__((noinline, unused)) void hal_dot4_i16(const int16_t *k, const int16_t *x,
                                                           int32_t *acc) {
    int32_t a0 = acc[0], a1 = acc[1], a2 = acc[2], a3 = acc[3];
    int16_t kv, xv, t;
    uint8_t z;
    __asm__ __volatile__(
        "clr %[z]\n\t"
        ".rept %[n]\n\t"
        HAL_DOT4_STATE
        ".endr\n\t"
        "clr __zero_reg__\n\t"
        : [a0] "+r"(a0), [a1] "+r"(a1), [a2] "+r"(a2), [a3] "+r"(a3), [kv] "=&a"(kv),
          [xv] "=&a"(xv), [t] "=&r"(t), [z] "=&r"(z), "+z"(k), "+x"(x)
        : [n] "i"(EXO_NX)
        : "memory");
    acc[0] = a0;
    acc[1] = a1;
    acc[2] = a2;
    acc[3] = a3;
}
#undef HAL_DOT2_STATE
#undef HAL_DOT4_STATE
#undef HAL_DOT_MAC
#undef HAL_DOT_LOAD_X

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
