/* The 92-byte calibration record: pack, unpack, validate. */
#include "magcal_record.h"

#include "magcal_proto.h"

/* Physical bounds, SPEC.md section 9 "Checks" (the Python side: firmware_protocol/record.py).
 * Soft-iron diagonal/off-diagonal and field follow ArduPilot's compass calibrator
 * (libraries/AP_Compass, CompassCalibrator.cpp: diagonals 0.2..5, off-diagonals below 1, field radius
 * 150..950 mGauss); the hard-iron limit is above ArduPilot's 1800 mGauss because phones read real offsets
 * of up to about 550 uT (SPEC.md section 9). */
#define HARD_IRON_MAX_UT 600.0f
#define SOFT_DIAG_MIN 0.2f
#define SOFT_DIAG_MAX 5.0f
#define SOFT_OFFDIAG_LIMIT 1.0f /* |x| must be strictly below */
#define SOFT_CONDITION_MAX 15.0 /* Frobenius condition number */
#define DEVIATION_MAX_DEG 45.0f
#define FIELD_MIN_UT 15.0f /* or exactly 0: not measured */
#define FIELD_MAX_UT 95.0f
#define DIP_MAX_DEG 90.0f

/* Field offsets. */
#define OFF_VERSION 0
#define OFF_METHOD 1
#define OFF_FLAGS 2
#define OFF_HARD 4
#define OFF_SOFT 16
#define OFF_DEV 52
#define OFF_FIELD 72
#define OFF_DIP 76
#define OFF_QUALITY 80
#define OFF_TIME 84

void mcr_identity(mcr_record *rec)
{
    int i;
    rec->format_version = MCR_FORMAT_VERSION;
    rec->method = MCR_METHOD_IDENTITY;
    rec->flags = 0;
    for (i = 0; i < 3; i++) {
        rec->hard_iron[i] = 0.0f;
    }
    for (i = 0; i < 9; i++) {
        rec->soft_iron[i] = (i % 4 == 0) ? 1.0f : 0.0f; /* indices 0, 4, 8 */
    }
    for (i = 0; i < 5; i++) {
        rec->deviation[i] = 0.0f;
    }
    rec->field_uT = 0.0f;
    rec->dip_deg = 0.0f;
    rec->quality = 0.0f;
    rec->timestamp = 0;
}

void mcr_pack(const mcr_record *rec, uint8_t out[MCR_RECORD_LEN])
{
    int i;
    out[OFF_VERSION] = rec->format_version;
    out[OFF_METHOD] = rec->method;
    mcp_put_u16le(&out[OFF_FLAGS], rec->flags);
    for (i = 0; i < 3; i++) {
        mcp_put_f32le(&out[OFF_HARD + 4 * i], rec->hard_iron[i]);
    }
    for (i = 0; i < 9; i++) {
        mcp_put_f32le(&out[OFF_SOFT + 4 * i], rec->soft_iron[i]);
    }
    for (i = 0; i < 5; i++) {
        mcp_put_f32le(&out[OFF_DEV + 4 * i], rec->deviation[i]);
    }
    mcp_put_f32le(&out[OFF_FIELD], rec->field_uT);
    mcp_put_f32le(&out[OFF_DIP], rec->dip_deg);
    mcp_put_f32le(&out[OFF_QUALITY], rec->quality);
    mcp_put_u32le(&out[OFF_TIME], rec->timestamp);
    mcp_put_u32le(&out[MCR_CRC_OFFSET], mcp_crc32(0, out, MCR_CRC_OFFSET));
}

int mcr_is_nonfinite(float v)
{
    return ((mcp_f32_bits(v) >> 23) & 0xFFu) == 0xFFu;
}

static float absf(float v)
{
    return v < 0.0f ? -v : v;
}

/* det(S) > 0 and |S|_F * |adj S|_F <= SOFT_CONDITION_MAX * det(S), squared so no sqrt (no
 * libm) is needed. Doubles, in the same order as firmware_protocol/record.py, so both sides
 * agree. A singular or mirror-image matrix (det <= 0) is refused too. */
static int soft_iron_well_conditioned(const float m[9])
{
    double a = m[0], b = m[1], c = m[2], d = m[3], e = m[4], f = m[5], g = m[6], h = m[7], i = m[8];
    double cof[9], det, norm2, adj2 = 0.0;
    int k;
    cof[0] = e * i - f * h;
    cof[1] = f * g - d * i;
    cof[2] = d * h - e * g;
    cof[3] = c * h - b * i;
    cof[4] = a * i - c * g;
    cof[5] = b * g - a * h;
    cof[6] = b * f - c * e;
    cof[7] = c * d - a * f;
    cof[8] = a * e - b * d;
    det = a * cof[0] + b * cof[1] + c * cof[2];
    norm2 = a * a + b * b + c * c + d * d + e * e + f * f + g * g + h * h + i * i;
    for (k = 0; k < 9; k++) {
        adj2 += cof[k] * cof[k];
    }
    if (!(det > 0.0)) {
        return 0;
    }
    return norm2 * adj2 <= SOFT_CONDITION_MAX * SOFT_CONDITION_MAX * det * det;
}

mcr_status mcr_check_ranges(const mcr_record *rec)
{
    int i;
    if (rec->format_version != MCR_FORMAT_VERSION) {
        return MCR_OUT_OF_RANGE;
    }
    /* Non-finite values first: every comparison below is false for NaN. */
    for (i = 0; i < 3; i++) {
        if (mcr_is_nonfinite(rec->hard_iron[i])) return MCR_OUT_OF_RANGE;
    }
    for (i = 0; i < 9; i++) {
        if (mcr_is_nonfinite(rec->soft_iron[i])) return MCR_OUT_OF_RANGE;
    }
    for (i = 0; i < 5; i++) {
        if (mcr_is_nonfinite(rec->deviation[i])) return MCR_OUT_OF_RANGE;
    }
    if (mcr_is_nonfinite(rec->field_uT) || mcr_is_nonfinite(rec->dip_deg) ||
        mcr_is_nonfinite(rec->quality)) {
        return MCR_OUT_OF_RANGE;
    }

    for (i = 0; i < 3; i++) {
        if (absf(rec->hard_iron[i]) > HARD_IRON_MAX_UT) return MCR_OUT_OF_RANGE;
    }
    for (i = 0; i < 9; i++) {
        float v = rec->soft_iron[i];
        if (i % 4 == 0) {
            if (v < SOFT_DIAG_MIN || v > SOFT_DIAG_MAX) return MCR_OUT_OF_RANGE;
        } else if (absf(v) >= SOFT_OFFDIAG_LIMIT) {
            return MCR_OUT_OF_RANGE;
        }
    }
    if (!soft_iron_well_conditioned(rec->soft_iron)) return MCR_OUT_OF_RANGE;
    for (i = 0; i < 5; i++) {
        if (absf(rec->deviation[i]) > DEVIATION_MAX_DEG) return MCR_OUT_OF_RANGE;
    }
    if (rec->field_uT != 0.0f && (rec->field_uT < FIELD_MIN_UT || rec->field_uT > FIELD_MAX_UT)) {
        return MCR_OUT_OF_RANGE;
    }
    if (rec->dip_deg < -DIP_MAX_DEG || rec->dip_deg > DIP_MAX_DEG) return MCR_OUT_OF_RANGE;
    if (rec->quality < 0.0f) return MCR_OUT_OF_RANGE;
    return MCR_OK;
}

mcr_status mcr_unpack(const uint8_t *data, size_t len, mcr_record *rec)
{
    mcr_record r;
    mcr_status status;
    int i;

    if (len != MCR_RECORD_LEN || data == NULL) {
        return MCR_BAD_LENGTH;
    }
    if (mcp_crc32(0, data, MCR_CRC_OFFSET) != mcp_get_u32le(&data[MCR_CRC_OFFSET])) {
        return MCR_BAD_CRC;
    }
    r.format_version = data[OFF_VERSION];
    r.method = data[OFF_METHOD];
    r.flags = mcp_get_u16le(&data[OFF_FLAGS]);
    for (i = 0; i < 3; i++) {
        r.hard_iron[i] = mcp_get_f32le(&data[OFF_HARD + 4 * i]);
    }
    for (i = 0; i < 9; i++) {
        r.soft_iron[i] = mcp_get_f32le(&data[OFF_SOFT + 4 * i]);
    }
    for (i = 0; i < 5; i++) {
        r.deviation[i] = mcp_get_f32le(&data[OFF_DEV + 4 * i]);
    }
    r.field_uT = mcp_get_f32le(&data[OFF_FIELD]);
    r.dip_deg = mcp_get_f32le(&data[OFF_DIP]);
    r.quality = mcp_get_f32le(&data[OFF_QUALITY]);
    r.timestamp = mcp_get_u32le(&data[OFF_TIME]);

    status = mcr_check_ranges(&r);
    if (status == MCR_OK && rec != NULL) {
        *rec = r;
    }
    return status;
}

uint8_t mcr_status_to_error(mcr_status status)
{
    switch (status) {
    case MCR_BAD_CRC:
        return MCP_E_BAD_CRC;
    case MCR_BAD_LENGTH:
        return MCP_E_BAD_LENGTH;
    case MCR_OUT_OF_RANGE:
        return MCP_E_OUT_OF_RANGE;
    default:
        return 0;
    }
}
