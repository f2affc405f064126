/* A RAM flash/EEPROM for storage tests that can lose power at any chosen write or erase step. */
#ifndef MAGCAL_TEST_FAKE_FLASH_H
#define MAGCAL_TEST_FAKE_FLASH_H

#include <stdint.h>

#include "magcal_storage.h"

#define FAKE_FLASH_SIZE 1024u

typedef enum {
    TEAR_HALF,    /* a torn operation completes its first half, one byte in between is garbage */
    TEAR_GARBAGE  /* a torn operation leaves pseudo-random garbage over its whole range */
} tear_mode;

typedef struct {
    uint8_t mem[FAKE_FLASH_SIZE];
    int nor;              /* 1: program only clears bits (needs erase); 0: EEPROM, bytes replaced */
    unsigned long steps;  /* write/erase calls so far (each one is a "step") */
    unsigned long cut_at; /* the step during which power fails (1-based); 0 = never */
    int powered;          /* 0 after the cut: every call fails until fake_flash_reboot() */
    tear_mode tear;
    uint32_t rng;
    int fail_writes;      /* every write returns an error (a dead chip) */
    unsigned long erases; /* erase calls so far */
    unsigned long fail_erase_from; /* this erase (1-based) and every later one fail; 0 = never */
    unsigned long reads;  /* read calls so far */
    unsigned long fail_read_at; /* this read (1-based) fails although the memory is fine; 0 = never */
    int stuck_bit_addr;   /* >= 0: bit 0 of this byte never programs (verify must catch it) */
    uint16_t write_size;
    unsigned long misaligned; /* writes not of write_size / not aligned: must stay 0 */
    mcs_flash iface;
} fake_flash;

/* nor = 1: two 256-byte sectors at 0 and 256, erase(); nor = 0: 24C02-like, slots at 0 and
 * 128, no erase(). Memory starts erased (0xFF). */
void fake_flash_init(fake_flash *f, int nor, uint16_t write_size);
void fake_flash_reboot(fake_flash *f);

#endif
