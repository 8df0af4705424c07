/* COBS framing, CRC-32/ISO-HDLC and little-endian field access for the frames of
 * firmware/protocol/protocol.toml (offsets in the generated exo_protocol.h). Portable C. */
#ifndef EXO_CORE_PROTOCOL_H_
#define EXO_CORE_PROTOCOL_H_

#include <stddef.h>
#include <stdint.h>

/* CRC-32 as zlib.crc32: crc = exo_crc32_update(0xFFFFFFFF, ...) ... then ^ 0xFFFFFFFF. */
uint32_t exo_crc32_update(uint32_t crc, const uint8_t *p, size_t n);
uint32_t exo_crc32(const uint8_t *p, size_t n);

/* COBS-encode n bytes into out and append the 0x00 delimiter; returns the bytes written
 * (at most n + n/254 + 2).  out must not overlap in. */
size_t exo_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);
/* Decode one frame (without its delimiter) in place-safe fashion into out (capacity max);
 * returns the decoded length, or -1 for a bad code (a zero inside, a run past the end, or
 * more than max bytes). */
int exo_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t max);

static inline void exo_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void exo_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
static inline uint16_t exo_get_u16(const uint8_t *p) {
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}
static inline uint32_t exo_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}

#endif /* EXO_CORE_PROTOCOL_H_ */
