/* Board-side protocol state machine: one reply per request. */
#include "magcal_board.h"

#define CAL_PAYLOAD_LEN (2u + MCR_RECORD_LEN)
#define LOG_TEXT_MAX (MCP_MAX_PAYLOAD - 1u)

enum { WHICH_ACTIVE = 0, WHICH_STAGED = 1, WHICH_STORED = 2 };

static void copy_bytes(uint8_t *dst, const uint8_t *src, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        dst[i] = src[i];
    }
}

static void notify(mcb_board *b, mcb_event event)
{
    if (b->hook != NULL) {
        b->hook(b->hook_ctx, b, event);
    }
}

/* Every frame the board sends goes through here so tx_seq counts +1 per frame. */
static size_t send(mcb_board *b, uint8_t type, const uint8_t *payload, size_t len,
                   uint8_t *out, size_t cap)
{
    size_t n = mcp_encode_frame(type, b->tx_seq, payload, len, out, cap);
    if (n > 0) {
        b->tx_seq = (uint8_t)(b->tx_seq + 1u);
    }
    return n;
}

static size_t ack(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    uint8_t p[2];
    p[0] = req->seq;
    p[1] = req->type;
    return send(b, MCP_T_ACK, p, sizeof p, out, cap);
}

static size_t nak(mcb_board *b, const mcp_frame *req, uint8_t code, uint8_t *out, size_t cap)
{
    uint8_t p[3];
    p[0] = req->seq;
    p[1] = req->type;
    p[2] = code;
    return send(b, MCP_T_NAK, p, sizeof p, out, cap);
}

static int has_cap(const mcb_board *b, uint32_t cap)
{
    return (b->identity.capabilities & cap) != 0;
}

/* Storage is used only when the board both has it and announces it (SPEC section 6). */
static int has_storage(const mcb_board *b)
{
    return b->flash != NULL && has_cap(b, MCP_CAP_CAN_STORE);
}

static void identity_record(uint8_t out[MCR_RECORD_LEN])
{
    mcr_record id;
    mcr_identity(&id);
    mcr_pack(&id, out);
}

mcs_status mcb_init(mcb_board *board, const mcb_identity *identity, const mcs_flash *flash)
{
    board->identity = *identity;
    if (board->identity.name_len > MCB_NAME_MAX) {
        board->identity.name_len = MCB_NAME_MAX;
    }
    board->flash = flash;
    board->has_staged = 0;
    board->streaming = 0;
    board->stream_rate_hz = 0;
    board->busy = 0;
    board->tx_seq = 0;
    board->sample_counter = 0;
    board->tx_too_small = 0;
    board->hook = NULL;
    board->hook_ctx = NULL;
    if (flash == NULL) {
        board->store.flash = NULL;
        board->store.valid[0] = board->store.valid[1] = 0;
        board->store.poisoned[0] = board->store.poisoned[1] = 0;
        identity_record(board->active);
        board->last_storage_status = MCS_EMPTY;
    } else {
        board->last_storage_status = mcs_boot(&board->store, flash, board->active);
    }
    return board->last_storage_status;
}

static size_t reply_identity(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    uint8_t p[MCB_IDENTITY_FIXED_LEN + MCB_NAME_MAX];
    const mcb_identity *id = &b->identity;
    size_t i;

    if (req->len < 2) {
        return nak(b, req, MCP_E_BAD_LENGTH, out, cap);
    }
    /* The host's version range is its business: it stops if ours is outside it. */
    p[0] = MCP_PROTOCOL_VERSION;
    p[1] = id->fw_major;
    p[2] = id->fw_minor;
    p[3] = id->fw_patch;
    mcp_put_u32le(&p[4], id->capabilities);
    p[8] = id->sensors;
    mcp_put_u16le(&p[9], id->accel_rate_hz);
    mcp_put_u16le(&p[11], id->gyro_rate_hz);
    mcp_put_u16le(&p[13], id->mag_rate_hz);
    mcp_put_f32le(&p[15], id->accel_scale);
    mcp_put_f32le(&p[19], id->gyro_scale);
    mcp_put_f32le(&p[23], id->mag_scale);
    copy_bytes(&p[27], id->unique_id, 8);
    p[35] = id->name_len;
    for (i = 0; i < id->name_len; i++) {
        p[MCB_IDENTITY_FIXED_LEN + i] = (uint8_t)id->name[i];
    }
    return send(b, MCP_T_IDENTITY, p, MCB_IDENTITY_FIXED_LEN + id->name_len, out, cap);
}

static size_t reply_cal(mcb_board *b, const mcp_frame *req, uint8_t which,
                        const uint8_t record[MCR_RECORD_LEN], uint8_t *out, size_t cap)
{
    uint8_t p[CAL_PAYLOAD_LEN];
    p[0] = req->seq;
    p[1] = which;
    copy_bytes(&p[2], record, MCR_RECORD_LEN);
    return send(b, MCP_T_CAL, p, sizeof p, out, cap);
}

static size_t handle_get_cal(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    uint8_t stored[MCR_RECORD_LEN];
    mcs_status st;

    if (req->len < 1) {
        return nak(b, req, MCP_E_BAD_LENGTH, out, cap);
    }
    switch (req->payload[0]) {
    case WHICH_ACTIVE:
        return reply_cal(b, req, WHICH_ACTIVE, b->active, out, cap);
    case WHICH_STAGED:
        if (!b->has_staged) {
            return nak(b, req, MCP_E_NOTHING_STAGED, out, cap);
        }
        return reply_cal(b, req, WHICH_STAGED, b->staged, out, cap);
    case WHICH_STORED:
        if (!has_storage(b)) {
            return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap);
        }
        /* Read the flash itself, so the host verifies what really persisted. */
        st = mcs_load(&b->store, stored);
        b->last_storage_status = st;
        if (st == MCS_EMPTY) {
            return nak(b, req, MCP_E_NOTHING_STAGED, out, cap);
        }
        if (st != MCS_OK) {
            return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap);
        }
        return reply_cal(b, req, WHICH_STORED, stored, out, cap);
    default:
        return nak(b, req, MCP_E_OUT_OF_RANGE, out, cap);
    }
}

static size_t handle_set_cal(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    mcr_status st;
    /* The payload is exactly one record: a record of another length is BAD_LENGTH (the
     * record rule wins over the general "ignore trailing bytes" rule, as in the Python codec). */
    st = mcr_unpack(req->payload, req->len, NULL);
    if (st != MCR_OK) {
        return nak(b, req, mcr_status_to_error(st), out, cap);
    }
    copy_bytes(b->staged, req->payload, MCR_RECORD_LEN);
    b->has_staged = 1;
    return ack(b, req, out, cap);
}

static size_t handle_commit(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    mcs_status st;
    if (!b->has_staged) {
        return nak(b, req, MCP_E_NOTHING_STAGED, out, cap);
    }
    if (b->busy) {
        return nak(b, req, MCP_E_BUSY, out, cap);
    }
    if (!has_storage(b)) {
        return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap);
    }
    st = mcs_commit(&b->store, b->staged);
    b->last_storage_status = st;
    if (st != MCS_OK) {
        return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap); /* staging kept: host may retry */
    }
    copy_bytes(b->active, b->staged, MCR_RECORD_LEN);
    b->has_staged = 0;
    notify(b, MCB_EVENT_ACTIVE_CHANGED);
    return ack(b, req, out, cap);
}

static size_t handle_revert(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    uint8_t stored[MCR_RECORD_LEN];
    if (!has_storage(b)) {
        identity_record(stored);
    } else {
        /* mcs_load gives the identity record when nothing valid is stored (MCS_EMPTY); a read
         * error must not pass for "nothing stored", so it changes nothing and NAKs. */
        mcs_status st = mcs_load(&b->store, stored);
        b->last_storage_status = st;
        if (st != MCS_OK && st != MCS_EMPTY) {
            return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap);
        }
    }
    b->has_staged = 0;
    copy_bytes(b->active, stored, MCR_RECORD_LEN);
    notify(b, MCB_EVENT_ACTIVE_CHANGED);
    return ack(b, req, out, cap);
}

static size_t handle_factory_reset(mcb_board *b, const mcp_frame *req, uint8_t *out,
                                   size_t cap)
{
    if (!has_cap(b, MCP_CAP_FACTORY_RESET)) {
        return nak(b, req, MCP_E_UNKNOWN_TYPE, out, cap);
    }
    if (b->busy) {
        return nak(b, req, MCP_E_BUSY, out, cap);
    }
    if (has_storage(b)) {
        mcs_status st = mcs_factory_reset(&b->store);
        b->last_storage_status = st;
        if (st != MCS_OK) {
            return nak(b, req, MCP_E_STORAGE_FAILURE, out, cap);
        }
    }
    b->has_staged = 0;
    identity_record(b->active);
    notify(b, MCB_EVENT_ACTIVE_CHANGED);
    return ack(b, req, out, cap);
}

size_t mcb_handle_frame(mcb_board *b, const mcp_frame *req, uint8_t *out, size_t cap)
{
    if (cap < MCB_TX_BUFFER_MIN) {
        b->tx_too_small++;
        notify(b, MCB_EVENT_TX_TOO_SMALL);
        return 0;
    }
    if (req->version != MCP_PROTOCOL_VERSION) {
        return nak(b, req, MCP_E_UNSUPPORTED_VERSION, out, cap);
    }
    switch (req->type) {
    case MCP_T_IDENTIFY:
        return reply_identity(b, req, out, cap);
    case MCP_T_STREAM_START:
        if (!has_cap(b, MCP_CAP_CAN_STREAM)) {
            return nak(b, req, MCP_E_UNKNOWN_TYPE, out, cap);
        }
        if (req->len < 2) {
            return nak(b, req, MCP_E_BAD_LENGTH, out, cap);
        }
        b->stream_rate_hz = (b->identity.capabilities & MCP_CAP_RATE_CONTROL)
                                ? mcp_get_u16le(req->payload)
                                : 0;
        b->streaming = 1;
        notify(b, MCB_EVENT_STREAM_START);
        return ack(b, req, out, cap);
    case MCP_T_STREAM_STOP:
        b->streaming = 0;
        notify(b, MCB_EVENT_STREAM_STOP);
        return ack(b, req, out, cap);
    case MCP_T_GET_CAL:
        return handle_get_cal(b, req, out, cap);
    case MCP_T_SET_CAL:
        return handle_set_cal(b, req, out, cap);
    case MCP_T_COMMIT:
        return handle_commit(b, req, out, cap);
    case MCP_T_REVERT:
        return handle_revert(b, req, out, cap);
    case MCP_T_FACTORY_RESET:
        return handle_factory_reset(b, req, out, cap);
    default:
        return nak(b, req, MCP_E_UNKNOWN_TYPE, out, cap);
    }
}

size_t mcb_encode_sample(mcb_board *b, const mcb_sample *s, uint8_t *out, size_t cap)
{
    uint8_t p[MCB_SAMPLE_PAYLOAD_LEN];
    size_t n;
    int i;

    mcp_put_u32le(&p[0], s->timestamp_us);
    mcp_put_u16le(&p[4], b->sample_counter);
    p[6] = s->flags;
    for (i = 0; i < 3; i++) {
        mcp_put_i16le(&p[7 + 2 * i], s->accel[i]);
        mcp_put_i16le(&p[13 + 2 * i], s->gyro[i]);
        mcp_put_i16le(&p[19 + 2 * i], s->mag[i]);
    }
    /* The fields take 25 bytes; the design's 27-byte payload ends in a reserved u16, sent 0. */
    mcp_put_u16le(&p[25], 0);
    n = send(b, MCP_T_SAMPLE, p, sizeof p, out, cap);
    /* SPEC section 8: the counter counts samples taken, so the host sees the ones not sent. */
    mcb_skip_sample(b);
    return n;
}

void mcb_skip_sample(mcb_board *b)
{
    b->sample_counter = (uint16_t)(b->sample_counter + 1u);
}

size_t mcb_encode_log(mcb_board *b, uint8_t level, const char *text, size_t len, uint8_t *out,
                      size_t cap)
{
    uint8_t p[MCP_MAX_PAYLOAD];
    size_t i;
    if (len > LOG_TEXT_MAX) {
        len = LOG_TEXT_MAX;
    }
    p[0] = level;
    for (i = 0; i < len; i++) {
        p[1 + i] = (uint8_t)text[i];
    }
    return send(b, MCP_T_LOG, p, 1 + len, out, cap);
}
