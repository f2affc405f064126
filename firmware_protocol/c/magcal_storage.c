/* Two-slot persistent storage of the calibration record. */
#include "magcal_storage.h"

#include "magcal_proto.h"

static void copy_bytes(uint8_t *dst, const uint8_t *src, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        dst[i] = src[i];
    }
}

static size_t padded_slot_len(uint16_t write_size)
{
    return ((MCS_SLOT_LEN + write_size - 1u) / write_size) * write_size;
}

void mcs_pack_slot(uint32_t generation, const uint8_t record[MCR_RECORD_LEN],
                   uint8_t out[MCS_SLOT_LEN])
{
    mcp_put_u32le(out, generation);
    copy_bytes(&out[4], record, MCR_RECORD_LEN);
    mcp_put_u32le(&out[MCS_SLOT_CRC_OFFSET], mcp_crc32(0, out, MCS_SLOT_CRC_OFFSET));
}

int mcs_slot_valid(const uint8_t slot[MCS_SLOT_LEN], uint32_t *generation)
{
    uint32_t gen = mcp_get_u32le(slot);
    if (gen == MCS_GENERATION_ERASED) {
        return 0;
    }
    if (mcp_crc32(0, slot, MCS_SLOT_CRC_OFFSET) != mcp_get_u32le(&slot[MCS_SLOT_CRC_OFFSET])) {
        return 0;
    }
    if (mcp_crc32(0, &slot[4], MCR_CRC_OFFSET) != mcp_get_u32le(&slot[4 + MCR_CRC_OFFSET])) {
        return 0;
    }
    if (generation != NULL) {
        *generation = gen;
    }
    return 1;
}

static int geometry_ok(const mcs_flash *f)
{
    uint32_t lo, hi, span;
    if (f == NULL || f->read == NULL || f->write == NULL || f->write_size == 0 ||
        padded_slot_len(f->write_size) > MCS_MAX_WRITE_SPAN) {
        return 0;
    }
    span = (uint32_t)padded_slot_len(f->write_size);
    if (f->erase != NULL) {
        if (f->erase_size < span) {
            return 0;
        }
        span = f->erase_size;
    }
    lo = f->slot_addr[0] < f->slot_addr[1] ? f->slot_addr[0] : f->slot_addr[1];
    hi = f->slot_addr[0] < f->slot_addr[1] ? f->slot_addr[1] : f->slot_addr[0];
    return hi - lo >= span;
}

int mcs_newest_slot(const mcs_store *store)
{
    if (store->valid[0] && store->valid[1]) {
        return store->generation[1] > store->generation[0] ? 1 : 0;
    }
    if (store->valid[0]) return 0;
    if (store->valid[1]) return 1;
    return -1;
}

/* Reads both slots into the cache; copies the newest record into out when non-NULL. */
static mcs_status scan(mcs_store *store, uint8_t *out)
{
    uint8_t slot[MCS_SLOT_LEN];
    uint8_t newest[MCS_SLOT_LEN];
    int i;
    int best;

    store->valid[0] = store->valid[1] = 0;
    store->generation[0] = store->generation[1] = MCS_GENERATION_ERASED;
    best = -1;
    for (i = 0; i < 2; i++) {
        if (store->flash->read(store->flash->ctx, store->flash->slot_addr[i], slot,
                               MCS_SLOT_LEN) != 0) {
            return MCS_IO_ERROR;
        }
        if (!store->poisoned[i] && mcs_slot_valid(slot, &store->generation[i])) {
            store->valid[i] = 1;
            if (best < 0 || store->generation[i] > store->generation[best]) {
                best = i;
                copy_bytes(newest, slot, MCS_SLOT_LEN);
            }
        }
    }
    if (best < 0) {
        return MCS_EMPTY;
    }
    if (out != NULL) {
        copy_bytes(out, &newest[4], MCR_RECORD_LEN);
    }
    return MCS_OK;
}

static void identity_bytes(uint8_t out[MCR_RECORD_LEN])
{
    mcr_record id;
    mcr_identity(&id);
    mcr_pack(&id, out);
}

mcs_status mcs_load(mcs_store *store, uint8_t out[MCR_RECORD_LEN])
{
    mcs_status st;
    if (!geometry_ok(store->flash)) {
        store->valid[0] = store->valid[1] = 0;
        identity_bytes(out);
        return MCS_BAD_GEOMETRY;
    }
    st = scan(store, out);
    if (st != MCS_OK) {
        identity_bytes(out);
    }
    return st;
}

mcs_status mcs_boot(mcs_store *store, const mcs_flash *flash, uint8_t active[MCR_RECORD_LEN])
{
    store->flash = flash;
    store->poisoned[0] = store->poisoned[1] = 0;
    return mcs_load(store, active);
}

/* Clears a slot to 0xFF: erase() on flash. On an EEPROM (no erase()) every write costs a
 * write cycle (about 5 ms), so a commit overwrites only the first unit, the one holding the
 * generation (SPEC section 11 step 3); a factory reset fills the whole slot. */
static mcs_status erase_slot(const mcs_flash *f, uint32_t addr, int whole)
{
    uint8_t ff[MCS_MAX_WRITE_SPAN];
    size_t off, end;
    size_t i;

    if (f->erase != NULL) {
        return f->erase(f->ctx, addr, f->erase_size) == 0 ? MCS_OK : MCS_IO_ERROR;
    }
    for (i = 0; i < f->write_size; i++) {
        ff[i] = 0xFF;
    }
    end = whole ? padded_slot_len(f->write_size) : f->write_size;
    for (off = 0; off < end; off += f->write_size) {
        if (f->write(f->ctx, addr + (uint32_t)off, ff, f->write_size) != 0) {
            return MCS_IO_ERROR;
        }
    }
    return MCS_OK;
}

/* Every unit after the first, then the first (which holds the generation). */
static mcs_status write_image(const mcs_flash *f, uint32_t addr, const uint8_t *image, size_t span)
{
    size_t off;
    for (off = f->write_size; off < span; off += f->write_size) {
        if (f->write(f->ctx, addr + (uint32_t)off, &image[off], f->write_size) != 0) {
            return MCS_IO_ERROR;
        }
    }
    return f->write(f->ctx, addr, image, f->write_size) == 0 ? MCS_OK : MCS_IO_ERROR;
}

mcs_status mcs_commit(mcs_store *store, const uint8_t record[MCR_RECORD_LEN])
{
    const mcs_flash *f = store->flash;
    uint8_t image[MCS_MAX_WRITE_SPAN];
    uint8_t back[MCS_SLOT_LEN];
    uint32_t generation;
    size_t span, i;
    int newest, target;
    mcs_status st;

    if (!geometry_ok(f)) {
        return MCS_BAD_GEOMETRY;
    }
    if (mcr_unpack(record, MCR_RECORD_LEN, NULL) != MCR_OK) {
        return MCS_BAD_RECORD;
    }
    /* Re-read rather than trust the cache: the slots are the only truth. */
    st = scan(store, NULL);
    if (st != MCS_OK && st != MCS_EMPTY) {
        return st;
    }
    newest = mcs_newest_slot(store);
    if (!store->valid[0]) {
        target = 0;
    } else if (!store->valid[1]) {
        target = 1;
    } else {
        target = newest == 0 ? 1 : 0;
    }
    generation = newest < 0 ? 1u : store->generation[newest] + 1u;
    if (generation == MCS_GENERATION_ERASED) {
        return MCS_EXHAUSTED;
    }

    span = padded_slot_len(f->write_size);
    for (i = 0; i < span; i++) {
        image[i] = 0xFF;
    }
    mcs_pack_slot(generation, record, image);

    st = erase_slot(f, f->slot_addr[target], 0);
    if (st == MCS_OK) {
        st = write_image(f, f->slot_addr[target], image, span);
    }
    if (st == MCS_OK) {
        if (f->read(f->ctx, f->slot_addr[target], back, MCS_SLOT_LEN) != 0) {
            st = MCS_IO_ERROR;
        } else {
            for (i = 0; i < MCS_SLOT_LEN; i++) {
                if (back[i] != image[i]) {
                    st = MCS_VERIFY_FAILED;
                    break;
                }
            }
        }
    }
    if (st != MCS_OK) {
        /* The host is told the commit failed, so the slot must never win later (REVERT, GET_CAL 2,
         * boot) even if its bytes landed: erase it again. If even that fails, keep it out of every
         * scan until the next successful commit or factory reset. */
        store->valid[target] = 0;
        if (erase_slot(f, f->slot_addr[target], 0) != MCS_OK) {
            store->poisoned[target] = 1;
        }
        return st;
    }
    store->valid[target] = 1;
    store->generation[target] = generation;
    store->poisoned[target] = 0;
    return MCS_OK;
}

mcs_status mcs_factory_reset(mcs_store *store)
{
    const mcs_flash *f = store->flash;
    mcs_status st;
    int first;

    if (!geometry_ok(f)) {
        return MCS_BAD_GEOMETRY;
    }
    st = scan(store, NULL);
    if (st != MCS_OK && st != MCS_EMPTY) {
        return st;
    }
    first = mcs_newest_slot(store) == 0 ? 1 : 0; /* older (or invalid) slot first */
    st = erase_slot(f, f->slot_addr[first], 1);
    if (st == MCS_OK) {
        store->valid[first] = 0;
        st = erase_slot(f, f->slot_addr[1 - first], 1);
    }
    if (st == MCS_OK) {
        store->valid[1 - first] = 0;
        store->poisoned[0] = store->poisoned[1] = 0;
    }
    return st;
}
