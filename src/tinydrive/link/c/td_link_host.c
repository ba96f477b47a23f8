/* td_link_host.c: the host's batch entry points around td_link.c, for tinydrive/link/native.py (ctypes).

   Not for the MCU: it only loops td_link_decoder_feed over a buffer, so that Python pays one call per buffer
   instead of one per byte. The verdict codes are tinydrive.link.native's (passed in as -D flags):
     0-14                      a frame accepted, its type's td_link_type_index()
     TD_VERDICT_EMPTY          an empty frame (two delimiters in a row)
     TD_VERDICT_REJECTED + r   a frame refused for reason r (enum td_link_reason) */
#include "td_link.h"

#if !defined(TD_VERDICT_EMPTY) || !defined(TD_VERDICT_REJECTED)
#error "compile with -DTD_VERDICT_EMPTY=... -DTD_VERDICT_REJECTED=... (tinydrive/link/native.py)"
#endif

/* sizeof the API's structs, for the binding to check its mirror of them: 0 decoder, 1 message, 2 stats */
size_t td_link_host_sizeof(int which)
{
    switch (which) {
    case 0: return sizeof(td_link_decoder);
    case 1: return sizeof(td_link_message);
    case 2: return sizeof(td_link_stats);
    default: return 0;
    }
}

/* Feed data[0, length) byte by byte until it ends or a delimiter would end frame capacity + 1; returns the
   frames delimited (one verdict code each in verdicts) and sets *consumed to the bytes fed (all of them when
   capacity is at least the delimiters in data). For the k-th frame
   accepted: messages[k] (if not NULL) is its message, digests[k] (if not NULL) the CRC-32 of the frame
   td_link_encode gives for it again (so a caller can tell, without converting it, whether it is a frame that
   was sent). */
size_t td_link_host_feed(td_link_decoder *decoder, const uint8_t *data, size_t length, uint8_t *verdicts,
                         td_link_message *messages, uint32_t *digests, size_t capacity, size_t *consumed)
{
    td_link_message scratch;
    uint8_t frame[TD_LINK_MAX_FRAME];
    size_t i, frames = 0, accepted = 0;
    for (i = 0; i < length; i++) {
        td_link_message *message = messages ? &messages[accepted] : &scratch;
        int verdict;
        if (data[i] == 0u && frames == capacity) {
            break;
        }
        verdict = td_link_decoder_feed(decoder, data[i], message);
        if (verdict == TD_LINK_MORE) {
            continue;
        }
        if (verdict == TD_LINK_MESSAGE) {
            verdicts[frames] = (uint8_t)td_link_type_index(message->type);
            if (digests) {
                size_t n = td_link_encode(message, message->seq, frame, sizeof frame);
                digests[accepted] = td_link_crc32(0u, frame, n);
            }
            accepted++;
        } else if (verdict == TD_LINK_IDLE) {
            verdicts[frames] = TD_VERDICT_EMPTY;
        } else {
            verdicts[frames] = (uint8_t)(TD_VERDICT_REJECTED + decoder->reason);
        }
        frames++;
    }
    *consumed = i;
    return frames;
}
