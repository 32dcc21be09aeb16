/* CRC-16/MCRF4XX, COBS and the frame decoder of docs/daq-protocol.md (see proto.h). */
#include "daqfw/proto.h"

#include <string.h>

_Static_assert(sizeof(float) == 4, "the ID and limits frames carry IEEE-754 singles");

void daq_put_f32(uint8_t *p, float v) {
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    daq_put_u32(p, u);
}

/* ---------------------------------------------------------------- CRC */
/* The table of the reflected polynomial 0x8408: T[b] = 8 shift-and-xor steps of b. */
static const uint16_t crc_table[256] = {
    0x0000, 0x1189, 0x2312, 0x329b, 0x4624, 0x57ad, 0x6536, 0x74bf, 0x8c48, 0x9dc1, 0xaf5a,
    0xbed3, 0xca6c, 0xdbe5, 0xe97e, 0xf8f7, 0x1081, 0x0108, 0x3393, 0x221a, 0x56a5, 0x472c,
    0x75b7, 0x643e, 0x9cc9, 0x8d40, 0xbfdb, 0xae52, 0xdaed, 0xcb64, 0xf9ff, 0xe876, 0x2102,
    0x308b, 0x0210, 0x1399, 0x6726, 0x76af, 0x4434, 0x55bd, 0xad4a, 0xbcc3, 0x8e58, 0x9fd1,
    0xeb6e, 0xfae7, 0xc87c, 0xd9f5, 0x3183, 0x200a, 0x1291, 0x0318, 0x77a7, 0x662e, 0x54b5,
    0x453c, 0xbdcb, 0xac42, 0x9ed9, 0x8f50, 0xfbef, 0xea66, 0xd8fd, 0xc974, 0x4204, 0x538d,
    0x6116, 0x709f, 0x0420, 0x15a9, 0x2732, 0x36bb, 0xce4c, 0xdfc5, 0xed5e, 0xfcd7, 0x8868,
    0x99e1, 0xab7a, 0xbaf3, 0x5285, 0x430c, 0x7197, 0x601e, 0x14a1, 0x0528, 0x37b3, 0x263a,
    0xdecd, 0xcf44, 0xfddf, 0xec56, 0x98e9, 0x8960, 0xbbfb, 0xaa72, 0x6306, 0x728f, 0x4014,
    0x519d, 0x2522, 0x34ab, 0x0630, 0x17b9, 0xef4e, 0xfec7, 0xcc5c, 0xddd5, 0xa96a, 0xb8e3,
    0x8a78, 0x9bf1, 0x7387, 0x620e, 0x5095, 0x411c, 0x35a3, 0x242a, 0x16b1, 0x0738, 0xffcf,
    0xee46, 0xdcdd, 0xcd54, 0xb9eb, 0xa862, 0x9af9, 0x8b70, 0x8408, 0x9581, 0xa71a, 0xb693,
    0xc22c, 0xd3a5, 0xe13e, 0xf0b7, 0x0840, 0x19c9, 0x2b52, 0x3adb, 0x4e64, 0x5fed, 0x6d76,
    0x7cff, 0x9489, 0x8500, 0xb79b, 0xa612, 0xd2ad, 0xc324, 0xf1bf, 0xe036, 0x18c1, 0x0948,
    0x3bd3, 0x2a5a, 0x5ee5, 0x4f6c, 0x7df7, 0x6c7e, 0xa50a, 0xb483, 0x8618, 0x9791, 0xe32e,
    0xf2a7, 0xc03c, 0xd1b5, 0x2942, 0x38cb, 0x0a50, 0x1bd9, 0x6f66, 0x7eef, 0x4c74, 0x5dfd,
    0xb58b, 0xa402, 0x9699, 0x8710, 0xf3af, 0xe226, 0xd0bd, 0xc134, 0x39c3, 0x284a, 0x1ad1,
    0x0b58, 0x7fe7, 0x6e6e, 0x5cf5, 0x4d7c, 0xc60c, 0xd785, 0xe51e, 0xf497, 0x8028, 0x91a1,
    0xa33a, 0xb2b3, 0x4a44, 0x5bcd, 0x6956, 0x78df, 0x0c60, 0x1de9, 0x2f72, 0x3efb, 0xd68d,
    0xc704, 0xf59f, 0xe416, 0x90a9, 0x8120, 0xb3bb, 0xa232, 0x5ac5, 0x4b4c, 0x79d7, 0x685e,
    0x1ce1, 0x0d68, 0x3ff3, 0x2e7a, 0xe70e, 0xf687, 0xc41c, 0xd595, 0xa12a, 0xb0a3, 0x8238,
    0x93b1, 0x6b46, 0x7acf, 0x4854, 0x59dd, 0x2d62, 0x3ceb, 0x0e70, 0x1ff9, 0xf78f, 0xe606,
    0xd49d, 0xc514, 0xb1ab, 0xa022, 0x92b9, 0x8330, 0x7bc7, 0x6a4e, 0x58d5, 0x495c, 0x3de3,
    0x2c6a, 0x1ef1, 0x0f78,
};

uint16_t daq_crc16(const uint8_t *p, size_t n, uint16_t crc) {
    for (size_t i = 0; i < n; i++) crc = (uint16_t)((crc >> 8) ^ crc_table[(crc ^ p[i]) & 0xFFu]);
    return crc;
}

/* ---------------------------------------------------------------- COBS */
size_t daq_cobs_encode(const uint8_t *in, size_t n, uint8_t *out) {
    size_t o = 1, cp = 0;
    uint8_t code = 1;
    for (size_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[cp] = code;
            cp = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[cp] = code;
                if (i + 1 == n) return o; /* minimal form: no code byte after the last group */
                cp = o++;
                code = 1;
            }
        }
    }
    out[cp] = code;
    return o;
}

int32_t daq_cobs_decode_inplace(uint8_t *buf, size_t n) {
    /* In place: the output never overtakes the input (o <= i), and the implied zero goes to
     * o + c - 1 < i + c, before the next code byte, which is read only after it. */
    size_t i = 0, o = 0;
    while (i < n) {
        uint8_t c = buf[i];
        if (c == 0 || c > n - i) return -1;
        memmove(buf + o, buf + i + 1, (size_t)c - 1u);
        o += (size_t)c - 1u;
        i += c;
        if (c != 0xFF && i < n) buf[o++] = 0;
    }
    return (int32_t)o;
}

/* ---------------------------------------------------------------- frames */
size_t daq_frame_raw(uint8_t type, uint16_t seq, uint32_t idx, uint16_t n, uint16_t flags,
                     const uint8_t *payload, size_t len, uint8_t *raw) {
    if (len > DAQ_MAX_PAYLOAD) return 0;
    raw[0] = DAQ_PROTOCOL_VERSION;
    raw[1] = type;
    daq_put_u16(raw + 2, seq);
    daq_put_u32(raw + 4, idx);
    daq_put_u16(raw + 8, n);
    daq_put_u16(raw + 10, flags);
    if (len && payload != raw + DAQ_HEADER_SIZE) memcpy(raw + DAQ_HEADER_SIZE, payload, len);
    size_t body = DAQ_HEADER_SIZE + len;
    daq_put_u16(raw + body, daq_crc16(raw, body, 0xFFFF));
    return body + DAQ_CRC_SIZE;
}

size_t daq_frame_wrap(const uint8_t *raw, size_t len, uint8_t *out) {
    size_t k = daq_cobs_encode(raw, len, out);
    out[k] = 0;
    return k + 1;
}

size_t daq_frame_encode(uint8_t type, uint16_t seq, uint32_t idx, uint16_t n, uint16_t flags,
                        const uint8_t *payload, size_t len, uint8_t *out) {
    uint8_t raw[DAQ_MAX_FRAME];
    size_t r = daq_frame_raw(type, seq, idx, n, flags, payload, len, raw);
    return r ? daq_frame_wrap(raw, r, out) : 0;
}

/* ---------------------------------------------------------------- decoder */
void daq_decoder_init(daq_decoder_t *dec) { memset(dec, 0, sizeof *dec); }

void daq_decoder_reset(daq_decoder_t *dec) {
    dec->len = 0;
    dec->discarding = false;
}

/* One complete part (the bytes before a delimiter): a frame, or counted as bad. */
static bool finish(daq_decoder_t *dec, daq_frame_t *out) {
    daq_decoder_stats_t *st = &dec->st;
    size_t n = dec->len;
    dec->len = 0;
    if (n == 0) return false; /* an empty frame: ignored */
    int32_t r = daq_cobs_decode_inplace(dec->buf, n);
    const uint8_t *raw = dec->buf;
    if (r < 0) {
        st->cobs_errors++;
    } else if ((size_t)r < DAQ_HEADER_SIZE + DAQ_CRC_SIZE || (size_t)r > DAQ_MAX_FRAME) {
        st->malformed++;
    } else {
        size_t body = (size_t)r - DAQ_CRC_SIZE;
        if (daq_crc16(raw, body, 0xFFFF) != daq_get_u16(raw + body)) {
            st->crc_errors++;
        } else if (raw[0] != DAQ_PROTOCOL_VERSION) {
            st->malformed++;
        } else {
            out->type = raw[1];
            out->seq = daq_get_u16(raw + 2);
            out->idx = daq_get_u32(raw + 4);
            out->n = daq_get_u16(raw + 8);
            out->flags = daq_get_u16(raw + 10);
            out->payload = raw + DAQ_HEADER_SIZE;
            out->len = (uint16_t)(body - DAQ_HEADER_SIZE);
            st->frames++;
            return true;
        }
    }
    st->resyncs++;
    st->bytes_dropped += (uint32_t)n;
    return false;
}

size_t daq_decoder_feed(daq_decoder_t *dec, const uint8_t *p, size_t n, daq_frame_t *out,
                        bool *got) {
    *got = false;
    for (size_t i = 0; i < n; i++) {
        uint8_t b = p[i];
        if (dec->discarding) {
            if (b == 0)
                dec->discarding = false;
            else
                dec->st.bytes_dropped++;
        } else if (b == 0) {
            if (finish(dec, out)) {
                *got = true;
                return i + 1;
            }
        } else if (dec->len == DAQ_MAX_ENCODED) { /* too long to be a frame: noise */
            dec->st.oversize++;
            dec->st.resyncs++;
            dec->st.bytes_dropped += (uint32_t)dec->len + 1u;
            dec->len = 0;
            dec->discarding = true;
        } else {
            dec->buf[dec->len++] = b;
        }
    }
    return n;
}
