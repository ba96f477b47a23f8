/* td_link_harness.c: the vehicle's model store (tinydrive/link/c/td_device.c) as Cortex-M4 firmware, for
   unicorn (tinydrive/targets/linkdevice.py). Built with -DTD_FLASH_BASE (where the model flash is mapped,
   TD_FLASH_BYTES of it) and -DTD_HARNESS_IO (the I/O block below, in RAM). The emulator writes the mode, the
   received byte stream and a line into the I/O block before reset; the harness boots the device (slot
   selection), feeds the stream byte by byte as a UART would deliver it, writes the device's replies to the
   transmit buffer, reports what it runs, and exits through semihosting. The flash is reached only through
   the two functions below: a sector erase (word by word, so that a cut leaves a sector part old, part
   erased) and a program of one word onto an erased word (NOR). */
#include <stdint.h>

#include "td_device.h"

#define TD_MODE_FEED 1u /* boot, feed rx, report */
#define TD_MODE_BOOT 2u /* boot, report */
#define TD_RX_OFFSET 0x1000u
#define TD_RX_BYTES 0x100000u
#define TD_TX_OFFSET (TD_RX_OFFSET + TD_RX_BYTES)
#define TD_TX_BYTES 0x40000u

typedef struct {
    uint32_t mode, rx_length, tx_length, run_line; /* in: mode, rx bytes, 1 to run the line; out: tx bytes */
    uint32_t slot, version, size, image_crc;       /* out: the active slot (255: none) and its image */
    int32_t state;                                 /* out: the line's state, -1 when not run */
    int8_t logits[8];                              /* out: its logits */
    uint8_t line[TD_LINK_LINE_WIDTH];              /* in */
} td_harness_io;

#define TD_IO ((volatile td_harness_io *)TD_HARNESS_IO)

void td_exit(int status);

#include "td_flash_m4.h"

static td_device td_the_device;

int main(void)
{
    td_device *device = &td_the_device;
    td_flash flash;
    uint32_t size, i, sent = 0;
    const uint8_t *image;
    td_m4_flash(&flash);
    td_device_init(device, &flash);
    if (TD_IO->mode == TD_MODE_FEED) {
        const uint8_t *rx = (const uint8_t *)(TD_HARNESS_IO + TD_RX_OFFSET);
        uint8_t *tx = (uint8_t *)(TD_HARNESS_IO + TD_TX_OFFSET);
        const uint32_t length = TD_IO->rx_length < TD_RX_BYTES ? TD_IO->rx_length : TD_RX_BYTES;
        for (i = 0; i < length && TD_TX_BYTES - sent >= 2u * TD_LINK_MAX_FRAME; ++i)
            sent += (uint32_t)td_device_feed(device, rx[i], tx + sent, TD_TX_BYTES - sent);
        TD_IO->tx_length = sent;
    } else if (TD_IO->mode != TD_MODE_BOOT) {
        return 2;
    }
    image = td_device_active_image(device, &size);
    TD_IO->slot = device->active;
    TD_IO->version = image ? device->slots[device->active].version : 0u;
    TD_IO->size = size;
    TD_IO->image_crc = image ? td_link_crc32(0, image, size) : 0u; /* what the flash holds now */
    TD_IO->state = -1;
    if (image && TD_IO->run_line) {
        uint8_t line[TD_LINK_LINE_WIDTH];
        int8_t logits[TD_LINK_NUM_STATES];
        for (i = 0; i < TD_LINK_LINE_WIDTH; ++i) line[i] = TD_IO->line[i];
        TD_IO->state = td_device_run(device, line, logits);
        for (i = 0; i < TD_LINK_NUM_STATES; ++i) TD_IO->logits[i] = logits[i];
    }
    return 0;
}

#include "td_semihost_exit.h"
