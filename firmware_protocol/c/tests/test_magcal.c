/*
 * Host unit tests of the magcal C library.
 *   test_magcal FRAMES.txt RECORDS.txt
 * Prints one line per failed check and closes with "N passed, N failed" (N = test cases).
 */
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fake_flash.h"
#include "magcal_board.h"
#include "magcal_proto.h"
#include "magcal_record.h"
#include "magcal_storage.h"
#include "vectors.h"

/* ---- tiny test harness ------------------------------------------------------------ */

static int g_passed, g_failed;
static int g_case_failed;
static const char *g_case;

static void begin(const char *name)
{
    g_case = name;
    g_case_failed = 0;
}

static void end(void)
{
    if (g_case_failed) g_failed++;
    else g_passed++;
}

static int check(int ok, const char *fmt, ...)
{
    if (!ok) {
        va_list ap;
        if (!g_case_failed) printf("FAIL %s\n", g_case);
        g_case_failed = 1;
        printf("    ");
        va_start(ap, fmt);
        vprintf(fmt, ap);
        va_end(ap);
        printf("\n");
    }
    return ok;
}

static uint32_t g_rng = 12345u;
static uint32_t rnd(void)
{
    g_rng ^= g_rng << 13;
    g_rng ^= g_rng >> 17;
    g_rng ^= g_rng << 5;
    return g_rng;
}

/* ---- CRC, little-endian helpers, COBS ----------------------------------------------- */

static void test_crc(void)
{
    const uint8_t *check9 = (const uint8_t *)"123456789";
    begin("crc check values");
    check(mcp_crc16(MCP_CRC16_INIT, check9, 9) == 0x29B1, "crc16 check 0x%04X",
          mcp_crc16(MCP_CRC16_INIT, check9, 9));
    check(mcp_crc32(0, check9, 9) == 0xCBF43926UL, "crc32 check 0x%08lX",
          (unsigned long)mcp_crc32(0, check9, 9));
    check(mcp_crc16(MCP_CRC16_INIT, check9, 0) == 0xFFFF, "crc16 of nothing is init");
    check(mcp_crc32(0, check9, 0) == 0, "crc32 of nothing is 0");
    /* Continuing across spans equals one pass. */
    check(mcp_crc16(mcp_crc16(MCP_CRC16_INIT, check9, 4), check9 + 4, 5) == 0x29B1,
          "crc16 in two spans");
    check(mcp_crc32(mcp_crc32(0, check9, 3), check9 + 3, 6) == 0xCBF43926UL,
          "crc32 in two spans");
    end();
}

static void test_little_endian(void)
{
    uint8_t b[4];
    begin("little-endian pack/unpack");
    mcp_put_u32le(b, 0x11223344UL);
    check(b[0] == 0x44 && b[1] == 0x33 && b[2] == 0x22 && b[3] == 0x11, "u32 bytes");
    check(mcp_get_u32le(b) == 0x11223344UL, "u32 round trip");
    mcp_put_u16le(b, 0xBEEF);
    check(b[0] == 0xEF && b[1] == 0xBE && mcp_get_u16le(b) == 0xBEEF, "u16");
    mcp_put_i16le(b, -2);
    check(b[0] == 0xFE && b[1] == 0xFF && mcp_get_i16le(b) == -2, "i16 -2");
    mcp_put_i16le(b, -32768);
    check(b[0] == 0x00 && b[1] == 0x80 && mcp_get_i16le(b) == -32768, "i16 min");
    mcp_put_f32le(b, 1.0f);
    check(b[0] == 0 && b[1] == 0 && b[2] == 0x80 && b[3] == 0x3F, "f32 1.0 = 0000803f");
    mcp_put_f32le(b, -0.15f);
    check(mcp_get_f32le(b) == -0.15f, "f32 round trip");
    check(mcr_is_nonfinite(mcp_f32_from_bits(0x7FC00000UL)), "quiet NaN");
    check(mcr_is_nonfinite(mcp_f32_from_bits(0x7F800001UL)), "signalling NaN");
    check(mcr_is_nonfinite(mcp_f32_from_bits(0xFF800000UL)), "-inf");
    check(!mcr_is_nonfinite(mcp_f32_from_bits(0x7F7FFFFFUL)), "FLT_MAX is finite");
    check(!mcr_is_nonfinite(mcp_f32_from_bits(0x00000001UL)), "denormal is finite");
    end();
}

static int cobs_case(const uint8_t *in, size_t n, const uint8_t *want, size_t want_n)
{
    uint8_t enc[600], dec[600];
    size_t e = mcp_cobs_encode(in, n, enc, sizeof enc);
    size_t d = mcp_cobs_decode(enc, e, dec, sizeof dec);
    int ok = check(e == want_n && memcmp(enc, want, want_n) == 0, "encode of %u bytes", (unsigned)n);
    return ok & check(d == n && memcmp(dec, in, n) == 0, "decode of %u bytes", (unsigned)n);
}

static void test_cobs(void)
{
    uint8_t in[600], enc[700], dec[700], want[600];
    size_t i, n, trial;

    begin("cobs known encodings");
    {
        const uint8_t a[] = {0x00}, wa[] = {0x01, 0x01};
        const uint8_t b[] = {0x00, 0x00}, wb[] = {0x01, 0x01, 0x01};
        const uint8_t c[] = {0x11, 0x22, 0x00, 0x33}, wc[] = {0x03, 0x11, 0x22, 0x02, 0x33};
        const uint8_t d[] = {0x11, 0x00, 0x00, 0x00}, wd[] = {0x02, 0x11, 0x01, 0x01, 0x01};
        const uint8_t we[] = {0x01};
        cobs_case(a, 1, wa, 2);
        cobs_case(b, 2, wb, 3);
        cobs_case(c, 4, wc, 5);
        cobs_case(d, 4, wd, 5);
        cobs_case(a, 0, we, 1);
    }
    /* 254 non-zero bytes: one full block, no trailing code. */
    for (i = 0; i < 254; i++) in[i] = (uint8_t)(i + 1);
    want[0] = 0xFF;
    memcpy(want + 1, in, 254);
    cobs_case(in, 254, want, 255);
    /* 255 non-zero bytes: a full block, then a block of one. */
    in[254] = 0xFF;
    want[255] = 0x02;
    want[256] = 0xFF;
    cobs_case(in, 255, want, 257);
    end();

    begin("cobs random round trips");
    for (trial = 0; trial < 3000; trial++) {
        n = rnd() % 600;
        for (i = 0; i < n; i++) {
            uint32_t r = rnd();
            in[i] = (r % 4 == 0) ? 0 : (uint8_t)(r >> 8); /* many zeros and long runs */
        }
        if (trial % 7 == 0) for (i = 0; i < n; i++) in[i] = (uint8_t)(in[i] | 1u);
        i = mcp_cobs_encode(in, n, enc, sizeof enc);
        if (!check(i > 0 && i <= n + n / 254 + 1, "encoded length %u for %u", (unsigned)i, (unsigned)n)) break;
        if (!check(memchr(enc, 0, i) == NULL, "no zero in encoding")) break;
        /* In place, as the frame decoder does it. */
        memcpy(dec, enc, i);
        if (!check(mcp_cobs_decode(dec, i, dec, sizeof dec) == n && memcmp(dec, in, n) == 0,
                   "round trip %u bytes", (unsigned)n))
            break;
    }
    end();

    begin("cobs invalid input");
    {
        const uint8_t past_end[] = {0x05, 0x11, 0x22};
        const uint8_t has_zero[] = {0x03, 0x11, 0x00};
        const uint8_t second_block_short[] = {0x02, 0x11, 0x04, 0x22};
        check(mcp_cobs_decode(past_end, 3, dec, sizeof dec) == MCP_COBS_INVALID, "code past end");
        check(mcp_cobs_decode(has_zero, 3, dec, sizeof dec) == MCP_COBS_INVALID, "zero inside");
        check(mcp_cobs_decode(second_block_short, 4, dec, sizeof dec) == MCP_COBS_INVALID,
              "second block past end");
        check(mcp_cobs_encode(in, 10, enc, 10) == 0, "encode refuses a too small buffer");
    }
    end();
}

/* ---- frames -------------------------------------------------------------------------- */

typedef struct {
    uint8_t version, type, seq;
    uint8_t payload[256];
    size_t len;
} owned_frame;

typedef struct {
    owned_frame frames[64];
    size_t n;
} frame_list;

static void collect(void *ctx, const mcp_frame *f)
{
    frame_list *l = ctx;
    if (l->n < 64) {
        owned_frame *o = &l->frames[l->n++];
        o->version = f->version;
        o->type = f->type;
        o->seq = f->seq;
        o->len = f->len;
        memcpy(o->payload, f->payload, f->len);
    }
}

static void test_frame_encoder(void)
{
    uint8_t payload[246], out[300];
    size_t n;
    mcp_decoder dec;
    frame_list got;

    begin("frame encoder limits");
    memset(payload, 0, sizeof payload);
    n = mcp_encode_frame(MCP_T_LOG, 7, payload, 245, out, sizeof out);
    check(n > 0 && n <= MCP_MAX_FRAME_ON_WIRE && out[n - 1] == 0 && memchr(out, 0, n - 1) == NULL,
          "245 zero bytes fit (%u on wire)", (unsigned)n);
    memset(payload, 0xAB, sizeof payload);
    n = mcp_encode_frame(MCP_T_LOG, 7, payload, 245, out, sizeof out);
    check(n == MCP_MAX_FRAME_ON_WIRE, "245 non-zero bytes: 251 + delimiter, got %u", (unsigned)n);
    check(mcp_encode_frame(MCP_T_LOG, 7, payload, 246, out, sizeof out) == 0, "246 refused");
    check(mcp_encode_frame(MCP_T_LOG, 7, payload, 10, out, 12) == 0, "too small out refused");
    check(mcp_encode_frame(MCP_T_STREAM_STOP, 0, NULL, 0, out, sizeof out) == 7,
          "empty payload: 5-byte body, 6 COBS bytes + delimiter");
    end();

    begin("frame round trip random");
    mcp_decoder_init(&dec);
    {
        int trial;
        for (trial = 0; trial < 500; trial++) {
            uint8_t stream[300];
            size_t len = rnd() % 246, i, pos = 0;
            uint8_t type = (uint8_t)rnd(), seq = (uint8_t)rnd();
            for (i = 0; i < len; i++) payload[i] = (rnd() % 3 == 0) ? 0 : (uint8_t)rnd();
            n = mcp_encode_frame(type, seq, payload, len, stream, sizeof stream);
            got.n = 0;
            while (pos < n) { /* random pieces */
                size_t piece = 1 + rnd() % 40;
                if (piece > n - pos) piece = n - pos;
                mcp_decoder_feed_span(&dec, stream + pos, piece, collect, &got);
                pos += piece;
            }
            if (!check(got.n == 1 && got.frames[0].type == type && got.frames[0].seq == seq &&
                           got.frames[0].version == 1 && got.frames[0].len == len &&
                           memcmp(got.frames[0].payload, payload, len) == 0,
                       "trial %d len %u", trial, (unsigned)len))
                break;
        }
        check(dec.crc_errors == 0 && dec.framing_errors == 0 && dec.oversize == 0 &&
                  dec.frames == 500,
              "counters after 500 good frames");
    }
    end();
}

static void test_decoder_edges(void)
{
    mcp_decoder dec;
    uint8_t chunk[300];
    size_t i;
    mcp_feed_result r = MCP_FEED_NONE;

    begin("decoder 251/252 byte boundary");
    check(MCP_MAX_ENCODED == 251 && MCP_MAX_FRAME_ON_WIRE == 252, "SPEC 2.1 sizes");
    memset(chunk, 0x01, sizeof chunk); /* 0x01 codes: valid COBS of zeros, but bad CRC */
    mcp_decoder_init(&dec);
    for (i = 0; i < 251; i++) check(mcp_decoder_feed(&dec, chunk[i], NULL) == MCP_FEED_NONE, "buffered");
    r = mcp_decoder_feed(&dec, 0, NULL);
    check(r == MCP_FEED_CRC_ERROR && dec.oversize == 0 && dec.crc_errors == 1,
          "251 bytes is a normal chunk (result %d)", (int)r);
    for (i = 0; i < 252; i++) r = mcp_decoder_feed(&dec, chunk[i], NULL);
    check(r == MCP_FEED_OVERSIZE && dec.oversize == 1, "252nd byte: oversize");
    for (i = 0; i < 500; i++) check(mcp_decoder_feed(&dec, 0x42, NULL) == MCP_FEED_NONE, "discarding");
    check(mcp_decoder_feed(&dec, 0, NULL) == MCP_FEED_NONE, "delimiter ends discard silently");
    check(dec.oversize == 1 && dec.framing_errors == 0 && dec.crc_errors == 1, "counted once");
    {
        uint8_t frame[20];
        size_t n = mcp_encode_frame(MCP_T_ACK, 9, (const uint8_t *)"\x01\x02", 2, frame, sizeof frame);
        frame_list got;
        got.n = 0;
        mcp_decoder_feed_span(&dec, frame, n, collect, &got);
        check(got.n == 1 && got.frames[0].seq == 9, "resynchronised after oversize");
    }
    end();

    begin("decoder short and invalid chunks");
    mcp_decoder_init(&dec);
    {
        const uint8_t s1[] = {0x05, 0x01, 0x02, 0x03, 0x04, 0x00}; /* decodes to 4 bytes */
        const uint8_t s2[] = {0x07, 0x01, 0x00};                   /* code past end */
        const uint8_t s3[] = {0x00, 0x00, 0x00};                   /* idle fill */
        mcp_decoder_feed_span(&dec, s1, sizeof s1, NULL, NULL);
        mcp_decoder_feed_span(&dec, s2, sizeof s2, NULL, NULL);
        mcp_decoder_feed_span(&dec, s3, sizeof s3, NULL, NULL);
        check(dec.framing_errors == 2 && dec.crc_errors == 0 && dec.oversize == 0,
              "framing %lu crc %lu", (unsigned long)dec.framing_errors, (unsigned long)dec.crc_errors);
    }
    end();
}

/* Feeds a vector's stream in the given pieces and compares frames and counters. */
static void run_frame_vector(const frame_vector *v, const size_t *cuts, size_t ncuts,
                             int byte_by_byte, const char *how)
{
    mcp_decoder dec;
    frame_list got;
    size_t pos = 0, k, i;

    mcp_decoder_init(&dec);
    got.n = 0;
    if (byte_by_byte) {
        for (i = 0; i < v->stream_len; i++) {
            mcp_frame f;
            if (mcp_decoder_feed(&dec, v->stream[i], &f) == MCP_FEED_FRAME) collect(&got, &f);
        }
    } else {
        for (k = 0; k <= ncuts; k++) {
            size_t stop = k < ncuts ? cuts[k] : v->stream_len;
            if (stop > v->stream_len) stop = v->stream_len;
            if (stop < pos) stop = pos;
            mcp_decoder_feed_span(&dec, v->stream + pos, stop - pos, collect, &got);
            pos = stop;
        }
    }
    check(got.n == v->nframes, "%s: %s: %u frames, expected %u", v->name, how, (unsigned)got.n,
          (unsigned)v->nframes);
    for (i = 0; i < got.n && i < v->nframes; i++) {
        const vec_frame *w = &v->frames[i];
        const owned_frame *g = &got.frames[i];
        check(g->type == w->type && g->seq == w->seq && g->len == w->len &&
                  memcmp(g->payload, w->payload, w->len) == 0,
              "%s: %s: frame %u differs (type %u seq %u len %u)", v->name, how, (unsigned)i,
              g->type, g->seq, (unsigned)g->len);
    }
    check(dec.crc_errors == v->counts[0] && dec.framing_errors == v->counts[1] &&
              dec.oversize == v->counts[2],
          "%s: %s: counts %lu %lu %lu, expected %lu %lu %lu", v->name, how,
          (unsigned long)dec.crc_errors, (unsigned long)dec.framing_errors,
          (unsigned long)dec.oversize, v->counts[0], v->counts[1], v->counts[2]);
}

static void test_frame_vectors(const char *path)
{
    frame_vector *v = NULL;
    long n = load_frame_vectors(path, &v), i;
    char name[160];

    begin("frame vectors load");
    check(n > 0, "no frame vectors read from %s", path);
    end();
    for (i = 0; i < n; i++) {
        snprintf(name, sizeof name, "frame vector %s", v[i].name);
        begin(name);
        run_frame_vector(&v[i], NULL, 0, 1, "byte by byte");
        run_frame_vector(&v[i], NULL, 0, 0, "whole");
        if (v[i].nsplits > 0) run_frame_vector(&v[i], v[i].splits, v[i].nsplits, 0, "listed splits");
        end();
    }
    free_frame_vectors(v, n < 0 ? 0 : n);
}

/* ---- records ------------------------------------------------------------------------- */

static const char *status_name(mcr_status s)
{
    switch (s) {
    case MCR_OK: return "ok";
    case MCR_BAD_CRC: return "bad_crc";
    case MCR_BAD_LENGTH: return "bad_length";
    case MCR_OUT_OF_RANGE: return "out_of_range";
    }
    return "?";
}

static void test_record_vectors(const char *path)
{
    record_vector *v = NULL;
    long n = load_record_vectors(path, &v), i;
    int kinds[4] = {0, 0, 0, 0};

    begin("record vectors");
    check(n > 0, "no record vectors read from %s", path);
    for (i = 0; i < n; i++) {
        mcr_record rec;
        mcr_status st = mcr_unpack(v[i].bytes, v[i].len, &rec);
        kinds[st]++;
        check(strcmp(status_name(st), v[i].expect) == 0, "%s: got %s, expected %s", v[i].name,
              status_name(st), v[i].expect);
        if (st == MCR_OK) {
            uint8_t again[MCR_RECORD_LEN];
            mcr_pack(&rec, again);
            check(memcmp(again, v[i].bytes, MCR_RECORD_LEN) == 0, "%s: pack(unpack) differs", v[i].name);
        }
    }
    if (n > 0) check(kinds[0] && kinds[1] && kinds[2] && kinds[3], "vectors cover all four outcomes");
    end();
    free_record_vectors(v, n < 0 ? 0 : n);
}

static void make_record(int k, uint8_t out[MCR_RECORD_LEN])
{
    mcr_record r;
    mcr_identity(&r);
    r.method = MCR_METHOD_ELLIPSOID;
    r.hard_iron[0] = 0.5f * (float)k;
    r.hard_iron[1] = -3.25f;
    r.hard_iron[2] = 40.0f + 0.25f * (float)k;
    r.soft_iron[0] = 1.02f;
    r.soft_iron[1] = 0.001f * (float)k;
    r.soft_iron[4] = 0.97f;
    r.deviation[1] = 1.5f;
    r.field_uT = 48.5f;
    r.dip_deg = 64.0f;
    r.quality = 0.4f;
    r.timestamp = 1700000000UL + (uint32_t)k;
    mcr_pack(&r, out);
}

static void test_record_rules(void)
{
    mcr_record base, r;
    uint8_t b[MCR_RECORD_LEN];
    struct {
        const char *what;
        float *field;
        float value;
        mcr_status want;
    } cases[24];
    int i, nc = 0;

    begin("record range rules");
    mcr_identity(&base);
    mcr_pack(&base, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, &r) == MCR_OK, "identity record is valid");
    check(mcr_unpack(b, 91, &r) == MCR_BAD_LENGTH && mcr_unpack(b, 93, &r) == MCR_BAD_LENGTH,
          "length 91/93");
    b[40] ^= 0x01;
    check(mcr_unpack(b, MCR_RECORD_LEN, &r) == MCR_BAD_CRC, "flipped bit -> bad_crc");

#define CASE(w, f, v, s) do { cases[nc].what = w; cases[nc].field = &r.f; cases[nc].value = v; cases[nc].want = s; nc++; } while (0)
    CASE("hard iron 600", hard_iron[1], 600.0f, MCR_OK);
    CASE("hard iron -600.1", hard_iron[2], -600.1f, MCR_OUT_OF_RANGE);
    CASE("hard iron 900", hard_iron[0], 900.0f, MCR_OUT_OF_RANGE);
    CASE("hard iron 1e30", hard_iron[0], 1e30f, MCR_OUT_OF_RANGE);
    CASE("soft diag 0.2", soft_iron[0], 0.2f, MCR_OK);
    CASE("soft diag 0.19", soft_iron[4], 0.19f, MCR_OUT_OF_RANGE);
    CASE("soft diag 5.0", soft_iron[8], 5.0f, MCR_OK);
    CASE("soft diag 5.01", soft_iron[8], 5.01f, MCR_OUT_OF_RANGE);
    CASE("offdiag 0.999", soft_iron[1], 0.999f, MCR_OK);
    CASE("offdiag -1.0", soft_iron[7], -1.0f, MCR_OUT_OF_RANGE);
    CASE("deviation 45", deviation[0], 45.0f, MCR_OK);
    CASE("deviation -45.5", deviation[4], -45.5f, MCR_OUT_OF_RANGE);
    CASE("field -0.1", field_uT, -0.1f, MCR_OUT_OF_RANGE);
    CASE("field 95.5", field_uT, 95.5f, MCR_OUT_OF_RANGE);
    CASE("field 14.9", field_uT, 14.9f, MCR_OUT_OF_RANGE);
    CASE("field 15", field_uT, 15.0f, MCR_OK);
    CASE("field 95", field_uT, 95.0f, MCR_OK);
    CASE("dip -90", dip_deg, -90.0f, MCR_OK);
    CASE("dip 90.5", dip_deg, 90.5f, MCR_OUT_OF_RANGE);
    CASE("quality -0.01", quality, -0.01f, MCR_OUT_OF_RANGE);
    CASE("quality NaN", quality, mcp_f32_from_bits(0x7FC00000UL), MCR_OUT_OF_RANGE);
#undef CASE
    for (i = 0; i < nc; i++) {
        mcr_status st;
        r = base;
        *cases[i].field = cases[i].value;
        mcr_pack(&r, b);
        st = mcr_unpack(b, MCR_RECORD_LEN, NULL);
        check(st == cases[i].want, "%s: got %s", cases[i].what, status_name(st));
    }
    r = base;
    r.hard_iron[0] = mcp_f32_from_bits(0xFF800000UL); /* -inf */
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, NULL) == MCR_OUT_OF_RANGE, "-inf hard iron");
    r = base; /* diag(5, 0.25, 0.25): every element allowed, Frobenius condition 28 */
    r.soft_iron[0] = 5.0f;
    r.soft_iron[4] = r.soft_iron[8] = 0.25f;
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, NULL) == MCR_OUT_OF_RANGE, "soft iron condition 28");
    r.soft_iron[0] = 4.5f; /* diag(4.5, 0.45, 0.45): 2-norm condition 10 passes */
    r.soft_iron[4] = r.soft_iron[8] = 0.45f;
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, NULL) == MCR_OK, "soft iron 2-norm condition 10");
    r = base; /* rows (0.5 0.9 0) (0.9 0.5 0) (0 0 1): a mirror image, det < 0 */
    r.soft_iron[0] = r.soft_iron[4] = 0.5f;
    r.soft_iron[1] = r.soft_iron[3] = 0.9f;
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, NULL) == MCR_OUT_OF_RANGE, "soft iron mirror image");
    r = base;
    r.format_version = 2;
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, NULL) == MCR_OUT_OF_RANGE, "format version 2");
    r = base;
    r.quality = -0.0f;
    mcr_pack(&r, b);
    check(mcr_unpack(b, MCR_RECORD_LEN, &r) == MCR_OK && mcp_f32_bits(r.quality) == 0x80000000UL,
          "-0.0 quality accepted and kept bit-exact");
    end();
}

/* ---- storage ------------------------------------------------------------------------- */

static void copy_flash(fake_flash *dst, const fake_flash *src)
{
    *dst = *src;
    dst->iface.ctx = dst;
}

static mcs_status boot_into(fake_flash *f, uint8_t rec[MCR_RECORD_LEN])
{
    mcs_store s;
    return mcs_boot(&s, &f->iface, rec);
}

typedef struct {
    const char *name;
    int nor;
    uint16_t write_size;
} geometry;

static const geometry k_geometries[] = {
    {"nor flash, byte writes", 1, 1},
    {"nor flash, word writes", 1, 4},
    {"nor flash, 8-byte writes", 1, 8},
    {"eeprom, byte writes", 0, 1},
    {"eeprom, 2-byte writes", 0, 2},
    {"eeprom, 8-byte pages", 0, 8},
};

/* Commits `history` records, then cuts power at every step of one more commit. */
static void power_cut_commit(const geometry *g, int history, tear_mode tear)
{
    fake_flash base, f;
    uint8_t old_rec[MCR_RECORD_LEN], new_rec[MCR_RECORD_LEN], got[MCR_RECORD_LEN];
    uint8_t next_rec[MCR_RECORD_LEN];
    mcs_store s;
    unsigned long total, cut, steps0;
    int k, saw_new = 0;
    char name[160];

    snprintf(name, sizeof name, "power cut at every commit step: %s, %d earlier commits, %s",
             g->name, history, tear == TEAR_HALF ? "half-done step" : "garbage step");
    begin(name);
    fake_flash_init(&base, g->nor, g->write_size);
    base.tear = tear;
    mcs_boot(&s, &base.iface, old_rec);
    for (k = 1; k <= history; k++) {
        make_record(k, old_rec);
        check(mcs_commit(&s, old_rec) == MCS_OK, "setup commit %d", k);
    }
    if (history == 0) check(boot_into(&base, old_rec) == MCS_EMPTY, "empty flash boots identity");
    make_record(100, new_rec);
    make_record(200, next_rec);

    /* Dry run: how many steps does a whole commit take? */
    copy_flash(&f, &base);
    mcs_boot(&s, &f.iface, got);
    steps0 = f.steps;
    check(mcs_commit(&s, new_rec) == MCS_OK, "uncut commit");
    total = f.steps - steps0;
    check(boot_into(&f, got) == MCS_OK && memcmp(got, new_rec, MCR_RECORD_LEN) == 0,
          "uncut commit boots the new record");
    check(total >= 2, "a commit takes several steps (%lu)", total);

    for (cut = 1; cut <= total; cut++) {
        mcs_status st;
        copy_flash(&f, &base);
        mcs_boot(&s, &f.iface, got);
        f.cut_at = f.steps + cut;
        st = mcs_commit(&s, new_rec);
        check(st != MCS_OK, "step %lu: commit reported success after power loss", cut);
        fake_flash_reboot(&f);
        boot_into(&f, got);
        if (memcmp(got, new_rec, MCR_RECORD_LEN) == 0) {
            /* Possible only when the torn last step happened to leave the complete image. */
            saw_new++;
            check(cut == total, "step %lu of %lu: new record in force before the last step", cut, total);
        } else {
            check(memcmp(got, old_rec, MCR_RECORD_LEN) == 0,
                  "step %lu of %lu: neither old nor new record after reboot", cut, total);
        }
        /* The board recovers: the next commit succeeds and wins. */
        mcs_boot(&s, &f.iface, got);
        check(mcs_commit(&s, next_rec) == MCS_OK, "step %lu: recovery commit", cut);
        check(boot_into(&f, got) == MCS_OK && memcmp(got, next_rec, MCR_RECORD_LEN) == 0,
              "step %lu: recovery commit in force", cut);
        check(f.misaligned == 0, "misaligned writes");
    }
    check(saw_new <= 1, "new record appeared %d times", saw_new);
    end();
}

static void power_cut_factory_reset(const geometry *g, int history)
{
    fake_flash base, f;
    uint8_t newest[MCR_RECORD_LEN], got[MCR_RECORD_LEN], identity[MCR_RECORD_LEN];
    mcr_record id;
    mcs_store s;
    unsigned long total, cut, steps0;
    int k;
    char name[160];

    snprintf(name, sizeof name, "power cut at every factory-reset step: %s, %d commits", g->name,
             history);
    begin(name);
    mcr_identity(&id);
    mcr_pack(&id, identity);
    fake_flash_init(&base, g->nor, g->write_size);
    mcs_boot(&s, &base.iface, got);
    for (k = 1; k <= history; k++) {
        make_record(k, newest);
        mcs_commit(&s, newest);
    }
    copy_flash(&f, &base);
    mcs_boot(&s, &f.iface, got);
    steps0 = f.steps;
    check(mcs_factory_reset(&s) == MCS_OK, "uncut factory reset");
    total = f.steps - steps0;
    check(boot_into(&f, got) == MCS_EMPTY && memcmp(got, identity, MCR_RECORD_LEN) == 0,
          "after factory reset: identity");
    for (cut = 1; cut <= total; cut++) {
        copy_flash(&f, &base);
        mcs_boot(&s, &f.iface, got);
        f.cut_at = f.steps + cut;
        check(mcs_factory_reset(&s) != MCS_OK, "step %lu: success reported after power loss", cut);
        fake_flash_reboot(&f);
        boot_into(&f, got);
        /* Never an older record than the one that was in force. */
        check(memcmp(got, newest, MCR_RECORD_LEN) == 0 || memcmp(got, identity, MCR_RECORD_LEN) == 0,
              "step %lu of %lu: an older record came back", cut, total);
    }
    end();
}

static void test_storage_basics(void)
{
    fake_flash f;
    mcs_store s;
    uint8_t r1[MCR_RECORD_LEN], r2[MCR_RECORD_LEN], got[MCR_RECORD_LEN], slot[MCS_SLOT_LEN];
    mcr_record bad;
    unsigned long steps;
    uint32_t gen;
    int k;

    begin("storage generations alternate slots");
    fake_flash_init(&f, 1, 4);
    check(mcs_boot(&s, &f.iface, got) == MCS_EMPTY && mcs_newest_slot(&s) == -1, "empty");
    for (k = 1; k <= 5; k++) {
        make_record(k, r1);
        check(mcs_commit(&s, r1) == MCS_OK, "commit %d", k);
        check(mcs_newest_slot(&s) == (k + 1) % 2, "commit %d lands in slot %d", k, (k + 1) % 2);
        check(s.generation[mcs_newest_slot(&s)] == (uint32_t)k, "generation %d", k);
    }
    check(mcs_boot(&s, &f.iface, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0 &&
              s.generation[0] == 5 && s.generation[1] == 4,
          "boot takes generation 5");
    memcpy(slot, f.mem, MCS_SLOT_LEN);
    check(mcs_slot_valid(slot, &gen) && gen == 5, "slot 0 valid, generation 5");
    slot[10] ^= 0x80;
    check(!mcs_slot_valid(slot, NULL), "flipped bit invalidates the slot");
    end();

    begin("storage refuses bad records and geometry");
    fake_flash_init(&f, 1, 4);
    mcs_boot(&s, &f.iface, got);
    mcr_identity(&bad);
    bad.soft_iron[0] = 9.0f;
    mcr_pack(&bad, r1);
    steps = f.steps;
    check(mcs_commit(&s, r1) == MCS_BAD_RECORD && f.steps == steps, "out-of-range record not written");
    f.iface.write_size = 0;
    check(mcs_commit(&s, r2) == MCS_BAD_GEOMETRY, "write_size 0");
    f.iface.write_size = 4;
    f.iface.slot_addr[1] = 100; /* inside slot 0's sector */
    check(mcs_commit(&s, r2) == MCS_BAD_GEOMETRY, "overlapping slots");
    end();

    begin("storage write failure and verify failure");
    fake_flash_init(&f, 1, 4);
    make_record(1, r1);
    make_record(2, r2);
    mcs_boot(&s, &f.iface, got);
    check(mcs_commit(&s, r1) == MCS_OK, "first commit");
    f.fail_writes = 1;
    check(mcs_commit(&s, r2) == MCS_IO_ERROR, "dead chip -> io error");
    f.fail_writes = 0;
    check(boot_into(&f, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0, "old record stays");
    f.stuck_bit_addr = (int)f.iface.slot_addr[1] + 5; /* method byte (4): bit 0 must clear */
    mcs_boot(&s, &f.iface, got);
    check(mcs_commit(&s, r2) == MCS_VERIFY_FAILED, "stuck bit caught by read-back");
    check(boot_into(&f, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0, "old record stays");
    end();

    /* SPEC section 11 step 5: a commit reported as failed never becomes active later, even
     * when its bytes landed intact and only the read-back failed. */
    begin("storage: a refused commit never comes back");
    {
        int nor;
        for (nor = 0; nor <= 1; nor++) {
            fake_flash_init(&f, nor, nor ? 4 : 8);
            make_record(1, r1);
            make_record(2, r2);
            mcs_boot(&s, &f.iface, got);
            check(mcs_commit(&s, r1) == MCS_OK, "first commit");
            f.fail_read_at = f.reads + 3; /* scan reads both slots; the third read is the check */
            check(mcs_commit(&s, r2) == MCS_IO_ERROR, "read-back error -> commit fails (%s)",
                  nor ? "nor" : "eeprom");
            check(mcs_load(&s, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0,
                  "after the failed commit the stored record is still the old one");
            check(boot_into(&f, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0,
                  "after a reboot too");
        }
        /* The read-back fails and so does the erase that should take the slot back: the slot
         * stays out of every scan until the next good commit. */
        fake_flash_init(&f, 1, 4);
        mcs_boot(&s, &f.iface, got);
        check(mcs_commit(&s, r1) == MCS_OK, "first commit");
        f.fail_read_at = f.reads + 3;
        f.fail_erase_from = f.erases + 2;
        check(mcs_commit(&s, r2) == MCS_IO_ERROR, "read-back and roll-back both fail");
        check(mcs_load(&s, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0,
              "the unerasable slot is ignored");
        f.fail_erase_from = 0;
        check(mcs_commit(&s, r2) == MCS_OK && mcs_load(&s, got) == MCS_OK &&
                  memcmp(got, r2, MCR_RECORD_LEN) == 0,
              "the next commit succeeds and wins");
    }
    end();

    begin("storage generation exhaustion");
    fake_flash_init(&f, 1, 4);
    make_record(1, r1);
    mcs_pack_slot(0xFFFFFFFEUL, r1, slot);
    memcpy(f.mem, slot, MCS_SLOT_LEN);
    check(mcs_boot(&s, &f.iface, got) == MCS_OK && memcmp(got, r1, MCR_RECORD_LEN) == 0, "boots");
    check(mcs_commit(&s, r1) == MCS_EXHAUSTED, "generation would become 0xFFFFFFFF");
    end();
}

/* Steps (write or erase calls) one commit takes after `history` earlier commits. */
static unsigned long commit_steps(int nor, uint16_t write_size, int history)
{
    fake_flash f;
    mcs_store s;
    uint8_t rec[MCR_RECORD_LEN];
    unsigned long before;
    int k;
    fake_flash_init(&f, nor, write_size);
    mcs_boot(&s, &f.iface, rec);
    for (k = 1; k <= history; k++) {
        make_record(k, rec);
        mcs_commit(&s, rec);
    }
    make_record(50, rec);
    before = f.steps;
    check(mcs_commit(&s, rec) == MCS_OK, "commit");
    return f.steps - before;
}

/* SPEC section 11 step 3 and section 7: an EEPROM "erase" overwrites the first unit only, so
 * a 24C02 with 8-byte pages needs 1 + 13 write cycles per commit (about 70 ms at 5 ms each),
 * inside the 100 ms a COMMIT should take. Byte writes need 1 + 100 (about 0.5 s): too slow. */
static void test_storage_write_cycles(void)
{
    int history;
    begin("storage: write cycles per commit");
    for (history = 0; history <= 2; history++) {
        unsigned long pages = commit_steps(0, 8, history);
        unsigned long bytes = commit_steps(0, 1, history);
        unsigned long nor = commit_steps(1, 4, history);
        check(pages == 14 && pages * 5 <= 100, "24C02 8-byte pages: %lu cycles", pages);
        check(bytes == 101, "EEPROM byte writes: %lu cycles", bytes);
        check(nor == 1 + 25, "NOR flash, word writes: %lu steps (one sector erase)", nor);
    }
    end();
}

/* SPEC section 11 step 4: with write units of 4 bytes or more the generation of a torn slot
 * reads 0xFFFFFFFF until the final write; with 1- and 2-byte units it does not (it reads
 * e.g. 0x000000FF or 0x0000FFFF), and the slot CRC-32 is what rejects such a slot. */
static void test_storage_torn_generation(void)
{
    static const struct { int nor; uint16_t ws; } cases[] = {{0, 1}, {0, 2}, {0, 4}, {0, 8},
                                                              {1, 1}, {1, 4}, {1, 8}};
    size_t c;
    begin("storage: what a torn slot's generation reads");
    for (c = 0; c < sizeof cases / sizeof cases[0]; c++) {
        fake_flash base, f;
        mcs_store s;
        uint8_t rec[MCR_RECORD_LEN], got[MCR_RECORD_LEN];
        unsigned long total, cut;
        int k, target, partial = 0;
        fake_flash_init(&base, cases[c].nor, cases[c].ws);
        mcs_boot(&s, &base.iface, got);
        for (k = 1; k <= 2; k++) {
            make_record(k, rec);
            mcs_commit(&s, rec);
        }
        target = mcs_newest_slot(&s) == 0 ? 1 : 0;
        total = commit_steps(cases[c].nor, cases[c].ws, 2);
        make_record(3, rec);
        for (cut = 2; cut < total; cut++) { /* after the erase, before the final write */
            uint32_t gen;
            copy_flash(&f, &base);
            mcs_boot(&s, &f.iface, got);
            f.cut_at = f.steps + cut;
            mcs_commit(&s, rec);
            gen = mcp_get_u32le(&f.mem[f.iface.slot_addr[target]]);
            check(!mcs_slot_valid(&f.mem[f.iface.slot_addr[target]], NULL),
                  "ws %u cut %lu: torn slot valid", (unsigned)cases[c].ws, cut);
            if (gen != MCS_GENERATION_ERASED) partial++;
        }
        if (cases[c].ws >= 4) {
            check(partial == 0, "ws %u: the generation read other than erased in %d torn states",
                  (unsigned)cases[c].ws, partial);
        } else {
            check(partial > 0, "ws %u: expected torn states with a partly written generation",
                  (unsigned)cases[c].ws);
        }
    }
    end();
}

static void test_storage_power_cuts(void)
{
    size_t g;
    int history;
    for (g = 0; g < sizeof k_geometries / sizeof k_geometries[0]; g++) {
        for (history = 0; history <= 3; history++) {
            power_cut_commit(&k_geometries[g], history, TEAR_HALF);
            power_cut_commit(&k_geometries[g], history, TEAR_GARBAGE);
        }
        for (history = 1; history <= 3; history++) {
            power_cut_factory_reset(&k_geometries[g], history);
        }
    }
}

/* ---- board state machine ------------------------------------------------------------- */

typedef struct {
    mcb_board board;
    fake_flash flash;
    mcp_decoder to_board, to_host;
    uint8_t host_seq;
    owned_frame reply;
    int replies;
    int events[4];
} rig;

static void on_event(void *ctx, mcb_board *b, mcb_event e)
{
    rig *r = ctx;
    (void)b;
    r->events[e]++;
}

static void rig_boot(rig *r)
{
    mcb_identity id;
    memset(&id, 0, sizeof id);
    id.fw_major = 1;
    id.fw_minor = 2;
    id.fw_patch = 3;
    id.capabilities = MCP_CAP_CAN_STREAM | MCP_CAP_CAN_STORE | MCP_CAP_FACTORY_RESET;
    id.sensors = MCP_SENSOR_ACCEL | MCP_SENSOR_GYRO | MCP_SENSOR_MAG;
    id.accel_rate_hz = 100;
    id.gyro_rate_hz = 100;
    id.mag_rate_hz = 20;
    id.accel_scale = 9.80665f / 8192.0f;
    id.gyro_scale = 0.0010652644f;
    id.mag_scale = 0.15f;
    memcpy(id.unique_id, "\x01\x02\x03\x04\x05\x06\x07\x08", 8);
    id.name_len = 6;
    memcpy(id.name, "tester", 6);
    mcb_init(&r->board, &id, &r->flash.iface);
    r->board.hook = on_event;
    r->board.hook_ctx = r;
    mcp_decoder_init(&r->to_board);
    mcp_decoder_init(&r->to_host);
}

static void keep_reply(void *ctx, const mcp_frame *f)
{
    rig *r = ctx;
    r->replies++;
    r->reply.version = f->version;
    r->reply.type = f->type;
    r->reply.seq = f->seq;
    r->reply.len = f->len;
    memcpy(r->reply.payload, f->payload, f->len);
}

/* Sends a request through encoder, decoder and board; the reply lands in r->reply. */
static void request_v(rig *r, uint8_t version, uint8_t type, const uint8_t *p, size_t len)
{
    uint8_t wire[300], tx[MCP_MAX_FRAME_ON_WIRE];
    size_t n = mcp_encode_frame_v(version, type, r->host_seq++, p, len, wire, sizeof wire);
    size_t i;
    r->replies = 0;
    for (i = 0; i < n; i++) {
        mcp_frame f;
        if (mcp_decoder_feed(&r->to_board, wire[i], &f) == MCP_FEED_FRAME) {
            size_t m = mcb_handle_frame(&r->board, &f, tx, sizeof tx);
            mcp_decoder_feed_span(&r->to_host, tx, m, keep_reply, r);
        }
    }
}

static void request(rig *r, uint8_t type, const uint8_t *p, size_t len)
{
    request_v(r, 1, type, p, len);
}

static void get_cal(rig *r, uint8_t which)
{
    request(r, MCP_T_GET_CAL, &which, 1);
}

static int is_ack(const rig *r, uint8_t type)
{
    return r->replies == 1 && r->reply.type == MCP_T_ACK && r->reply.len == 2 &&
           r->reply.payload[0] == (uint8_t)(r->host_seq - 1) && r->reply.payload[1] == type;
}

static int is_nak(const rig *r, uint8_t type, uint8_t code)
{
    return r->replies == 1 && r->reply.type == MCP_T_NAK && r->reply.len == 3 &&
           r->reply.payload[0] == (uint8_t)(r->host_seq - 1) && r->reply.payload[1] == type &&
           r->reply.payload[2] == code;
}

static int is_cal(const rig *r, uint8_t which, const uint8_t rec[MCR_RECORD_LEN])
{
    return r->replies == 1 && r->reply.type == MCP_T_CAL && r->reply.len == 94 &&
           r->reply.payload[0] == (uint8_t)(r->host_seq - 1) && r->reply.payload[1] == which &&
           memcmp(&r->reply.payload[2], rec, MCR_RECORD_LEN) == 0;
}

static void test_board(void)
{
    static rig r;
    uint8_t identity[MCR_RECORD_LEN], r1[MCR_RECORD_LEN], r2[MCR_RECORD_LEN], bad[MCR_RECORD_LEN];
    const uint8_t range[2] = {1, 1};
    mcr_record id;
    int expected_seq;

    mcr_identity(&id);
    mcr_pack(&id, identity);
    make_record(1, r1);
    make_record(2, r2);
    memset(&r, 0, sizeof r);
    fake_flash_init(&r.flash, 1, 4);
    rig_boot(&r);

    begin("board identify");
    request(&r, MCP_T_IDENTIFY, range, 2);
    check(r.replies == 1 && r.reply.type == MCP_T_IDENTITY && r.reply.len == 36 + 6, "IDENTITY length %u",
          (unsigned)r.reply.len);
    check(r.reply.payload[0] == 1 && r.reply.payload[1] == 1 && r.reply.payload[2] == 2 &&
              r.reply.payload[3] == 3,
          "versions");
    check(mcp_get_u32le(&r.reply.payload[4]) == 0x07 && r.reply.payload[8] == 0x07, "caps, sensors");
    check(mcp_get_u16le(&r.reply.payload[9]) == 100 && mcp_get_u16le(&r.reply.payload[13]) == 20, "rates");
    check(mcp_get_f32le(&r.reply.payload[23]) == 0.15f, "mag scale");
    check(memcmp(&r.reply.payload[27], "\x01\x02\x03\x04\x05\x06\x07\x08", 8) == 0, "uid");
    check(r.reply.payload[35] == 6 && memcmp(&r.reply.payload[36], "tester", 6) == 0, "name");
    request(&r, MCP_T_IDENTIFY, range, 0);
    check(is_nak(&r, MCP_T_IDENTIFY, MCP_E_BAD_LENGTH), "IDENTIFY without payload -> BAD_LENGTH");
    end();

    begin("board unknown type and version");
    request(&r, 0x3F, NULL, 0);
    check(is_nak(&r, 0x3F, MCP_E_UNKNOWN_TYPE), "0x3F -> UNKNOWN_TYPE");
    request(&r, MCP_T_ACK, range, 2);
    check(is_nak(&r, MCP_T_ACK, MCP_E_UNKNOWN_TYPE), "a board->host type -> UNKNOWN_TYPE");
    request_v(&r, 2, MCP_T_IDENTIFY, range, 2);
    check(is_nak(&r, MCP_T_IDENTIFY, MCP_E_UNSUPPORTED_VERSION) && r.reply.version == 1,
          "version 2 -> UNSUPPORTED_VERSION in a version-1 frame");
    end();

    begin("board calibration staging, commit, revert, factory reset");
    get_cal(&r, 0);
    check(is_cal(&r, 0, identity), "active is identity on a fresh board");
    get_cal(&r, 1);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_NOTHING_STAGED), "nothing staged");
    get_cal(&r, 2);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_NOTHING_STAGED), "nothing stored");
    get_cal(&r, 3);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_OUT_OF_RANGE), "which 3");
    request(&r, MCP_T_GET_CAL, NULL, 0);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_BAD_LENGTH), "GET_CAL without payload");
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_nak(&r, MCP_T_COMMIT, MCP_E_NOTHING_STAGED), "commit with nothing staged");

    request(&r, MCP_T_SET_CAL, r1, 91);
    check(is_nak(&r, MCP_T_SET_CAL, MCP_E_BAD_LENGTH), "SET_CAL 91 bytes");
    memcpy(bad, r1, sizeof bad);
    request(&r, MCP_T_SET_CAL, r1, 0);
    check(is_nak(&r, MCP_T_SET_CAL, MCP_E_BAD_LENGTH), "SET_CAL empty");
    {
        uint8_t longer[93];
        memcpy(longer, r1, 92);
        longer[92] = 0;
        request(&r, MCP_T_SET_CAL, longer, 93);
        check(is_nak(&r, MCP_T_SET_CAL, MCP_E_BAD_LENGTH), "SET_CAL 93 bytes");
    }
    memcpy(bad, r1, sizeof bad);
    bad[20] ^= 0x04;
    request(&r, MCP_T_SET_CAL, bad, 92);
    check(is_nak(&r, MCP_T_SET_CAL, MCP_E_BAD_CRC), "SET_CAL bad record CRC");
    {
        mcr_record out_of_range;
        mcr_identity(&out_of_range);
        out_of_range.dip_deg = 95.0f;
        mcr_pack(&out_of_range, bad);
    }
    request(&r, MCP_T_SET_CAL, bad, 92);
    check(is_nak(&r, MCP_T_SET_CAL, MCP_E_OUT_OF_RANGE), "SET_CAL dip 95");
    request(&r, MCP_T_SET_CAL, r1, 92);
    check(is_ack(&r, MCP_T_SET_CAL), "SET_CAL good");
    get_cal(&r, 1);
    check(is_cal(&r, 1, r1), "staged reads back");
    get_cal(&r, 0);
    check(is_cal(&r, 0, identity), "staging does not change the active record");

    r.board.busy = 1;
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_nak(&r, MCP_T_COMMIT, MCP_E_BUSY), "busy board");
    r.board.busy = 0;
    r.flash.fail_writes = 1;
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_nak(&r, MCP_T_COMMIT, MCP_E_STORAGE_FAILURE), "dead flash -> STORAGE_FAILURE");
    r.flash.fail_writes = 0;
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_ack(&r, MCP_T_COMMIT), "commit after the failure (staging was kept)");
    check(r.events[MCB_EVENT_ACTIVE_CHANGED] == 1, "active-changed hook");
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "committed record is active");
    get_cal(&r, 2);
    check(is_cal(&r, 2, r1), "committed record is stored");
    get_cal(&r, 1);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_NOTHING_STAGED), "commit cleared staging");

    request(&r, MCP_T_SET_CAL, r2, 92);
    request(&r, MCP_T_REVERT, NULL, 0);
    check(is_ack(&r, MCP_T_REVERT), "revert");
    get_cal(&r, 1);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_NOTHING_STAGED), "revert dropped staging");
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "revert: active = stored");

    rig_boot(&r); /* power cycle on the same flash */
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "after reboot the stored record is active");

    request(&r, MCP_T_FACTORY_RESET, NULL, 0);
    check(is_ack(&r, MCP_T_FACTORY_RESET), "factory reset");
    get_cal(&r, 0);
    check(is_cal(&r, 0, identity), "factory reset: identity active");
    get_cal(&r, 2);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_NOTHING_STAGED), "factory reset: nothing stored");
    rig_boot(&r);
    get_cal(&r, 0);
    check(is_cal(&r, 0, identity), "factory reset survives reboot");
    end();

    begin("board streaming, samples, logs, sequence numbers");
    {
        const uint8_t rate[2] = {50, 0};
        mcb_sample s;
        uint8_t tx[MCP_MAX_FRAME_ON_WIRE];
        size_t n;
        int i;
        request(&r, MCP_T_STREAM_START, rate, 1);
        check(is_nak(&r, MCP_T_STREAM_START, MCP_E_BAD_LENGTH), "STREAM_START 1 byte");
        request(&r, MCP_T_STREAM_START, rate, 2);
        check(is_ack(&r, MCP_T_STREAM_START) && r.board.streaming && r.board.stream_rate_hz == 0,
              "stream start; rate ignored without RATE_CONTROL");
        check(r.events[MCB_EVENT_STREAM_START] == 1, "stream-start hook");
        expected_seq = r.reply.seq + 1;
        memset(&s, 0, sizeof s);
        s.timestamp_us = 0xFFFFFFF0UL;
        s.flags = MCP_SAMPLE_NO_NEW_MAG;
        s.accel[2] = -8192;
        s.gyro[0] = 300;
        s.mag[1] = -32768;
        r.board.sample_counter = 65535;
        for (i = 0; i < 2; i++) {
            n = mcb_encode_sample(&r.board, &s, tx, sizeof tx);
            r.replies = 0;
            mcp_decoder_feed_span(&r.to_host, tx, n, keep_reply, &r);
            check(r.replies == 1 && r.reply.type == MCP_T_SAMPLE && r.reply.len == 27 &&
                      r.reply.seq == (uint8_t)(expected_seq + i),
                  "sample frame %d", i);
            check(mcp_get_u32le(r.reply.payload) == 0xFFFFFFF0UL &&
                      mcp_get_u16le(&r.reply.payload[4]) == (uint16_t)(65535 + i) &&
                      r.reply.payload[6] == 1 && mcp_get_i16le(&r.reply.payload[11]) == -8192 &&
                      mcp_get_i16le(&r.reply.payload[13]) == 300 &&
                      mcp_get_i16le(&r.reply.payload[21]) == -32768 &&
                      mcp_get_u16le(&r.reply.payload[25]) == 0,
                  "sample fields %d (counter wraps)", i);
        }
        /* SPEC section 8: samples taken, sent or not. */
        n = mcb_encode_sample(&r.board, &s, tx, 10);
        check(n == 0 && r.board.sample_counter == 2, "a sample that does not fit still counts");
        mcb_skip_sample(&r.board);
        n = mcb_encode_sample(&r.board, &s, tx, sizeof tx);
        r.replies = 0;
        mcp_decoder_feed_span(&r.to_host, tx, n, keep_reply, &r);
        check(r.replies == 1 && mcp_get_u16le(&r.reply.payload[4]) == 3,
              "after one unsent and one skipped sample the counter reads 3 (gap of 2)");
        {
            char text[300];
            memset(text, 'x', sizeof text);
            n = mcb_encode_log(&r.board, 2, text, sizeof text, tx, sizeof tx);
            r.replies = 0;
            mcp_decoder_feed_span(&r.to_host, tx, n, keep_reply, &r);
            check(r.replies == 1 && r.reply.type == MCP_T_LOG && r.reply.len == 245 &&
                      r.reply.payload[0] == 2 && r.reply.payload[244] == 'x',
                  "log cut to 244 text bytes");
        }
        request(&r, MCP_T_STREAM_STOP, NULL, 0);
        check(is_ack(&r, MCP_T_STREAM_STOP) && !r.board.streaming, "stream stop");
        r.board.tx_seq = 255;
        request(&r, MCP_T_STREAM_STOP, NULL, 0);
        check(r.reply.seq == 255, "seq 255");
        request(&r, MCP_T_STREAM_STOP, NULL, 0);
        check(r.reply.seq == 0, "seq wraps to 0");
        check(r.to_host.crc_errors == 0 && r.to_host.framing_errors == 0 &&
                  r.to_board.crc_errors == 0 && r.to_board.framing_errors == 0,
              "no decode errors in either direction");
    }
    end();
}

/* Board edge cases: SPEC sections 4 (FACTORY_RESET, REVERT), 6 (capabilities), 11 step 5. */
static void test_board_edges(void)
{
    static rig r;
    uint8_t identity[MCR_RECORD_LEN], r1[MCR_RECORD_LEN], r2[MCR_RECORD_LEN];
    const uint8_t rate[2] = {0, 0};
    mcr_record id;

    mcr_identity(&id);
    mcr_pack(&id, identity);
    make_record(1, r1);
    make_record(2, r2);

    begin("board: FACTORY_RESET while busy is refused and erases nothing");
    memset(&r, 0, sizeof r);
    fake_flash_init(&r.flash, 1, 4);
    rig_boot(&r);
    request(&r, MCP_T_SET_CAL, r1, 92);
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_ack(&r, MCP_T_COMMIT), "commit");
    r.board.busy = 1;
    request(&r, MCP_T_FACTORY_RESET, NULL, 0);
    check(is_nak(&r, MCP_T_FACTORY_RESET, MCP_E_BUSY), "busy -> BUSY");
    r.board.busy = 0;
    get_cal(&r, 2);
    check(is_cal(&r, 2, r1), "the stored record is still there");
    end();

    begin("board: REVERT during a flash read error NAKs and keeps the active record");
    request(&r, MCP_T_SET_CAL, r2, 92);
    r.flash.fail_read_at = r.flash.reads + 1;
    request(&r, MCP_T_REVERT, NULL, 0);
    check(is_nak(&r, MCP_T_REVERT, MCP_E_STORAGE_FAILURE), "read error -> STORAGE_FAILURE");
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "active is still the committed record, not identity");
    get_cal(&r, 1);
    check(is_cal(&r, 1, r2), "a refused REVERT keeps staging too");
    request(&r, MCP_T_REVERT, NULL, 0);
    check(is_ack(&r, MCP_T_REVERT), "REVERT once the flash reads again");
    end();

    begin("board: a NAK'd COMMIT never becomes active (REVERT, reboot)");
    request(&r, MCP_T_SET_CAL, r2, 92);
    r.flash.fail_read_at = r.flash.reads + 3; /* the read-back after a complete write */
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_nak(&r, MCP_T_COMMIT, MCP_E_STORAGE_FAILURE), "read-back error -> STORAGE_FAILURE");
    request(&r, MCP_T_REVERT, NULL, 0);
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "REVERT after the refused commit: the old record");
    rig_boot(&r);
    get_cal(&r, 0);
    check(is_cal(&r, 0, r1), "reboot after the refused commit: the old record");
    end();

    /* SPEC 2.1: a 252-byte transmit buffer holds every frame; a smaller one is refused loudly. */
    begin("board: replies at the SPEC's minimum transmit buffer, refuses loudly below it");
    {
        uint8_t wire[40], tx[MCB_TX_BUFFER_MIN];
        size_t n = mcp_encode_frame(MCP_T_IDENTIFY, r.host_seq++, (const uint8_t *)"\x01\x01", 2, wire,
                                    sizeof wire);
        size_t i, m = 0;
        mcp_frame f;
        check(MCB_TX_BUFFER_MIN == 252, "minimum buffer 252");
        for (i = 0; i < n; i++) {
            if (mcp_decoder_feed(&r.to_board, wire[i], &f) == MCP_FEED_FRAME) {
                m = mcb_handle_frame(&r.board, &f, tx, 252);
                check(m > 0, "reply in a 252-byte buffer");
                check(mcb_handle_frame(&r.board, &f, tx, 251) == 0 && r.board.tx_too_small == 1 &&
                          r.events[MCB_EVENT_TX_TOO_SMALL] == 1,
                      "251 bytes: no reply, counted, hook told");
            }
        }
        check(m > 0, "request decoded");
    }
    end();

    begin("board: requests for capabilities it does not announce are refused");
    r.board.identity.capabilities = 0;
    request(&r, MCP_T_STREAM_START, rate, 2);
    check(is_nak(&r, MCP_T_STREAM_START, MCP_E_UNKNOWN_TYPE) && !r.board.streaming,
          "STREAM_START without CAN_STREAM");
    request(&r, MCP_T_STREAM_STOP, NULL, 0);
    check(is_ack(&r, MCP_T_STREAM_STOP), "STREAM_STOP is always safe");
    request(&r, MCP_T_FACTORY_RESET, NULL, 0);
    check(is_nak(&r, MCP_T_FACTORY_RESET, MCP_E_UNKNOWN_TYPE), "FACTORY_RESET without the bit");
    request(&r, MCP_T_SET_CAL, r2, 92);
    request(&r, MCP_T_COMMIT, NULL, 0);
    check(is_nak(&r, MCP_T_COMMIT, MCP_E_STORAGE_FAILURE), "COMMIT without CAN_STORE");
    get_cal(&r, 2);
    check(is_nak(&r, MCP_T_GET_CAL, MCP_E_STORAGE_FAILURE), "GET_CAL stored without CAN_STORE");
    r.board.identity.capabilities = MCP_CAP_FACTORY_RESET; /* reset without storage: ACK */
    request(&r, MCP_T_FACTORY_RESET, NULL, 0);
    check(is_ack(&r, MCP_T_FACTORY_RESET), "FACTORY_RESET with the bit but no storage");
    get_cal(&r, 0);
    check(is_cal(&r, 0, identity), "identity active");
    check(mcs_slot_valid(r.flash.mem, NULL) || mcs_slot_valid(&r.flash.mem[256], NULL),
          "storage the board does not announce is left alone");
    end();
}

int main(int argc, char **argv)
{
    if (argc != 3) {
        fprintf(stderr, "usage: %s FRAMES.txt RECORDS.txt\n", argv[0]);
        return 2;
    }
    test_crc();
    test_little_endian();
    test_cobs();
    test_frame_encoder();
    test_decoder_edges();
    test_frame_vectors(argv[1]);
    test_record_rules();
    test_record_vectors(argv[2]);
    test_storage_basics();
    test_storage_power_cuts();
    test_storage_write_cycles();
    test_storage_torn_generation();
    test_board();
    test_board_edges();
    printf("%d passed, %d failed\n", g_passed, g_failed);
    return g_failed == 0 ? 0 : 1;
}
