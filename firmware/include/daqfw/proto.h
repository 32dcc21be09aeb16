/* The DAQ link protocol, version 1 (docs/daq-protocol.md): wire constants, CRC-16/MCRF4XX,
 * COBS framing, frame building and the incremental frame decoder.
 *
 * Portable C11, no heap, no stdio: only <stdint.h>, <stdbool.h>, <stddef.h>, <string.h>.
 * All multi-byte fields on the wire are little-endian; the helpers below never depend on the
 * byte order of the machine. */
#ifndef DAQFW_PROTO_H
#define DAQFW_PROTO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define DAQ_PROTOCOL_VERSION 1u
#define DAQ_HEADER_SIZE 12u
#define DAQ_CRC_SIZE 2u
#define DAQ_MAX_FRAME 512u /* header + payload + CRC, before COBS */
#define DAQ_MAX_PAYLOAD (DAQ_MAX_FRAME - DAQ_HEADER_SIZE - DAQ_CRC_SIZE) /* 498 */
#define DAQ_COBS_MAX(n) ((n) + (n) / 254u + 1u)
#define DAQ_MAX_ENCODED DAQ_COBS_MAX(DAQ_MAX_FRAME) /* 515, without the delimiter */
#define DAQ_NO_INDEX 0xFFFFFFFFu
#define DAQ_CODE_MIN (-32768)
#define DAQ_CODE_MAX 32767

enum daq_frame_type {
    DAQ_T_DATA = 0x01,
    DAQ_T_OUTPUT = 0x02,
    DAQ_T_CMD = 0x03,
    DAQ_T_ACK = 0x04,
    DAQ_T_STATUS = 0x05,
    DAQ_T_HEARTBEAT = 0x06,
    DAQ_T_ID = 0x07,
};

enum daq_flag {
    DAQ_F_ARMED = 0x0001,
    DAQ_F_STREAMING = 0x0002,
    DAQ_F_WATCHDOG_TRIPPED = 0x0004,
    DAQ_F_LIMITS_SET = 0x0008,
    DAQ_F_ECHO_VALID = 0x0010,
    DAQ_F_OUTPUT_LATE = 0x0020,
    DAQ_F_OUTPUT_CLAMPED = 0x0040,
    DAQ_F_ADC_SATURATED = 0x0080,
    DAQ_F_TX_OVERRUN = 0x0100,
    DAQ_F_FAULT = 0x0200,
};

enum daq_opcode {
    DAQ_OP_IDENTIFY = 0x01,
    DAQ_OP_CONFIGURE = 0x02,
    DAQ_OP_SET_LIMITS = 0x03,
    DAQ_OP_ARM = 0x04,
    DAQ_OP_DISARM = 0x05,
    DAQ_OP_START = 0x06,
    DAQ_OP_STOP = 0x07,
    DAQ_OP_GET_STATUS = 0x08,
};

enum daq_result {
    DAQ_R_OK = 0,
    DAQ_R_UNKNOWN_OPCODE = -1,
    DAQ_R_BAD_ARGS = -2,
    DAQ_R_BAD_STATE = -3,
    DAQ_R_ABOVE_LIMIT = -4,
};

#define DAQ_CAP_HOST_PACED 0x0001u /* ID caps: the sample clock waits for the host (test mode) */

/* Payload sizes. */
#define DAQ_DATA_HEAD_SIZE 12u
#define DAQ_CMD_HEAD_SIZE 4u
#define DAQ_ACK_SIZE 4u
#define DAQ_CONFIGURE_ARGS_SIZE 8u
#define DAQ_LIMITS_ARGS_SIZE 12u
#define DAQ_STATUS_SIZE 32u
#define DAQ_ID_HEAD_SIZE 44u
#define DAQ_ID_CHANNEL_SIZE 8u

/* ---------------------------------------------------------------- little-endian helpers */
static inline void daq_put_u16(uint8_t *p, uint16_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void daq_put_u32(uint8_t *p, uint32_t v) {
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}
static inline void daq_put_i16(uint8_t *p, int16_t v) { daq_put_u16(p, (uint16_t)v); }
static inline uint16_t daq_get_u16(const uint8_t *p) {
    return (uint16_t)(p[0] | ((uint16_t)p[1] << 8));
}
static inline uint32_t daq_get_u32(const uint8_t *p) {
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) |
           ((uint32_t)p[3] << 24);
}
static inline int16_t daq_get_i16(const uint8_t *p) {
    uint16_t u = daq_get_u16(p);
    return (int16_t)(u >= 0x8000u ? (int32_t)u - 65536 : (int32_t)u);
}
/* IEEE-754 single, little-endian (the core only copies floats, never computes with them). */
void daq_put_f32(uint8_t *p, float v);

/* Serial-number arithmetic on the free-running 32-bit sample counter: a is before b. */
static inline bool daq_idx_before(uint32_t a, uint32_t b) {
    uint32_t d = a - b;
    return d >= 0x80000000u;
}

/* ---------------------------------------------------------------- CRC and COBS */
/* CRC-16/MCRF4XX: poly 0x1021 reflected (0x8408), init 0xFFFF, no final XOR.  Pass 0xFFFF to
 * start, a previous result to continue.  crc("123456789") = 0x6F91. */
uint16_t daq_crc16(const uint8_t *p, size_t n, uint16_t crc);

/* COBS-encode n bytes into out (capacity >= DAQ_COBS_MAX(n)), minimal form (no trailing code
 * byte after a final 254-byte group); the result holds no 0x00.  Returns the encoded length. */
size_t daq_cobs_encode(const uint8_t *in, size_t n, uint8_t *out);

/* Decode one COBS frame (no delimiter) in place.  Returns the decoded length, or -1 for a
 * malformed encoding (a 0x00 inside, or a group running past the end).  Accepts both the
 * minimal form and a trailing code byte after a final 254-byte group. */
int32_t daq_cobs_decode_inplace(uint8_t *buf, size_t n);

/* ---------------------------------------------------------------- frames */
/* Header + payload + CRC into raw (capacity DAQ_MAX_FRAME).  Returns the raw length, 0 if the
 * payload is longer than DAQ_MAX_PAYLOAD. */
size_t daq_frame_raw(uint8_t type, uint16_t seq, uint32_t idx, uint16_t n, uint16_t flags,
                     const uint8_t *payload, size_t len, uint8_t *raw);

/* COBS(raw) followed by the 0x00 delimiter into out (capacity DAQ_COBS_MAX(len) + 1).
 * Returns the number of bytes written. */
size_t daq_frame_wrap(const uint8_t *raw, size_t len, uint8_t *out);

/* Both at once: the wire bytes of one frame into out (capacity DAQ_MAX_ENCODED + 1; it is also
 * used as scratch).  Returns the length, 0 if the payload is too long. */
size_t daq_frame_encode(uint8_t type, uint16_t seq, uint32_t idx, uint16_t n, uint16_t flags,
                        const uint8_t *payload, size_t len, uint8_t *out);

typedef struct {
    uint8_t type;
    uint16_t seq;
    uint32_t idx;
    uint16_t n;
    uint16_t flags;
    const uint8_t *payload; /* points into the decoder: valid until its next feed */
    uint16_t len;
} daq_frame_t;

typedef struct {
    uint32_t frames;        /* valid frames returned */
    uint32_t crc_errors;    /* CRC mismatch */
    uint32_t cobs_errors;   /* malformed COBS */
    uint32_t malformed;     /* CRC right but version wrong, or shorter than header + CRC,
                               or longer than DAQ_MAX_FRAME once decoded */
    uint32_t oversize;      /* runs of more than DAQ_MAX_ENCODED bytes without a delimiter */
    uint32_t resyncs;       /* times bytes were thrown away up to the next delimiter */
    uint32_t bytes_dropped; /* bytes thrown away (delimiters not counted) */
} daq_decoder_stats_t;

typedef struct {
    uint8_t buf[DAQ_MAX_ENCODED];
    uint16_t len;
    bool discarding;
    daq_decoder_stats_t st;
} daq_decoder_t;

void daq_decoder_init(daq_decoder_t *dec);
/* Forget a partial frame (after a reconnect); the counters stay. */
void daq_decoder_reset(daq_decoder_t *dec);
/* Consume bytes of the stream until one valid frame is complete or the input is used up.
 * Returns the number of bytes consumed; *got says whether *out holds a frame.  Call again
 * with the rest of the input.  Bad frames are counted and skipped (resync at the next 0x00);
 * empty frames (two delimiters in a row) are ignored. */
size_t daq_decoder_feed(daq_decoder_t *dec, const uint8_t *p, size_t n, daq_frame_t *out,
                        bool *got);

#endif
