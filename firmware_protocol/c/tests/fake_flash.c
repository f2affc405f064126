/* RAM flash with power cuts, NOR program semantics and alignment checking. */
#include "fake_flash.h"

#include <string.h>

#define SECTOR 256u

static uint8_t next_random(fake_flash *f)
{
    f->rng ^= f->rng << 13;
    f->rng ^= f->rng >> 17;
    f->rng ^= f->rng << 5;
    return (uint8_t)(f->rng >> 11);
}

/* Counts the step; returns 1 when this is the step during which power is lost. */
static int step_is_cut(fake_flash *f)
{
    f->steps++;
    if (f->cut_at != 0 && f->steps == f->cut_at) {
        f->powered = 0;
        return 1;
    }
    return 0;
}

static void program(fake_flash *f, uint32_t addr, uint8_t value)
{
    if ((int)addr == f->stuck_bit_addr) {
        value |= 0x01u;
    }
    f->mem[addr] = f->nor ? (uint8_t)(f->mem[addr] & value) : value;
}

static int fake_read(void *ctx, uint32_t addr, uint8_t *buf, size_t len)
{
    fake_flash *f = ctx;
    if (!f->powered || addr + len > FAKE_FLASH_SIZE) return -1;
    if (++f->reads == f->fail_read_at) return -1;
    memcpy(buf, &f->mem[addr], len);
    return 0;
}

static int fake_write(void *ctx, uint32_t addr, const uint8_t *buf, size_t len)
{
    fake_flash *f = ctx;
    size_t i;
    if (!f->powered || addr + len > FAKE_FLASH_SIZE) return -1;
    if (len != f->write_size || addr % f->write_size != 0) f->misaligned++;
    if (step_is_cut(f)) {
        for (i = 0; i < len; i++) {
            if (f->tear == TEAR_GARBAGE) {
                f->mem[addr + i] = next_random(f);
            } else if (i < len / 2) {
                program(f, (uint32_t)(addr + i), buf[i]);
            } else if (i == len / 2) {
                /* Half-programmed byte: some of the bits that should clear have not. */
                uint8_t want = f->nor ? (uint8_t)(f->mem[addr + i] & buf[i]) : buf[i];
                uint8_t partial = (uint8_t)(want | (next_random(f) & (uint8_t)~want));
                if (partial == want && want != f->mem[addr + i]) {
                    partial = (uint8_t)(want | (uint8_t)(f->mem[addr + i] & (uint8_t)~want));
                }
                f->mem[addr + i] = f->nor ? (uint8_t)(f->mem[addr + i] & partial) : partial;
            }
        }
        return -1;
    }
    if (f->fail_writes) return -1;
    for (i = 0; i < len; i++) {
        program(f, (uint32_t)(addr + i), buf[i]);
    }
    return 0;
}

static int fake_erase(void *ctx, uint32_t addr, uint32_t len)
{
    fake_flash *f = ctx;
    uint32_t i;
    if (!f->powered || addr % SECTOR != 0 || len != SECTOR || addr + len > FAKE_FLASH_SIZE)
        return -1;
    if (++f->erases >= f->fail_erase_from && f->fail_erase_from != 0) return -1;
    if (step_is_cut(f)) {
        for (i = 0; i < len; i++) {
            if (f->tear == TEAR_GARBAGE) f->mem[addr + i] = next_random(f);
            else if (i < len / 2) f->mem[addr + i] = 0xFF;
        }
        return -1;
    }
    memset(&f->mem[addr], 0xFF, len);
    return 0;
}

void fake_flash_init(fake_flash *f, int nor, uint16_t write_size)
{
    memset(f, 0, sizeof *f);
    memset(f->mem, 0xFF, sizeof f->mem);
    f->nor = nor;
    f->powered = 1;
    f->rng = 0x9E3779B9u;
    f->stuck_bit_addr = -1;
    f->write_size = write_size;
    f->iface.read = fake_read;
    f->iface.write = fake_write;
    f->iface.erase = nor ? fake_erase : NULL;
    f->iface.ctx = f;
    f->iface.slot_addr[0] = 0;
    f->iface.slot_addr[1] = nor ? SECTOR : 128u;
    f->iface.erase_size = nor ? SECTOR : 0;
    f->iface.write_size = write_size;
}

void fake_flash_reboot(fake_flash *f)
{
    f->powered = 1;
    f->cut_at = 0;
}
