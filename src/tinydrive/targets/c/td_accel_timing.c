/* td_accel_timing.c: the accelerator's link work per line, for the cycle count of tinydrive/car/timing.py:
   a LINE decoded from its frame and the PREDICTION of it encoded (the network's own inference is counted
   apart, by the firmware of tinydrive.targets). The harness (tinydrive/targets/c/harness.c) calls
   td_accel_link_line once per line; the frame is made first, in a stage of its own ("in"). */
#include <stddef.h>
#include <stdint.h>

#include "td_link.h"

static td_link_decoder td_decoder;
static td_link_encoder td_encoder;

int td_accel_link_line(const uint8_t *line, int8_t *out)
{
    static uint32_t frame;
    static int started;
    static uint8_t wire[TD_LINK_MAX_FRAME], reply[TD_LINK_MAX_FRAME];
    td_link_message m;
    size_t n, i;
    int k, got = 0;
    TD_MARK("in"); /* the frame is made: not the accelerator's work */
    if (!started) {
        td_link_decoder_init(&td_decoder);
        td_link_encoder_init(&td_encoder);
        started = 1;
    }
    ++frame;
    m.type = TD_LINK_LINE;
    m.u.line.frame_id = frame;
    m.u.line.camera = TD_LINK_CAMERA_STUDENT;
    m.u.line.exposure_ms = 1.0f;
    for (i = 0; i < TD_LINK_LINE_WIDTH; ++i) m.u.line.pixels[i] = line[i];
    n = td_link_encode(&m, (uint16_t)frame, wire, sizeof wire);
    TD_MARK("link");
    for (i = 0; i < n; ++i)
        if (td_link_decoder_feed(&td_decoder, wire[i], &m) == TD_LINK_MESSAGE) got = 1;
    m.type = TD_LINK_PREDICTION;
    m.u.prediction.frame_id = frame;
    m.u.prediction.model_version = 1;
    m.u.prediction.state = 0;
    for (k = 0; k < (int)TD_LINK_NUM_STATES; ++k) m.u.prediction.logits[k] = (int8_t)line[k];
    n = td_link_encoder_encode(&td_encoder, &m, reply, sizeof reply);
    for (k = 0; k < (int)TD_LINK_NUM_STATES; ++k) out[k] = 0;
    out[0] = (int8_t)(got && n > 0);
    return out[0];
}
