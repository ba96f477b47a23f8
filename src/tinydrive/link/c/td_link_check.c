/* td_link_check.c: a host program that runs td_link.c's decoder over a byte stream and prints what it decided.

   Usage: td_link_check [FILE]   (the stream from FILE, else from stdin)

   The bytes are fed one at a time to td_link_decoder_feed. One line per delimited frame:
     seq=S NAME field=value ...   a frame accepted: its sequence number and every field, as
                                  Message.describe() prints it except that an f32 is "%.9g" (which gives
                                  the binary32 back exactly); bytes as lowercase hex, arrays (logits,
                                  rejected) comma-separated
     rejected REASON              a frame refused (tinydrive.link.codec.REASONS)
     empty                        two delimiters in a row
   then one line of statistics:
     stats accepted=N by_type=NAME:N,... rejected=REASON:N,... empty=N lost=N restarts=N bytes=N
   (by_type lists the types with a frame accepted, in type-code order; rejected every reason, in order).
   tinydrive.link.native.transcript() writes the same from the Python decoder; tests/test_link_c.py builds
   this program with -fsanitize=address,undefined and compares the two on fuzz corpora. */
#include <stdio.h>

#include "td_link.h"

static const char *const type_names[TD_LINK_TYPE_COUNT] = {
    "LINE", "PREDICTION", "COMMAND", "SAMPLE", "MODEL_BEGIN", "MODEL_CHUNK", "MODEL_END", "ROLLBACK",
    "GET_STATUS", "ACK", "NACK", "STATUS", "CONTROLLER_STATUS", "HEARTBEAT", "ERROR"};
static const char *const reason_names[TD_LINK_REASON_COUNT] = {
    "too_long", "cobs", "short", "crc", "version", "length", "type", "payload", "duplicate", "stale"};

static void hex(const char *name, const uint8_t *bytes, size_t count)
{
    size_t i;
    printf(" %s=", name);
    for (i = 0; i < count; i++) {
        printf("%02x", bytes[i]);
    }
}

static void f32(const char *name, float value) { printf(" %s=%.9g", name, (double)value); }

static void u32(const char *name, uint32_t value) { printf(" %s=%lu", name, (unsigned long)value); }

static void describe(const td_link_message *m)
{
    int i;
    printf("seq=%u %s", (unsigned)m->seq, type_names[td_link_type_index(m->type)]);
    switch (m->type) {
    case TD_LINK_LINE:
        u32("frame_id", m->u.line.frame_id);
        u32("camera", m->u.line.camera);
        f32("exposure_ms", m->u.line.exposure_ms);
        hex("pixels", m->u.line.pixels, TD_LINK_LINE_WIDTH);
        break;
    case TD_LINK_PREDICTION:
        u32("frame_id", m->u.prediction.frame_id);
        u32("model_version", m->u.prediction.model_version);
        u32("state", m->u.prediction.state);
        printf(" logits=");
        for (i = 0; i < (int)TD_LINK_NUM_STATES; i++) {
            printf(i ? ",%d" : "%d", m->u.prediction.logits[i]);
        }
        break;
    case TD_LINK_COMMAND:
        u32("frame_id", m->u.command.frame_id);
        f32("steering_deg", m->u.command.steering_deg);
        f32("speed_m_s", m->u.command.speed_m_s);
        f32("exposure_ms", m->u.command.exposure_ms);
        f32("aim_px", m->u.command.aim_px);
        u32("state", m->u.command.state);
        u32("aim_known", m->u.command.aim_known);
        break;
    case TD_LINK_SAMPLE:
        u32("frame_id", m->u.sample.frame_id);
        u32("car", m->u.sample.car);
        u32("expert_state", m->u.sample.expert_state);
        u32("student_state", m->u.sample.student_state);
        u32("truth", m->u.sample.truth);
        u32("driver", m->u.sample.driver);
        f32("exposure_ms", m->u.sample.exposure_ms);
        f32("expert_exposure_ms", m->u.sample.expert_exposure_ms);
        f32("light_dn_per_ms", m->u.sample.light_dn_per_ms);
        f32("confidence", m->u.sample.confidence);
        hex("pixels", m->u.sample.pixels, TD_LINK_LINE_WIDTH);
        break;
    case TD_LINK_MODEL_BEGIN:
        u32("version", m->u.model_begin.version);
        u32("size", m->u.model_begin.size);
        u32("image_crc", m->u.model_begin.image_crc);
        u32("chunk_bytes", m->u.model_begin.chunk_bytes);
        break;
    case TD_LINK_MODEL_CHUNK:
        u32("version", m->u.model_chunk.version);
        u32("offset", m->u.model_chunk.offset);
        u32("chunk_crc", m->u.model_chunk.chunk_crc);
        hex("data", m->u.model_chunk.data, m->u.model_chunk.length);
        break;
    case TD_LINK_MODEL_END:
        u32("version", m->u.model_end.version);
        u32("size", m->u.model_end.size);
        u32("image_crc", m->u.model_end.image_crc);
        break;
    case TD_LINK_ACK:
        u32("of_type", m->u.ack.of_type);
        u32("of_seq", m->u.ack.of_seq);
        u32("value", m->u.ack.value);
        break;
    case TD_LINK_NACK:
        u32("of_type", m->u.nack.of_type);
        u32("of_seq", m->u.nack.of_seq);
        u32("reason", m->u.nack.reason);
        u32("value", m->u.nack.value);
        break;
    case TD_LINK_STATUS:
        u32("active_slot", m->u.status.active_slot);
        u32("update_state", m->u.status.update_state);
        u32("active_version", m->u.status.active_version);
        u32("other_version", m->u.status.other_version);
        u32("lines", m->u.status.lines);
        u32("predictions", m->u.status.predictions);
        u32("frames_ok", m->u.status.frames_ok);
        u32("frames_rejected", m->u.status.frames_rejected);
        u32("updates", m->u.status.updates);
        u32("uptime_ms", m->u.status.uptime_ms);
        break;
    case TD_LINK_CONTROLLER_STATUS:
        u32("lines", m->u.controller_status.lines);
        u32("predictions", m->u.controller_status.predictions);
        u32("frames_lost", m->u.controller_status.frames_lost);
        u32("predictions_late", m->u.controller_status.predictions_late);
        u32("samples", m->u.controller_status.samples);
        u32("relayed", m->u.controller_status.relayed);
        u32("uptime_ms", m->u.controller_status.uptime_ms);
        u32("frames_ok", m->u.controller_status.frames_ok);
        printf(" rejected=");
        for (i = 0; i < (int)TD_LINK_REASON_COUNT; i++) {
            printf(i ? ",%lu" : "%lu", (unsigned long)m->u.controller_status.rejected[i]);
        }
        break;
    case TD_LINK_HEARTBEAT:
        u32("uptime_ms", m->u.heartbeat.uptime_ms);
        break;
    case TD_LINK_ERROR:
        u32("code", m->u.error.code);
        printf(" text=%.*s", (int)m->u.error.length, m->u.error.text);
        break;
    case TD_LINK_ROLLBACK:
        u32("version", m->u.rollback.version);
        break;
    default: /* GET_STATUS */
        break;
    }
    printf("\n");
}

static void stats(const td_link_stats *s)
{
    unsigned i;
    const char *sep = "";
    printf("stats accepted=%lu by_type=", (unsigned long)s->accepted);
    for (i = 0; i < TD_LINK_TYPE_COUNT; i++) {
        if (s->by_type[i]) {
            printf("%s%s:%lu", sep, type_names[i], (unsigned long)s->by_type[i]);
            sep = ",";
        }
    }
    printf(" rejected=");
    for (i = 0; i < TD_LINK_REASON_COUNT; i++) {
        printf(i ? ",%s:%lu" : "%s:%lu", reason_names[i], (unsigned long)s->rejected[i]);
    }
    printf(" empty=%lu lost=%lu restarts=%lu bytes=%lu\n", (unsigned long)s->empty, (unsigned long)s->lost,
           (unsigned long)s->restarts, (unsigned long)s->bytes);
}

int main(int argc, char **argv)
{
    static td_link_decoder decoder;
    td_link_message message;
    unsigned char chunk[4096];
    size_t n, i;
    FILE *in = stdin;
    if (argc > 2) {
        fprintf(stderr, "usage: %s [FILE]\n", argv[0]);
        return 2;
    }
    if (argc == 2 && (in = fopen(argv[1], "rb")) == NULL) {
        perror(argv[1]);
        return 2;
    }
    td_link_decoder_init(&decoder);
    while ((n = fread(chunk, 1, sizeof chunk, in)) > 0) {
        for (i = 0; i < n; i++) {
            switch (td_link_decoder_feed(&decoder, chunk[i], &message)) {
            case TD_LINK_MESSAGE: describe(&message); break;
            case TD_LINK_IDLE: printf("empty\n"); break;
            case TD_LINK_REJECTED: printf("rejected %s\n", reason_names[decoder.reason]); break;
            default: break;
            }
        }
    }
    if (ferror(in)) {
        perror(argc == 2 ? argv[1] : "stdin");
        return 2;
    }
    stats(&decoder.stats);
    return 0;
}
