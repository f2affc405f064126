/*
 * magcal wire protocol: CRCs, COBS, frame encoder and incremental frame decoder.
 *
 * Freestanding C99: needs only <stdint.h> and <stddef.h>; no malloc, no stdio, no libc
 * calls, no globals that change (the CRC nibble tables are const and live in flash).
 * The protocol itself is described in firmware_protocol/SPEC.md.
 */
#ifndef MAGCAL_PROTO_H
#define MAGCAL_PROTO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define MCP_PROTOCOL_VERSION 1u
#define MCP_HEADER_LEN 3u   /* version, type, seq */
#define MCP_CRC_LEN 2u
#define MCP_MAX_PAYLOAD 245u
#define MCP_MIN_BODY (MCP_HEADER_LEN + MCP_CRC_LEN)                   /* 5 */
#define MCP_MAX_BODY (MCP_HEADER_LEN + MCP_MAX_PAYLOAD + MCP_CRC_LEN) /* 250 */
/* Longest chunk a decoder buffers: COBS of a 250-byte body is at most 251 bytes. */
#define MCP_MAX_ENCODED (MCP_MAX_BODY + 1u)              /* 251 */
/* Bytes mcp_encode_frame may need, and the transmit buffer every reply fits in: the longest
 * chunk plus the 0x00 delimiter (SPEC section 2.1). */
#define MCP_MAX_FRAME_ON_WIRE (MCP_MAX_ENCODED + 1u)     /* 252 */

/* Message types. Host -> board 0x01..0x3F, board -> host 0x80..0xBF. */
enum {
    MCP_T_IDENTIFY = 0x01,
    MCP_T_STREAM_START = 0x02,
    MCP_T_STREAM_STOP = 0x03,
    MCP_T_GET_CAL = 0x04,
    MCP_T_SET_CAL = 0x05,
    MCP_T_COMMIT = 0x06,
    MCP_T_REVERT = 0x07,
    MCP_T_FACTORY_RESET = 0x08,
    MCP_T_ACK = 0x80,
    MCP_T_IDENTITY = 0x81,
    MCP_T_SAMPLE = 0x82,
    MCP_T_CAL = 0x84,
    MCP_T_NAK = 0x8F,
    MCP_T_LOG = 0x90
};

/* NAK error codes. */
enum {
    MCP_E_BAD_CRC = 1,
    MCP_E_BAD_LENGTH = 2,
    MCP_E_UNKNOWN_TYPE = 3,
    MCP_E_OUT_OF_RANGE = 4,
    MCP_E_NOTHING_STAGED = 5,
    MCP_E_STORAGE_FAILURE = 6,
    MCP_E_BUSY = 7,
    MCP_E_UNSUPPORTED_VERSION = 8
};

/* IDENTITY capability bits and sensor bits. */
#define MCP_CAP_CAN_STREAM 0x01u
#define MCP_CAP_CAN_STORE 0x02u
#define MCP_CAP_FACTORY_RESET 0x04u
#define MCP_CAP_RATE_CONTROL 0x08u
#define MCP_CAP_APPLIES_CAL 0x10u
#define MCP_SENSOR_ACCEL 0x01u
#define MCP_SENSOR_GYRO 0x02u
#define MCP_SENSOR_MAG 0x04u
#define MCP_SAMPLE_NO_NEW_MAG 0x01u

/* ---- CRCs --------------------------------------------------------------------------- */

/* CRC-16/IBM-3740 (poly 0x1021, init 0xFFFF, no reflection); check("123456789") = 0x29B1.
 * Pass MCP_CRC16_INIT as crc for the first span; feed the result back in to continue. */
#define MCP_CRC16_INIT 0xFFFFu
uint16_t mcp_crc16(uint16_t crc, const uint8_t *data, size_t len);

/* CRC-32/ISO-HDLC (zlib's crc32); check("123456789") = 0xCBF43926. Start with 0; feed the
 * result back in to continue across spans (same convention as zlib). */
uint32_t mcp_crc32(uint32_t crc, const uint8_t *data, size_t len);

/* ---- Little-endian helpers (independent of the host's byte order) --------------------- */

uint16_t mcp_get_u16le(const uint8_t *p);
uint32_t mcp_get_u32le(const uint8_t *p);
int16_t mcp_get_i16le(const uint8_t *p);
float mcp_get_f32le(const uint8_t *p);
void mcp_put_u16le(uint8_t *p, uint16_t v);
void mcp_put_u32le(uint8_t *p, uint32_t v);
void mcp_put_i16le(uint8_t *p, int16_t v);
void mcp_put_f32le(uint8_t *p, float v);
/* Bit pattern of a float (IEEE-754 binary32, assumed to share the integer byte order). */
uint32_t mcp_f32_bits(float v);
float mcp_f32_from_bits(uint32_t bits);

/* ---- COBS ----------------------------------------------------------------------------- */

/* Encodes len bytes into out (no delimiter). Returns the encoded length, or 0 when out_cap
 * is too small (needs len + len/254 + 1). */
size_t mcp_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);

/* Decodes one zero-free chunk. out may equal in (decoding in place is safe). Returns the
 * decoded length, or (size_t)-1 when the chunk is not valid COBS (a zero byte, or a code
 * byte that points past the end) or out_cap is too small. */
#define MCP_COBS_INVALID ((size_t)-1)
size_t mcp_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t out_cap);

/* ---- Frames --------------------------------------------------------------------------- */

/* Builds COBS(version 1, type, seq, payload, CRC-16) followed by one 0x00 delimiter.
 * Returns the number of bytes written, or 0 when len > MCP_MAX_PAYLOAD or out_cap is too
 * small (MCP_MAX_FRAME_ON_WIRE always suffices). */
size_t mcp_encode_frame(uint8_t type, uint8_t seq, const uint8_t *payload, size_t len,
                        uint8_t *out, size_t out_cap);
/* Same with an explicit version byte (tests, future versions). */
size_t mcp_encode_frame_v(uint8_t version, uint8_t type, uint8_t seq, const uint8_t *payload,
                          size_t len, uint8_t *out, size_t out_cap);

/* A decoded frame. payload points into the decoder's buffer and stays valid until the next
 * byte is fed to that decoder. */
typedef struct {
    uint8_t version;
    uint8_t type;
    uint8_t seq;
    const uint8_t *payload;
    size_t len;
} mcp_frame;

typedef struct {
    uint8_t buf[MCP_MAX_ENCODED];
    uint16_t fill;      /* bytes of the current chunk held in buf */
    uint8_t discarding; /* current chunk overflowed: drop bytes until the next 0x00 */
    uint32_t frames;    /* good frames delivered */
    uint32_t crc_errors;
    uint32_t framing_errors;
    uint32_t oversize;
} mcp_decoder;

/* What one fed byte produced. */
typedef enum {
    MCP_FEED_NONE = 0,          /* byte buffered, idle fill, or dropped */
    MCP_FEED_FRAME = 1,         /* *frame holds a complete frame */
    MCP_FEED_CRC_ERROR = 2,     /* a chunk ended whose CRC did not match */
    MCP_FEED_FRAMING_ERROR = 3, /* a chunk ended that was not valid COBS or too short */
    MCP_FEED_OVERSIZE = 4       /* the current chunk passed 251 bytes (counted once) */
} mcp_feed_result;

void mcp_decoder_init(mcp_decoder *dec);

/* Feeds one byte. frame is filled only when MCP_FEED_FRAME is returned. */
mcp_feed_result mcp_decoder_feed(mcp_decoder *dec, uint8_t byte, mcp_frame *frame);

/* Feeds a span, calling on_frame for every complete frame (it may be NULL). Returns the
 * number of frames delivered. The frame pointer is valid only during the callback. */
typedef void (*mcp_frame_handler)(void *ctx, const mcp_frame *frame);
size_t mcp_decoder_feed_span(mcp_decoder *dec, const uint8_t *data, size_t len,
                             mcp_frame_handler on_frame, void *ctx);

#ifdef __cplusplus
}
#endif

#endif /* MAGCAL_PROTO_H */
