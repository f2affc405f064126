/*
 * Board side of the magcal protocol: answers every decoded host request with exactly one
 * reply frame (IDENTITY, ACK, CAL or NAK) and encodes SAMPLE / LOG frames.
 *
 * Typical firmware loop:
 *   mcb_init(&board, &identity, &flash);          // boots storage: active = stored or identity
 *   for each received byte:
 *       if (mcp_decoder_feed(&dec, byte, &frame) == MCP_FEED_FRAME) {
 *           n = mcb_handle_frame(&board, &frame, tx, sizeof tx);
 *           uart_send(tx, n);
 *       }
 *   while (board.streaming) { n = mcb_encode_sample(&board, &sample, tx, sizeof tx); ... }
 *
 * board.active holds the 92-byte record in force, already validated; firmware that applies
 * the calibration reads it (mcr_unpack) whenever the MCB_EVENT_ACTIVE_CHANGED hook fires.
 */
#ifndef MAGCAL_BOARD_H
#define MAGCAL_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "magcal_proto.h"
#include "magcal_record.h"
#include "magcal_storage.h"

#ifdef __cplusplus
extern "C" {
#endif

#define MCB_NAME_MAX 32u
#define MCB_SAMPLE_PAYLOAD_LEN 27u
#define MCB_IDENTITY_FIXED_LEN 36u /* IDENTITY payload up to and including name_len */

/* What the board announces in IDENTITY. */
typedef struct {
    uint8_t fw_major, fw_minor, fw_patch;
    uint32_t capabilities; /* MCP_CAP_* */
    uint8_t sensors;       /* MCP_SENSOR_* */
    uint16_t accel_rate_hz, gyro_rate_hz, mag_rate_hz;
    float accel_scale; /* m/s^2 per count */
    float gyro_scale;  /* rad/s per count */
    float mag_scale;   /* uT per count */
    uint8_t unique_id[8];
    uint8_t name_len; /* 0..32 */
    char name[MCB_NAME_MAX];
} mcb_identity;

/* One sensor sample in raw counts, body FRD axes. */
typedef struct {
    uint32_t timestamp_us;
    uint8_t flags; /* MCP_SAMPLE_NO_NEW_MAG; the wire payload ends in a reserved u16 (0) */
    int16_t accel[3];
    int16_t gyro[3];
    int16_t mag[3];
} mcb_sample;

typedef enum {
    MCB_EVENT_STREAM_START, /* board.stream_rate_hz holds the requested rate (0 = native) */
    MCB_EVENT_STREAM_STOP,
    MCB_EVENT_ACTIVE_CHANGED, /* board.active changed (COMMIT, REVERT, FACTORY_RESET) */
    MCB_EVENT_TX_TOO_SMALL    /* mcb_handle_frame got out_cap < MCB_TX_BUFFER_MIN: no reply */
} mcb_event;

typedef struct mcb_board mcb_board;
typedef void (*mcb_event_hook)(void *ctx, mcb_board *board, mcb_event event);

struct mcb_board {
    mcb_identity identity;
    const mcs_flash *flash; /* NULL: no persistent storage (COMMIT -> STORAGE_FAILURE) */
    mcs_store store;
    uint8_t active[MCR_RECORD_LEN];
    uint8_t staged[MCR_RECORD_LEN];
    uint8_t has_staged;
    uint8_t streaming;
    uint16_t stream_rate_hz;
    uint8_t busy;          /* set by the firmware while it cannot write flash: COMMIT and
                              FACTORY_RESET -> BUSY */
    uint8_t tx_seq;        /* sequence number of the next frame this board sends */
    uint16_t sample_counter;
    mcs_status last_storage_status;
    uint32_t tx_too_small; /* requests left unanswered because out_cap < MCB_TX_BUFFER_MIN */
    mcb_event_hook hook; /* optional */
    void *hook_ctx;
};

/* Sets the identity, boots storage (active = newest valid slot or identity record). */
mcs_status mcb_init(mcb_board *board, const mcb_identity *identity, const mcs_flash *flash);

/* Transmit buffer every reply, SAMPLE and LOG fits in (SPEC section 2.1: 252 bytes). */
#define MCB_TX_BUFFER_MIN MCP_MAX_FRAME_ON_WIRE

/* Handles one decoded request and writes the reply frame (COBS + delimiter) into out.
 * Returns the reply's length. out_cap < MCB_TX_BUFFER_MIN is a firmware bug, reported
 * loudly rather than only by a silent host: nothing is done, 0 is returned, tx_too_small
 * counts it and the hook gets MCB_EVENT_TX_TOO_SMALL. */
size_t mcb_handle_frame(mcb_board *board, const mcp_frame *request, uint8_t *out,
                        size_t out_cap);

/* Encodes a SAMPLE frame; the board numbers samples itself (sample_counter). The counter
 * advances for every sample taken (SPEC section 8), also when out_cap is too small (0 is
 * returned then). */
size_t mcb_encode_sample(mcb_board *board, const mcb_sample *sample, uint8_t *out,
                         size_t out_cap);

/* Counts a sample the firmware took but will not send (e.g. its UART queue is full), so the
 * host sees the gap in sample_counter. */
void mcb_skip_sample(mcb_board *board);

/* Encodes a LOG frame (level 0 debug .. 3 error); text is cut at 244 bytes. */
size_t mcb_encode_log(mcb_board *board, uint8_t level, const char *text, size_t len,
                      uint8_t *out, size_t out_cap);

#ifdef __cplusplus
}
#endif

#endif /* MAGCAL_BOARD_H */
