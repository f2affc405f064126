/*
 * Two-slot persistent storage of the calibration record (flash sectors or a 24Cxx EEPROM).
 *
 * Slot layout (100 bytes): u32 generation, 92-byte record, u32 CRC-32 over bytes 0..95.
 * A slot is valid when its CRC matches, its generation != 0xFFFFFFFF and the record's own
 * CRC matches. Boot takes the valid slot with the larger generation, else the identity
 * record. A commit erases and rewrites only the target slot (the invalid one, else the
 * older one), so a power cut at any step leaves the previous record in force.
 *
 * Write order inside a commit: the write units holding the record and slot CRC first,
 * the unit holding the generation last. Until that last unit lands the generation reads
 * 0xFFFFFFFF ("erased"), so a torn slot is invalid by construction, not only by CRC luck.
 */
#ifndef MAGCAL_STORAGE_H
#define MAGCAL_STORAGE_H

#include <stddef.h>
#include <stdint.h>

#include "magcal_record.h"

#ifdef __cplusplus
extern "C" {
#endif

#define MCS_SLOT_LEN 100u
#define MCS_SLOT_CRC_OFFSET 96u
#define MCS_GENERATION_ERASED 0xFFFFFFFFUL
#define MCS_MAX_WRITE_SPAN 128u /* slot image padded to write_size must fit in this */

/* The board's non-volatile memory. Each function returns 0 on success, non-zero on error.
 * write() is always called with len == write_size at an address aligned to write_size
 * relative to the slot start; programming may only clear bits (NOR flash) or replace them
 * (EEPROM): the storage layer erases first either way. erase() clears erase_size bytes at
 * a slot address to 0xFF; set it to NULL for EEPROMs (the slot is then overwritten with
 * 0xFF through write()). */
typedef struct {
    int (*read)(void *ctx, uint32_t addr, uint8_t *buf, size_t len);
    int (*write)(void *ctx, uint32_t addr, const uint8_t *buf, size_t len);
    int (*erase)(void *ctx, uint32_t addr, uint32_t len);
    void *ctx;
    uint32_t slot_addr[2]; /* e.g. two sector starts, or 0 and 128 on a 24C02 */
    uint32_t erase_size;   /* sector size (bytes erase() clears); ignored when erase is NULL */
    uint16_t write_size;   /* program unit: 1 (byte), 4 (word), 8 (EEPROM page)... */
} mcs_flash;

typedef struct {
    const mcs_flash *flash;
    uint8_t valid[2];
    uint32_t generation[2]; /* meaningful where valid */
    uint8_t poisoned[2];    /* a refused commit's slot that could not be erased: ignored until
                               the next good commit or factory reset (RAM only) */
} mcs_store;

typedef enum {
    MCS_OK = 0,
    MCS_EMPTY = 1,          /* no valid slot: the identity record is in force */
    MCS_IO_ERROR = -1,      /* a read, write or erase callback failed */
    MCS_BAD_GEOMETRY = -2,  /* slots overlap, write_size 0 or too large */
    MCS_VERIFY_FAILED = -3, /* read-back after a commit did not match */
    MCS_BAD_RECORD = -4,    /* the record to commit failed mcr_unpack */
    MCS_EXHAUSTED = -5      /* generation counter would reach 0xFFFFFFFF */
} mcs_status;

/* Pure slot helpers (no flash access). */
void mcs_pack_slot(uint32_t generation, const uint8_t record[MCR_RECORD_LEN],
                   uint8_t out[MCS_SLOT_LEN]);
/* 1 when valid (and *generation set when non-NULL), else 0. */
int mcs_slot_valid(const uint8_t slot[MCS_SLOT_LEN], uint32_t *generation);

/* Scans both slots and copies the record in force (newest valid slot, else the identity
 * record) into active[92]. Returns MCS_OK, MCS_EMPTY or an error (active then = identity). */
mcs_status mcs_boot(mcs_store *store, const mcs_flash *flash, uint8_t active[MCR_RECORD_LEN]);

/* Re-reads the flash: the stored record (newest valid slot) into out, as mcs_boot. */
mcs_status mcs_load(mcs_store *store, uint8_t out[MCR_RECORD_LEN]);

/* Index of the newest valid slot after the last scan, or -1. */
int mcs_newest_slot(const mcs_store *store);

/* Persists a 92-byte record (validated with mcr_unpack first) in the target slot. On any
 * failure after the target's erase began (write, read-back or verify) the target is erased
 * again, so a commit reported as failed never becomes the record in force later. */
mcs_status mcs_commit(mcs_store *store, const uint8_t record[MCR_RECORD_LEN]);

/* Erases both slots, the older one first so an interrupted reset never brings back an
 * older record than the one in force. */
mcs_status mcs_factory_reset(mcs_store *store);

#ifdef __cplusplus
}
#endif

#endif /* MAGCAL_STORAGE_H */
