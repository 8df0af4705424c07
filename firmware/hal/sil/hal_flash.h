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

/* round(a * b / 2^16), a signed, b unsigned (|result| < 2^15); assembly on the AVR. */
static inline int16_t hal_mul_q16(int16_t a, uint16_t b) {
    return (int16_t)(((int32_t)a * b + 0x8000) >> 16);
}

#endif /* HAL_FLASH_H_ */
