/* td_accelerator.c: the car's accelerator as Cortex-M4 firmware for QEMU's mps2-an386 board (the GAP8's job,
   on a second Cortex-M4): the model store and update code of the link (tinydrive/link/c/td_device.c) answering
   its UART. Every byte that arrives on UART0 goes to the device; the frames it answers (ACK, NACK, STATUS, a
   PREDICTION for each LINE, run by the active slot's model) go back on UART0. Built with -DTD_FLASH_BASE: the
   model flash, TD_FLASH_BYTES of QEMU's PSRAM, which starts zeroed (no valid slot) until an update arrives.

   Built with -DTD_CAR (the two-processor car, tinydrive/car/qemu.py), UART0 is its camera and UART1 the cable
   to the controller: the camera's LINEs arrive on UART0 and their PREDICTIONs leave on UART1; everything else
   (the updates the controller relays from the PC, GET_STATUS) arrives and is answered on UART1. */
#include <stdint.h>

#include "td_device.h"
#include "td_flash_m4.h"
#include "td_uart.h"

#define TD_LINK_UART TD_MPS2_UART0
#define TD_LINK_BAUD 115200u
/* received bytes waiting for the device: a power of two; a whole frame and more */
#define TD_RX_RING 1024u

void td_exit(int status);
void td_fault(void);

static td_device td_the_device;
static uint8_t td_tx[2u * TD_LINK_MAX_FRAME];
#ifdef TD_CAR
#define TD_RINGS 2
#define TD_CAMERA_UART TD_MPS2_UART0
#define TD_CONTROLLER_UART TD_MPS2_UART1
#else
#define TD_RINGS 1
#endif
static volatile uint8_t td_rx[TD_RINGS][TD_RX_RING];
static volatile uint32_t td_rx_head[TD_RINGS], td_rx_tail[TD_RINGS], td_rx_lost[TD_RINGS];

/* a receive interrupt: take every byte the UART holds into its ring (one, on this UART). The pending flag is
   cleared first: a byte that arrives after the drain below raises it again, so none waits unseen. */
static void td_uart_rx(int n, uint32_t base)
{
    TD_UART_REG(base, TD_UART_INTSTATUS) = TD_UART_RX_PENDING;
    while (TD_UART_REG(base, TD_UART_STATE) & TD_UART_RX_FULL) {
        const uint8_t byte = (uint8_t)TD_UART_REG(base, TD_UART_DATA);
        if (td_rx_head[n] - td_rx_tail[n] < TD_RX_RING) {
            td_rx[n][td_rx_head[n] % TD_RX_RING] = byte;
            ++td_rx_head[n];
        } else {
            ++td_rx_lost[n]; /* the decoder will refuse the frame it belonged to */
        }
    }
}
void td_uart0_rx(void) { td_uart_rx(0, TD_MPS2_UART0); }
#ifdef TD_CAR
void td_uart1_rx(void) { td_uart_rx(1, TD_MPS2_UART1); }
#endif

/* the external interrupts' vectors, right after startup.c's 16 (the linker keeps .vectors in command-line
   order, startup.c first): UART0 receive is interrupt 0, UART1 receive interrupt 2 (QEMU hw/arm/mps2.c,
   uartirq[]) */
__attribute__((section(".vectors"), used))
#ifdef TD_CAR
static const void *const td_irq_vectors[3] = {(const void *)td_uart0_rx, (const void *)td_fault,
                                              (const void *)td_uart1_rx};
#else
static const void *const td_irq_vectors[2] = {(const void *)td_uart0_rx, (const void *)td_fault};
#endif

/* the next received byte and its UART's ring; the core sleeps (WFI) until one arrives */
static uint8_t td_next_byte(int *ring)
{
    uint8_t byte;
    int n = 0;
    for (;;) {
        __asm__ volatile("cpsid i" ::: "memory");
        for (n = 0; n < TD_RINGS; ++n)
            if (td_rx_head[n] != td_rx_tail[n]) break;
        if (n < TD_RINGS) break;
        __asm__ volatile("wfi" ::: "memory"); /* wakes on the pending interrupt even while it is masked */
        __asm__ volatile("cpsie i" ::: "memory");
    }
    byte = td_rx[n][td_rx_tail[n] % TD_RX_RING];
    ++td_rx_tail[n];
    __asm__ volatile("cpsie i" ::: "memory");
    *ring = n;
    return byte;
}

#ifdef TD_ACCEL_DSP
/* the active slot's model on our DSP kernels (tinydrive/targets/dsp.py, export_dsp_runtime_c): td_accel_dsp.h,
   generated, names the network's two modules (pow2 and tflite schemes). Their tables are filled from the slot's
   image when the active slot's generation or image changes; an image the kernels cannot take (accumulators
   beyond their bound) runs on the reference kernels instead. */
#include "td_accel_dsp.h"
#include "td_device_model.h"

static uint32_t td_prepared_generation = 0xFFFFFFFFu, td_prepared_crc;
static int td_dsp_ready;

int td_accelerator_run(td_device *device, const uint8_t *image, const uint8_t *line, int8_t *logits)
{
    const td_slot_info *slot = &device->slots[device->active];
    const int tflite = image[TD_IMG_H_SCHEME] == TD_SCHEME_TFLITE;
    if (slot->generation != td_prepared_generation || slot->image_crc != td_prepared_crc) {
        td_dsp_ready = (tflite ? TD_DSP_TFLITE_PREPARE(image) : TD_DSP_POW2_PREPARE(image)) == 0;
        td_prepared_generation = slot->generation;
        td_prepared_crc = slot->image_crc;
    }
    if (!td_dsp_ready)
        return tflite ? td_interp_run_tflite(image, line, logits) : td_interp_run_pow2(image, line, logits);
    return tflite ? TD_DSP_TFLITE_RUN(line, logits) : TD_DSP_POW2_RUN(line, logits);
}
#endif

#ifdef TD_CAR
static td_link_encoder td_camera_encoder;

/* the accelerator's counters as a CONTROLLER_STATUS: lines and predictions of its device, the frames both its
   decoders (the camera's and the cable's) accepted and refused by reason, its uptime */
static size_t td_counters(const td_link_decoder *camera, uint8_t *out, size_t capacity)
{
    td_link_message m;
    int r;
    m.type = TD_LINK_CONTROLLER_STATUS;
    m.u.controller_status.lines = td_the_device.lines;
    m.u.controller_status.predictions = td_the_device.predictions;
    m.u.controller_status.frames_lost = 0;
    m.u.controller_status.predictions_late = 0;
    m.u.controller_status.samples = 0;
    m.u.controller_status.relayed = 0;
    m.u.controller_status.uptime_ms = td_the_device.uptime_ms;
    m.u.controller_status.frames_ok = camera->stats.accepted + td_the_device.decoder.stats.accepted;
    for (r = 0; r < TD_LINK_REASON_COUNT; ++r)
        m.u.controller_status.rejected[r] = camera->stats.rejected[r] + td_the_device.decoder.stats.rejected[r];
    return td_link_encoder_encode(&td_camera_encoder, &m, out, capacity);
}

int main(void)
{
    td_flash flash;
    td_link_decoder camera;
    td_link_message message;
    td_m4_flash(&flash);
    td_device_init(&td_the_device, &flash);
    td_link_decoder_init(&camera);
    td_link_encoder_init(&td_camera_encoder);
    td_uart_init(TD_CAMERA_UART, TD_LINK_BAUD);
    td_uart_init(TD_CONTROLLER_UART, TD_LINK_BAUD);
    TD_UART_REG(TD_CAMERA_UART, TD_UART_CTRL) |= TD_UART_RX_INTERRUPT;
    TD_UART_REG(TD_CONTROLLER_UART, TD_UART_CTRL) |= TD_UART_RX_INTERRUPT;
    TD_NVIC_ISER0 = (1u << TD_UART0_RX_IRQ) | (1u << 2);
    for (;;) {
        int ring;
        const uint8_t byte = td_next_byte(&ring);
        size_t n = 0, i;
        if (ring == 1) {
            n = td_device_feed(&td_the_device, byte, td_tx, sizeof td_tx);
        } else if (td_link_decoder_feed(&camera, byte, &message) == TD_LINK_MESSAGE) {
            if (message.type == TD_LINK_LINE) {
                n = td_device_handle(&td_the_device, &message, td_tx, sizeof td_tx);
            } else if (message.type == TD_LINK_GET_STATUS) {
                /* the world asks on the camera link for the accelerator's own counters: CONTROLLER_STATUS's
                   layout, its two decoders' refusals by reason (the controller-only fields 0) */
                const size_t m = td_counters(&camera, td_tx, sizeof td_tx);
                for (i = 0; i < m; ++i) td_uart_put(TD_CAMERA_UART, td_tx[i]);
            }
        }
        for (i = 0; i < n; ++i) td_uart_put(TD_CONTROLLER_UART, td_tx[i]);
    }
}
#else
int main(void)
{
    td_flash flash;
    td_m4_flash(&flash);
    td_device_init(&td_the_device, &flash);
    td_uart_init(TD_LINK_UART, TD_LINK_BAUD);
    TD_UART_REG(TD_LINK_UART, TD_UART_CTRL) |= TD_UART_RX_INTERRUPT;
    TD_NVIC_ISER0 = 1u << TD_UART0_RX_IRQ;
    for (;;) {
        int ring;
        const size_t n = td_device_feed(&td_the_device, td_next_byte(&ring), td_tx, sizeof td_tx);
        size_t i;
        for (i = 0; i < n; ++i) td_uart_put(TD_LINK_UART, td_tx[i]);
    }
}
#endif

#include "td_semihost_exit.h"
