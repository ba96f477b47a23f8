/* td_link_emu.c: td_link.c's decoder on an emulated Cortex-M4 (tests/test_link_c.py runs it in unicorn).

   Linked with td_link.c and the firmware's startup.c and link.ld (tinydrive/targets/c). The host stops the
   emulator at main, writes a byte stream into td_emu_input and its length into td_emu_length, runs on to
   td_exit, and reads back one verdict code per delimited frame (td_emu_verdicts: 0-14 accepted, its type's
   td_link_type_index; 15, TD_LINK_TYPE_COUNT, empty; 16 + reason refused, as tinydrive.link.native's codes),
   the CRC-32 of the frame td_link_encode makes again of each accepted message (td_emu_digests), and the
   decoder's statistics (td_emu_decoder.stats). With -DTD_EMU_DECODE_ONLY the digests are left out, so that the
   instructions executed in main are the decoder's own (benchmarks/link_decode.py --m4). */
#include "td_link.h"

#define TD_EMU_INPUT 65536u
#define TD_EMU_FRAMES 4096u

uint8_t td_emu_input[TD_EMU_INPUT];
uint32_t td_emu_length;
uint8_t td_emu_verdicts[TD_EMU_FRAMES];
uint32_t td_emu_digests[TD_EMU_FRAMES];
uint32_t td_emu_frames;
volatile int td_emu_status;
td_link_decoder td_emu_decoder;

void td_exit(int status)
{
    td_emu_status = status;
    for (;;) {
    }
}

int main(void)
{
    static td_link_message message;
#ifndef TD_EMU_DECODE_ONLY
    static uint8_t frame[TD_LINK_MAX_FRAME];
    uint32_t accepted = 0;
#endif
    uint32_t i;
    td_link_decoder_init(&td_emu_decoder);
    for (i = 0; i < td_emu_length && i < TD_EMU_INPUT && td_emu_frames < TD_EMU_FRAMES; i++) {
        int verdict = td_link_decoder_feed(&td_emu_decoder, td_emu_input[i], &message);
        if (verdict == TD_LINK_MORE) {
            continue;
        }
        if (verdict == TD_LINK_MESSAGE) {
#ifndef TD_EMU_DECODE_ONLY
            size_t n = td_link_encode(&message, message.seq, frame, sizeof frame);
            td_emu_digests[accepted++] = td_link_crc32(0u, frame, n);
#endif
            td_emu_verdicts[td_emu_frames] = (uint8_t)td_link_type_index(message.type);
        } else if (verdict == TD_LINK_IDLE) {
            td_emu_verdicts[td_emu_frames] = (uint8_t)TD_LINK_TYPE_COUNT;
        } else {
            td_emu_verdicts[td_emu_frames] = (uint8_t)(TD_LINK_TYPE_COUNT + 1u + td_emu_decoder.reason);
        }
        td_emu_frames++;
    }
    return 0;
}
