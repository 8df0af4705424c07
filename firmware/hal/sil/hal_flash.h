/* Flash-table accessors of the SIL back end: the tables are a RAM copy (hal_sil.tables). */
#ifndef HAL_FLASH_H_
#define HAL_FLASH_H_

#include <stdint.h>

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

/* The gain product's kernels (portable reference of the AVR assembly, the same result bit
 * for bit): for h < G (G = 2, 4): acc[h] += sum_j k[G j + h] * (x[j] + 2^15) modulo 2^32,
 * j < EXO_NX.  The offset makes x unsigned, which saves the AVR a sign correction per term;
 * the caller's starting value -2^15 * sum_j k[G j + h] cancels it exactly. */
static inline void hal_dot_group(const int16_t *k, const int16_t *x, int32_t *acc, uint8_t g) {
    for (uint8_t h = 0; h < g; h++) {
        uint32_t a = (uint32_t)acc[h];
        for (uint8_t j = 0; j < EXO_NX; j++) {
            const int32_t xu = (int32_t)((uint16_t)x[j] ^ 0x8000u); /* x + 2^15, 0 .. 65535 */
            a += (uint32_t)((int32_t)k[g * j + h] * xu);           /* |k * xu| < 2^31 */
        }
        acc[h] = (int32_t)a; /* gcc converts out-of-range unsigned to signed modulo 2^32 */
    }
}
static inline void hal_dot2_i16(const int16_t *k, const int16_t *x, int32_t *acc) {
    hal_dot_group(k, x, acc, 2u);
}
static inline void hal_dot4_i16(const int16_t *k, const int16_t *x, int32_t *acc) {
    hal_dot_group(k, x, acc, 4u);
}

/* round(a * b / 2^16), a signed, b unsigned (|result| < 2^15); assembly on the AVR. */
static inline int16_t hal_mul_q16(int16_t a, uint16_t b) {
    return (int16_t)(((int32_t)a * b + 0x8000) >> 16);
}

#endif /* HAL_FLASH_H_ */
