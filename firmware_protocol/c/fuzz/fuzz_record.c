/*
 * libFuzzer harness: mcr_unpack against an independent range check in double precision.
 * Input byte 0 bit 0 set: the harness fixes the record CRC first, so the range rules are
 * reached for most inputs. Every accepted record must pack back to the same 92 bytes.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "magcal_proto.h"
#include "magcal_record.h"

static double f32(const uint8_t *p)
{
    uint32_t u = (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
    float f;
    memcpy(&f, &u, 4);
    return (double)f;
}

/* Frobenius condition number |S| |S^-1| through an explicit inverse (not the library's
 * squared form), or -1 when S is singular or a mirror image (det <= 0). */
static double condition(const uint8_t *r)
{
    double m[9], inv[9], det, n2 = 0.0, i2 = 0.0;
    int i;
    for (i = 0; i < 9; i++) m[i] = f32(&r[16 + 4 * i]);
    inv[0] = m[4] * m[8] - m[5] * m[7];
    inv[3] = m[5] * m[6] - m[3] * m[8];
    inv[6] = m[3] * m[7] - m[4] * m[6];
    det = m[0] * inv[0] + m[1] * inv[3] + m[2] * inv[6];
    if (!(det > 0.0)) return -1.0;
    inv[1] = m[2] * m[7] - m[1] * m[8];
    inv[4] = m[0] * m[8] - m[2] * m[6];
    inv[7] = m[1] * m[6] - m[0] * m[7];
    inv[2] = m[1] * m[5] - m[2] * m[4];
    inv[5] = m[2] * m[3] - m[0] * m[5];
    inv[8] = m[0] * m[4] - m[1] * m[3];
    for (i = 0; i < 9; i++) {
        n2 += m[i] * m[i];
        i2 += (inv[i] / det) * (inv[i] / det);
    }
    return sqrt(n2) * sqrt(i2);
}

/* 1 when the record's fields obey SPEC.md section 9, 0 when not, -1 when the soft-iron
 * condition number is too close to its limit for an independent computation to judge. */
static int ranges_ok(const uint8_t *r)
{
    int i;
    double cond, field;
    if (r[0] != 1) return 0;
    for (i = 0; i < 20; i++) {
        if (!isfinite(f32(&r[4 + 4 * i]))) return 0;
    }
    for (i = 0; i < 3; i++) if (fabs(f32(&r[4 + 4 * i])) > 600.0) return 0;
    for (i = 0; i < 9; i++) {
        double v = f32(&r[16 + 4 * i]);
        if (i == 0 || i == 4 || i == 8) {
            if (v < 0.2 || v > 5.0) return 0; /* 0.2 as a double, like the Python codec */
        } else if (fabs(v) >= 1.0) {
            return 0;
        }
    }
    cond = condition(r);
    if (cond < 0.0 || cond > 15.0 * (1.0 + 1e-9)) return 0;
    for (i = 0; i < 5; i++) if (fabs(f32(&r[52 + 4 * i])) > 45.0) return 0;
    field = f32(&r[72]);
    if (field != 0.0 && (field < 15.0 || field > 95.0)) return 0;
    if (f32(&r[76]) < -90.0 || f32(&r[76]) > 90.0) return 0;
    if (f32(&r[80]) < 0.0) return 0;
    return cond > 15.0 * (1.0 - 1e-9) ? -1 : 1;
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    uint8_t buf[512];
    mcr_record rec;
    mcr_status st;
    int crc_ok;

    if (size == 0 || size - 1 > sizeof buf) return 0;
    memcpy(buf, data + 1, size - 1);
    size--;
    if ((data[0] & 1) && size == MCR_RECORD_LEN) {
        mcp_put_u32le(&buf[88], mcp_crc32(0, buf, 88));
    }
    memset(&rec, 0xA5, sizeof rec);
    st = mcr_unpack(buf, size, &rec);
    if (size != MCR_RECORD_LEN) {
        if (st != MCR_BAD_LENGTH) abort();
        return 0;
    }
    crc_ok = mcp_crc32(0, buf, 88) == mcp_get_u32le(&buf[88]);
    if (!crc_ok) {
        if (st != MCR_BAD_CRC) abort();
        return 0;
    }
    if (ranges_ok(buf) >= 0 && (st == MCR_OK) != ranges_ok(buf)) abort();
    if (st != MCR_OK && st != MCR_OUT_OF_RANGE) abort();
    if (st == MCR_OK) {
        uint8_t again[MCR_RECORD_LEN];
        mcr_pack(&rec, again);
        if (memcmp(again, buf, MCR_RECORD_LEN) != 0) abort();
        if (mcr_check_ranges(&rec) != MCR_OK) abort();
    }
    return 0;
}
