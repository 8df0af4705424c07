/* Flash-table accessors of the SIL back end: the tables are a RAM copy (hal_sil.tables). */
#ifndef HAL_FLASH_H_
#define HAL_FLASH_H_

#include <stdint.h>
#include <string.h>

static inline uint8_t hal_flash_u8(const uint8_t *p) { return *p; }
static inline int16_t hal_flash_i16(const int16_t *p) { return *p; }
static inline uint16_t hal_flash_u16(const uint16_t *p) { return *p; }
static inline uint32_t hal_flash_u32(const uint32_t *p) { return *p; }
static inline int32_t hal_flash_i32(const int32_t *p) { return *p; }
static inline float hal_flash_f32(const float *p) { return *p; }

/* sum_j k[j] * x[j] as int32 (the caller bounds it); the AVR back end does it in assembly. */
static inline int32_t hal_flash_dot_i16(const int16_t *k, const int16_t *x, uint8_t n) {
    int32_t acc = 0;
    for (uint8_t j = 0; j < n; j++) {
        acc += (int32_t)k[j] * x[j];
    }
    return acc;
}

/* -floor(acc / 2^q) clamped to +-EXO_FORCE_LIMIT: a row's force (clamped before the
 * negation, so that no value overflows). */
static inline int16_t hal_gain_out(int32_t acc, uint8_t q) {
    acc >>= q;
    if (acc > EXO_FORCE_LIMIT) {
        return (int16_t)-EXO_FORCE_LIMIT;
    }
    if (acc < -EXO_FORCE_LIMIT) {
        return (int16_t)EXO_FORCE_LIMIT;
    }
    return (int16_t)-acc;
}

#if defined(EXO_GAIN_BITS) && EXO_GAIN_BITS == 8
/* A row's force from its 8-bit-gain accumulator, as the AVR's byte shift computes it:
 * floor(a / 2^q) is the low three bytes of floor(a / 2^q) (q < 4), the top three bytes of
 * a 2^(8 - q) modulo 2^32 (4 <= q < 8) or of a / 2^(q - 8), clamped to +-EXO_FORCE_LIMIT,
 * negated (the same as hal_gain_out(a, q) whenever -2^31 <= a 2^max(0, 8 - q) < 2^31, the
 * quantiser's bound). */
static inline int16_t hal_gain_out8(uint32_t acc, uint8_t q) {
    /* gcc converts out-of-range unsigned to signed modulo 2^32 */
    const int32_t v = q < 4u   ? (int32_t)((uint32_t)((int32_t)acc >> q) << 8) >> 8
                      : q < 8u ? (int32_t)(acc << (8u - q)) >> 8
                               : (int32_t)acc >> q;
    if (v > EXO_FORCE_LIMIT) {
        return (int16_t)-EXO_FORCE_LIMIT;
    }
    if (v < -EXO_FORCE_LIMIT) {
        return (int16_t)EXO_FORCE_LIMIT;
    }
    return (int16_t)-v;
}

/* The gain product's kernel for 8-bit gains (portable reference of the AVR assembly, the
 * same result bit for bit).  blk, int16 words: the first group's G (4 or 2), then per group,
 * as bytes: the velocity gains (m + 128 as uint8 at G (j - EXO_NMASS) + h), the G rows'
 * starting values (uint32 in two words, low first), the position gains (m + 128 at G j + h),
 * a tail word (low byte q, high byte the next group's G, 0 after the last), G result words:
 * result[h] = hal_gain_out8(a_h, q), a_h = 2^e V_h + start[h] + P_h - W modulo 2^32 with
 * V_h, P_h = sum k' (x + 2^15) over the velocity and the position half, e = EXO_K_VEL_SHIFT,
 * W = 128 (2^e sum_vel (x + 2^15) + sum_pos (x + 2^15)).  k' x' = m x + 2^15 m + 128 x':
 * the caller's start -2^15 (sum_pos m + 2^e sum_vel m) and W cancel the offsets. */
static inline void hal_gain_rows(int16_t *blk, const int16_t *x) {
    uint32_t s = 0;
    for (uint8_t j = EXO_NMASS; j < EXO_NX; j++) {
        s += (uint16_t)x[j] ^ 0x8000u;
    }
    s <<= EXO_K_VEL_SHIFT;
    for (uint8_t j = 0; j < EXO_NMASS; j++) {
        s += (uint16_t)x[j] ^ 0x8000u;
    }
    const uint32_t w = s << 7;
    uint8_t g = (uint8_t)blk[0];
    int16_t *b = &blk[1];
    while (g == 2u || g == 4u) {
        const uint8_t *kv = (const uint8_t *)b;
        const int16_t *start = &b[g * EXO_NMASS / 2u];
        const uint8_t *kp = (const uint8_t *)&start[2u * g];
        int16_t *tail = &b[g * EXO_NX / 2u + 2u * g];
        for (uint8_t h = 0; h < g; h++) {
            uint32_t a = 0;
            for (uint8_t j = 0; j < EXO_NMASS; j++) {
                a += (uint32_t)kv[g * j + h] * ((uint16_t)x[EXO_NMASS + j] ^ 0x8000u);
            }
            a <<= EXO_K_VEL_SHIFT;
            a += (uint16_t)start[2u * h] | (uint32_t)(uint16_t)start[2u * h + 1u] << 16;
            for (uint8_t j = 0; j < EXO_NMASS; j++) {
                a += (uint32_t)kp[g * j + h] * ((uint16_t)x[j] ^ 0x8000u);
            }
            tail[1u + h] = hal_gain_out8(a - w, (uint8_t)*tail);
        }
        b = &tail[1u + g];
        g = (uint8_t)((uint16_t)*tail >> 8);
    }
}
#else
/* The gain product's kernel (portable reference of the AVR assembly, the same result bit
 * for bit).  blk, int16 words: the first group's G (4 or 2), then per group: the G rows'
 * starting values (uint32, little-endian), their gains interleaved and offset (k[G j + h]
 * + 2^15 as uint16, j < EXO_NX), a tail word (low byte q, high byte the next group's G, 0 after the last),
 * then G result words: result[h] = hal_gain_out(bias[h] + sum_j k[G j + h] *
 * (x[j] + 2^15) modulo 2^32, q).  The offset makes x unsigned, which saves the AVR a sign
 * correction per term; the caller's bias -2^15 * sum_j k[G j + h] cancels it exactly. */
static inline void hal_gain_rows(int16_t *blk, const int16_t *x) {
    uint8_t g = (uint8_t)blk[0];
    int16_t *b = &blk[1];
    while (g == 2u || g == 4u) {
        int16_t *k = &b[2u * g];
        const uint16_t tail = (uint16_t)k[g * EXO_NX];
        for (uint8_t h = 0; h < g; h++) {
            uint32_t a = (uint16_t)b[2u * h] | (uint32_t)(uint16_t)b[2u * h + 1u] << 16;
            for (uint8_t j = 0; j < EXO_NX; j++) {
                const int32_t xu = (int32_t)((uint16_t)x[j] ^ 0x8000u); /* x + 2^15 */
                const int32_t kj = (int16_t)((uint16_t)k[g * j + h] ^ 0x8000u); /* k */
                a += (uint32_t)(kj * xu); /* |k xu| < 2^31 */
            }
            /* gcc converts out-of-range unsigned to signed modulo 2^32 */
            k[g * EXO_NX + 1u + h] = hal_gain_out((int32_t)a, (uint8_t)tail);
        }
        b = &b[3u * g + g * EXO_NX + 1u];
        g = (uint8_t)(tail >> 8);
    }
}
#endif /* EXO_GAIN_BITS */

/* n words from src to dst (the gain results into u); assembly on the AVR. */
static inline void hal_copy_words(int16_t *dst, const int16_t *src, uint8_t n) {
    memcpy(dst, src, 2u * (size_t)n);
}

/* a * b + c modulo 2^32, all unsigned (the force -> duty map); assembly on the AVR. */
static inline uint32_t hal_mul_u16_add(uint16_t a, uint16_t b, uint32_t c) {
    return (uint32_t)a * b + c;
}

/* round(a * b / 2^16), a signed, b unsigned (|result| < 2^15); assembly on the AVR. */
static inline int16_t hal_mul_q16(int16_t a, uint16_t b) {
    return (int16_t)(((int32_t)a * b + 0x8000) >> 16);
}

#endif /* HAL_FLASH_H_ */
