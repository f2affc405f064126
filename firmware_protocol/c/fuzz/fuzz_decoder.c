/*
 * libFuzzer harness: the incremental frame decoder against an independent whole-buffer
 * reference decoder written from the design text. Frames and all three counters must agree
 * for any input cut into any pieces; every delivered frame must re-encode and decode to itself.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "magcal_proto.h"

#define MAX_FRAMES 4096

typedef struct {
    uint8_t version, type, seq;
    size_t len;
    uint8_t payload[256];
} ref_frame;

typedef struct {
    ref_frame frames[MAX_FRAMES];
    size_t n;
    unsigned long crc, framing, oversize;
} result;

static result g_ref, g_got;

/* Bitwise CRC-16/IBM-3740, independent of the library's nibble tables. */
static uint16_t ref_crc16(const uint8_t *p, size_t n)
{
    uint16_t crc = 0xFFFF;
    size_t i;
    int b;
    for (i = 0; i < n; i++) {
        crc ^= (uint16_t)(p[i] << 8);
        for (b = 0; b < 8; b++) crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
    }
    return crc;
}

/* Returns decoded length or -1. */
static long ref_cobs(const uint8_t *in, size_t n, uint8_t *out)
{
    size_t i = 0, w = 0, k;
    while (i < n) {
        size_t code = in[i];
        if (code == 0 || i + code > n) return -1;
        for (k = 1; k < code; k++) out[w++] = in[i + k];
        i += code;
        if (code != 255 && i < n) out[w++] = 0;
    }
    return (long)w;
}

static void add(result *r, uint8_t v, uint8_t t, uint8_t s, const uint8_t *p, size_t len)
{
    if (r->n < MAX_FRAMES) {
        ref_frame *f = &r->frames[r->n];
        f->version = v;
        f->type = t;
        f->seq = s;
        f->len = len;
        memcpy(f->payload, p, len);
    }
    r->n++;
}

static void reference(const uint8_t *data, size_t size)
{
    size_t start = 0, i;
    uint8_t body[300];
    g_ref.n = 0; /* the frame array is ~1 MB: reset the counts only */
    g_ref.crc = g_ref.framing = g_ref.oversize = 0;
    for (i = 0; i <= size; i++) {
        size_t len;
        long n;
        if (i < size && data[i] != 0) continue;
        len = i - start;
        if (i == size) { /* unterminated tail: only oversize can already be known */
            if (len > MCP_MAX_ENCODED) g_ref.oversize++;
            break;
        }
        if (len > MCP_MAX_ENCODED) g_ref.oversize++;
        else if (len > 0) {
            n = ref_cobs(&data[start], len, body);
            if (n < 5) g_ref.framing++;
            else if (ref_crc16(body, (size_t)n - 2) != (body[n - 2] | (body[n - 1] << 8))) g_ref.crc++;
            else add(&g_ref, body[0], body[1], body[2], &body[3], (size_t)n - 5);
        }
        start = i + 1;
    }
}

static void on_frame(void *ctx, const mcp_frame *f)
{
    uint8_t wire[MCP_MAX_FRAME_ON_WIRE];
    mcp_decoder again;
    mcp_frame g;
    size_t n, i;
    int seen = 0;
    (void)ctx;
    add(&g_got, f->version, f->type, f->seq, f->payload, f->len);
    if (f->len > MCP_MAX_PAYLOAD) abort(); /* a 251-byte chunk carries at most 245 */
    n = mcp_encode_frame_v(f->version, f->type, f->seq, f->payload, f->len, wire, sizeof wire);
    if (n == 0) abort();
    mcp_decoder_init(&again);
    for (i = 0; i < n; i++) {
        if (mcp_decoder_feed(&again, wire[i], &g) == MCP_FEED_FRAME) {
            if (g.version != f->version || g.type != f->type || g.seq != f->seq ||
                g.len != f->len || memcmp(g.payload, f->payload, f->len) != 0)
                abort();
            seen++;
        }
    }
    if (seen != 1) abort();
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static mcp_decoder dec;
    size_t pos = 0, i;
    uint8_t step;

    if (size == 0) return 0;
    step = data[0]; /* first byte picks how the rest is cut into pieces */
    data++;
    size--;
    reference(data, size);

    g_got.n = 0;
    mcp_decoder_init(&dec);
    while (pos < size) {
        size_t piece = step == 0 ? 1 : (size_t)(1 + (step * (pos + 7)) % 97);
        if (piece > size - pos) piece = size - pos;
        if (step & 1) {
            for (i = 0; i < piece; i++) {
                mcp_frame f;
                if (mcp_decoder_feed(&dec, data[pos + i], &f) == MCP_FEED_FRAME) on_frame(NULL, &f);
            }
        } else {
            mcp_decoder_feed_span(&dec, &data[pos], piece, on_frame, NULL);
        }
        pos += piece;
        if (dec.fill > MCP_MAX_ENCODED) abort();
    }
    g_got.crc = dec.crc_errors;
    g_got.framing = dec.framing_errors;
    g_got.oversize = dec.oversize;
    if (g_got.n != dec.frames) abort();
    if (g_got.n != g_ref.n || g_got.crc != g_ref.crc || g_got.framing != g_ref.framing ||
        g_got.oversize != g_ref.oversize)
        abort();
    for (i = 0; i < g_got.n && i < MAX_FRAMES; i++) {
        const ref_frame *a = &g_got.frames[i], *b = &g_ref.frames[i];
        if (a->version != b->version || a->type != b->type || a->seq != b->seq || a->len != b->len ||
            memcmp(a->payload, b->payload, a->len) != 0)
            abort();
    }
    return 0;
}
