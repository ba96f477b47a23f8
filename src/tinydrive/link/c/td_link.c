/* td_link.c: the tinydrive vehicle link in C99 (API and memory in td_link.h; specification: docs/link.md).

   The reference is the Python decoder (tinydrive/link/codec.py): on any byte stream this one gives the same
   verdict on every delimited frame, in the same check order, with the same sequence rules and statistics
   (tests/test_link_c.py, tests/test_link_properties.py, benchmarks/link_fuzz.py hold it to that).

   The decoder undoes COBS as the bytes arrive and runs the CRC over each decoded byte, so a delimiter costs
   only the header and field checks; the CRC check is the residue test (the register after the frame's own
   CRC bytes is 0xDEBB20E3 exactly when the CRC matches, since those 32 bits map one to one onto the
   register). No C library: byte loops instead of memcpy, no malloc, no recursion, no floating-point
   arithmetic (an f32 is checked and moved as its bits). */
#include "td_link.h"

#define TD_LINK_CRC_RESIDUE 0xDEBB20E3u /* the register after data + its CRC-32 (little-endian) */

/* CRC-32/ISO-HDLC, reflected polynomial 0xEDB88320, four bits at a time: 64 bytes of flash, no RAM */
static const uint32_t crc_nibble[16] = {
    0x00000000u, 0x1DB71064u, 0x3B6E20C8u, 0x26D930ACu, 0x76DC4190u, 0x6B6B51F4u, 0x4DB26158u, 0x5005713Cu,
    0xEDB88320u, 0xF00F9344u, 0xD6D6A3E8u, 0xCB61B38Cu, 0x9B64C2B0u, 0x86D3D2D4u, 0xA00AE278u, 0xBDBDF21Cu};

static uint32_t crc_byte(uint32_t reg, uint8_t byte)
{
    reg ^= byte;
    reg = (reg >> 4) ^ crc_nibble[reg & 15u];
    return (reg >> 4) ^ crc_nibble[reg & 15u];
}

uint32_t td_link_crc32(uint32_t crc, const uint8_t *data, size_t length)
{
    uint32_t reg = ~crc;
    size_t i;
    for (i = 0; i < length; i++) {
        reg = crc_byte(reg, data[i]);
    }
    return ~reg;
}

int td_link_type_index(uint8_t type)
{
    switch (type) {
    case TD_LINK_LINE: return 0;
    case TD_LINK_PREDICTION: return 1;
    case TD_LINK_COMMAND: return 2;
    case TD_LINK_SAMPLE: return 3;
    case TD_LINK_MODEL_BEGIN: return 4;
    case TD_LINK_MODEL_CHUNK: return 5;
    case TD_LINK_MODEL_END: return 6;
    case TD_LINK_ROLLBACK: return 7;
    case TD_LINK_GET_STATUS: return 8;
    case TD_LINK_ACK: return 9;
    case TD_LINK_NACK: return 10;
    case TD_LINK_STATUS: return 11;
    case TD_LINK_CONTROLLER_STATUS: return 12;
    case TD_LINK_HEARTBEAT: return 13;
    case TD_LINK_ERROR: return 14;
    default: return -1;
    }
}

/* ---- field ranges: one check for both directions (messages.py's check() methods) ---------------------------- */

typedef union { float value; uint32_t bits; } f32_bits;

static uint32_t float_bits(float value)
{
    f32_bits u;
    u.value = value;
    return u.bits;
}

static float bits_float(uint32_t bits)
{
    f32_bits u;
    u.bits = bits;
    return u.value;
}

/* finite: the exponent bits are not all ones (infinity and NaN are refused) */
static int finite(float value)
{
    return ((float_bits(value) >> 23) & 0xFFu) != 0xFFu;
}

static int state_ok(uint8_t state) { return state < TD_LINK_NUM_STATES; }

/* LINE.camera: the camera (0 or 1) in the low six bits; bits 6 and 7 are the flags, either or both allowed */
static int camera_ok(uint8_t camera) { return (camera & 0x3Fu) <= TD_LINK_CAMERA_STUDENT; }

/* 1 if every field of message (of a known type) is in its range, else 0 */
static int fields_ok(const td_link_message *m)
{
    uint8_t i;
    switch (m->type) {
    case TD_LINK_LINE:
        return finite(m->u.line.exposure_ms) && camera_ok(m->u.line.camera);
    case TD_LINK_PREDICTION:
        return state_ok(m->u.prediction.state);
    case TD_LINK_COMMAND:
        return finite(m->u.command.steering_deg) && finite(m->u.command.speed_m_s)
               && finite(m->u.command.exposure_ms) && finite(m->u.command.aim_px)
               && state_ok(m->u.command.state) && m->u.command.aim_known <= 1u;
    case TD_LINK_SAMPLE:
        return finite(m->u.sample.exposure_ms) && finite(m->u.sample.expert_exposure_ms)
               && finite(m->u.sample.light_dn_per_ms) && finite(m->u.sample.confidence)
               && state_ok(m->u.sample.expert_state) && state_ok(m->u.sample.student_state)
               && (state_ok(m->u.sample.truth) || m->u.sample.truth == TD_LINK_UNKNOWN_STATE)
               && m->u.sample.driver <= 1u;
    case TD_LINK_MODEL_BEGIN:
        return m->u.model_begin.version >= 1u && m->u.model_begin.chunk_bytes >= 1u
               && m->u.model_begin.chunk_bytes <= TD_LINK_MAX_CHUNK;
    case TD_LINK_MODEL_CHUNK:
        return m->u.model_chunk.length >= 1u && m->u.model_chunk.length <= TD_LINK_MAX_CHUNK;
    case TD_LINK_STATUS:
        return m->u.status.active_slot <= 1u || m->u.status.active_slot == TD_LINK_NO_SLOT;
    case TD_LINK_ERROR:
        if (m->u.error.length > TD_LINK_MAX_ERROR_TEXT) {
            return 0;
        }
        for (i = 0; i < m->u.error.length; i++) {
            if ((uint8_t)m->u.error.text[i] < 0x20u || (uint8_t)m->u.error.text[i] > 0x7Eu) {
                return 0;
            }
        }
        return 1;
    default: /* MODEL_END, ROLLBACK, GET_STATUS, ACK, NACK, CONTROLLER_STATUS, HEARTBEAT: every value is allowed */
        return td_link_type_index(m->type) >= 0;
    }
}

/* the payload bytes of a message of this type and (for MODEL_CHUNK and ERROR) tail length */
static uint16_t payload_bytes(const td_link_message *m)
{
    switch (m->type) {
    case TD_LINK_LINE: return 9u + TD_LINK_LINE_WIDTH;
    case TD_LINK_PREDICTION: return 16u;
    case TD_LINK_COMMAND: return 22u;
    case TD_LINK_SAMPLE: return 25u + TD_LINK_LINE_WIDTH;
    case TD_LINK_MODEL_BEGIN: return 14u;
    case TD_LINK_MODEL_CHUNK: return (uint16_t)(12u + m->u.model_chunk.length);
    case TD_LINK_MODEL_END: return 12u;
    case TD_LINK_ROLLBACK: return 4u;
    case TD_LINK_ACK: return 7u;
    case TD_LINK_NACK: return 8u;
    case TD_LINK_STATUS: return 34u;
    case TD_LINK_CONTROLLER_STATUS: return 32u + 4u * TD_LINK_REASON_COUNT;
    case TD_LINK_HEARTBEAT: return 4u;
    case TD_LINK_ERROR: return (uint16_t)(1u + m->u.error.length);
    default: return 0u; /* GET_STATUS */
    }
}

/* ---- the decoder ----------------------------------------------------------------------------------------------- */

static uint16_t rd16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void copy_bytes(uint8_t *to, const uint8_t *from, size_t count)
{
    size_t i;
    for (i = 0; i < count; i++) {
        to[i] = from[i];
    }
}

/* fill *m from the n payload bytes p of a known type; 0 if the size is not the type's (the ranges come after) */
static int parse(td_link_message *m, const uint8_t *p, uint16_t n)
{
    switch (m->type) {
    case TD_LINK_LINE:
        if (n != 9u + TD_LINK_LINE_WIDTH) return 0;
        m->u.line.frame_id = rd32(p);
        m->u.line.camera = p[4];
        m->u.line.exposure_ms = bits_float(rd32(p + 5));
        copy_bytes(m->u.line.pixels, p + 9, TD_LINK_LINE_WIDTH);
        return 1;
    case TD_LINK_PREDICTION: {
        uint8_t i;
        if (n != 16u) return 0;
        m->u.prediction.frame_id = rd32(p);
        m->u.prediction.model_version = rd32(p + 4);
        m->u.prediction.state = p[8];
        for (i = 0; i < TD_LINK_NUM_STATES; i++) {
            m->u.prediction.logits[i] = (int8_t)(p[9 + i] < 128u ? p[9 + i] : p[9 + i] - 256);
        }
        return 1;
    }
    case TD_LINK_COMMAND:
        if (n != 22u) return 0;
        m->u.command.frame_id = rd32(p);
        m->u.command.steering_deg = bits_float(rd32(p + 4));
        m->u.command.speed_m_s = bits_float(rd32(p + 8));
        m->u.command.exposure_ms = bits_float(rd32(p + 12));
        m->u.command.aim_px = bits_float(rd32(p + 16));
        m->u.command.state = p[20];
        m->u.command.aim_known = p[21];
        return 1;
    case TD_LINK_SAMPLE:
        if (n != 25u + TD_LINK_LINE_WIDTH) return 0;
        m->u.sample.frame_id = rd32(p);
        m->u.sample.car = p[4];
        m->u.sample.expert_state = p[5];
        m->u.sample.student_state = p[6];
        m->u.sample.truth = p[7];
        m->u.sample.driver = p[8];
        m->u.sample.exposure_ms = bits_float(rd32(p + 9));
        m->u.sample.expert_exposure_ms = bits_float(rd32(p + 13));
        m->u.sample.light_dn_per_ms = bits_float(rd32(p + 17));
        m->u.sample.confidence = bits_float(rd32(p + 21));
        copy_bytes(m->u.sample.pixels, p + 25, TD_LINK_LINE_WIDTH);
        return 1;
    case TD_LINK_MODEL_BEGIN:
        if (n != 14u) return 0;
        m->u.model_begin.version = rd32(p);
        m->u.model_begin.size = rd32(p + 4);
        m->u.model_begin.image_crc = rd32(p + 8);
        m->u.model_begin.chunk_bytes = rd16(p + 12);
        return 1;
    case TD_LINK_MODEL_CHUNK:
        if (n < 12u + 1u || n > 12u + TD_LINK_MAX_CHUNK) return 0;
        m->u.model_chunk.version = rd32(p);
        m->u.model_chunk.offset = rd32(p + 4);
        m->u.model_chunk.chunk_crc = rd32(p + 8);
        m->u.model_chunk.length = (uint16_t)(n - 12u);
        copy_bytes(m->u.model_chunk.data, p + 12, (size_t)(n - 12u));
        return 1;
    case TD_LINK_MODEL_END:
        if (n != 12u) return 0;
        m->u.model_end.version = rd32(p);
        m->u.model_end.size = rd32(p + 4);
        m->u.model_end.image_crc = rd32(p + 8);
        return 1;
    case TD_LINK_ROLLBACK:
        if (n != 4u) return 0;
        m->u.rollback.version = rd32(p);
        return 1;
    case TD_LINK_GET_STATUS:
        return n == 0u;
    case TD_LINK_ACK:
        if (n != 7u) return 0;
        m->u.ack.of_type = p[0];
        m->u.ack.of_seq = rd16(p + 1);
        m->u.ack.value = rd32(p + 3);
        return 1;
    case TD_LINK_NACK:
        if (n != 8u) return 0;
        m->u.nack.of_type = p[0];
        m->u.nack.of_seq = rd16(p + 1);
        m->u.nack.reason = p[3];
        m->u.nack.value = rd32(p + 4);
        return 1;
    case TD_LINK_STATUS:
        if (n != 34u) return 0;
        m->u.status.active_slot = p[0];
        m->u.status.update_state = p[1];
        m->u.status.active_version = rd32(p + 2);
        m->u.status.other_version = rd32(p + 6);
        m->u.status.lines = rd32(p + 10);
        m->u.status.predictions = rd32(p + 14);
        m->u.status.frames_ok = rd32(p + 18);
        m->u.status.frames_rejected = rd32(p + 22);
        m->u.status.updates = rd32(p + 26);
        m->u.status.uptime_ms = rd32(p + 30);
        return 1;
    case TD_LINK_CONTROLLER_STATUS: {
        uint8_t i;
        if (n != 32u + 4u * TD_LINK_REASON_COUNT) return 0;
        m->u.controller_status.lines = rd32(p);
        m->u.controller_status.predictions = rd32(p + 4);
        m->u.controller_status.frames_lost = rd32(p + 8);
        m->u.controller_status.predictions_late = rd32(p + 12);
        m->u.controller_status.samples = rd32(p + 16);
        m->u.controller_status.relayed = rd32(p + 20);
        m->u.controller_status.uptime_ms = rd32(p + 24);
        m->u.controller_status.frames_ok = rd32(p + 28);
        for (i = 0; i < TD_LINK_REASON_COUNT; i++) {
            m->u.controller_status.rejected[i] = rd32(p + 32 + 4 * i);
        }
        return 1;
    }
    case TD_LINK_HEARTBEAT:
        if (n != 4u) return 0;
        m->u.heartbeat.uptime_ms = rd32(p);
        return 1;
    case TD_LINK_ERROR: {
        uint8_t i;
        if (n < 1u || n > 1u + TD_LINK_MAX_ERROR_TEXT) return 0;
        m->u.error.code = p[0];
        m->u.error.length = (uint8_t)(n - 1u);
        for (i = 0; i < m->u.error.length; i++) {
            m->u.error.text[i] = (char)p[1 + i];
        }
        return 1;
    }
    default:
        return 0;
    }
}

void td_link_decoder_init(td_link_decoder *decoder)
{
    /* volatile: GCC would otherwise turn this loop into a call of memset, which a bare-metal build may lack */
    volatile uint8_t *bytes = (volatile uint8_t *)decoder;
    size_t i;
    for (i = 0; i < sizeof *decoder; i++) {
        bytes[i] = 0;
    }
    decoder->state = TD_LINK_AT_CODE;
    decoder->crc = 0xFFFFFFFFu;
}

/* the sequence rules of codec.py's Decoder._sequence: TD_LINK_REASON_COUNT when seq is accepted (last_seq then
   moves on), else TD_LINK_DUPLICATE or TD_LINK_STALE */
static uint8_t sequence(td_link_decoder *d, uint16_t seq)
{
    uint32_t step;
    if (seq == 0u || !d->have_last) {
        if (seq == 0u && d->have_last) {
            d->stats.restarts++;
        }
        d->last_seq = seq;
        d->have_last = 1;
        return TD_LINK_REASON_COUNT;
    }
    step = ((uint32_t)seq - d->last_seq) & 0xFFFFu;
    if (step != 0u && step < 0x8000u && seq < d->last_seq) {
        step--; /* the sender's numbers skipped 0 on the way round */
    }
    if (step == 0u) {
        return TD_LINK_DUPLICATE;
    }
    if (step >= 0x8000u) {
        return TD_LINK_STALE;
    }
    d->stats.lost += step - 1u;
    d->last_seq = seq;
    return TD_LINK_REASON_COUNT;
}

/* the verdict on the frame a delimiter ends, checked in the order of enum td_link_reason */
static uint8_t check_frame(td_link_decoder *d, td_link_message *m)
{
    const uint8_t *b = d->buffer;
    uint16_t n = d->length;
    if (d->state == TD_LINK_DISCARD) return TD_LINK_TOO_LONG;
    if (d->state == TD_LINK_IN_BLOCK) return TD_LINK_COBS; /* a block cut short by the delimiter */
    if (n < TD_LINK_HEADER_BYTES + TD_LINK_CRC_BYTES) return TD_LINK_SHORT;
    if (d->crc != TD_LINK_CRC_RESIDUE) return TD_LINK_CRC;
    if (b[0] != TD_LINK_PROTOCOL_VERSION) return TD_LINK_VERSION;
    if (rd16(b + 4) != n - TD_LINK_HEADER_BYTES - TD_LINK_CRC_BYTES) return TD_LINK_LENGTH;
    if (td_link_type_index(b[1]) < 0) return TD_LINK_TYPE;
    m->type = b[1];
    m->seq = rd16(b + 2);
    if (!parse(m, b + TD_LINK_HEADER_BYTES, (uint16_t)(n - TD_LINK_HEADER_BYTES - TD_LINK_CRC_BYTES))
        || !fields_ok(m)) {
        return TD_LINK_PAYLOAD;
    }
    return sequence(d, m->seq);
}

/* forget the frame so far (after a delimiter) */
static void restart_frame(td_link_decoder *d)
{
    d->length = 0;
    d->encoded = 0;
    d->state = TD_LINK_AT_CODE;
    d->block = 0;
    d->zero = 0;
    d->crc = 0xFFFFFFFFu;
}

static void put_decoded(td_link_decoder *d, uint8_t byte)
{
    d->buffer[d->length++] = byte; /* length < encoded <= TD_LINK_MAX_ENCODED */
    d->crc = crc_byte(d->crc, byte);
}

int td_link_decoder_feed(td_link_decoder *decoder, uint8_t byte, td_link_message *message)
{
    td_link_decoder *d = decoder;
    uint8_t reason;
    d->stats.bytes++;
    if (byte != 0u) {
        if (d->state == TD_LINK_DISCARD) {
            return TD_LINK_MORE;
        }
        if (d->encoded == TD_LINK_MAX_ENCODED) {
            d->state = TD_LINK_DISCARD; /* counted once, at the delimiter */
            return TD_LINK_MORE;
        }
        d->encoded++;
        if (d->state == TD_LINK_IN_BLOCK) {
            put_decoded(d, byte);
            if (--d->block == 0u) {
                d->state = TD_LINK_AT_CODE;
            }
        } else { /* a code byte: the previous block's 0x00 (if any), then byte - 1 data bytes */
            if (d->zero) {
                put_decoded(d, 0u);
            }
            d->zero = byte != 0xFFu;
            d->block = (uint8_t)(byte - 1u);
            d->state = d->block ? TD_LINK_IN_BLOCK : TD_LINK_AT_CODE;
        }
        return TD_LINK_MORE;
    }
    if (d->state != TD_LINK_DISCARD && d->encoded == 0u) {
        d->stats.empty++;
        return TD_LINK_IDLE;
    }
    reason = check_frame(d, message);
    restart_frame(d);
    if (reason < TD_LINK_REASON_COUNT) {
        d->stats.rejected[reason]++;
        d->reason = reason;
        return TD_LINK_REJECTED;
    }
    d->stats.accepted++;
    d->stats.by_type[td_link_type_index(message->type)]++;
    return TD_LINK_MESSAGE;
}

/* ---- the encoder ----------------------------------------------------------------------------------------------- */

/* COBS written straight into the output: each block's code byte is reserved, then filled when the block ends */
typedef struct {
    uint8_t *out;
    size_t capacity, n, code_at;
    uint8_t code; /* 1 + the data bytes of the open block */
    uint8_t full; /* the output ran out of room */
    uint32_t crc;
} cobs_writer;

static void reserve(cobs_writer *w)
{
    if (w->n >= w->capacity) {
        w->full = 1;
        return;
    }
    w->code_at = w->n++;
    w->code = 1;
}

static void close_block(cobs_writer *w)
{
    if (!w->full) {
        w->out[w->code_at] = w->code;
    }
}

static void put_raw(cobs_writer *w, uint8_t byte)
{
    if (w->full) {
        return;
    }
    if (byte == 0u) {
        close_block(w);
        reserve(w);
        return;
    }
    if (w->n >= w->capacity) {
        w->full = 1;
        return;
    }
    w->out[w->n++] = byte;
    if (++w->code == 0xFFu) { /* 254 data bytes: the block ends without a 0x00 */
        close_block(w);
        reserve(w);
    }
}

static void put(cobs_writer *w, uint8_t byte)
{
    w->crc = crc_byte(w->crc, byte);
    put_raw(w, byte);
}

static void put16(cobs_writer *w, uint16_t value)
{
    put(w, (uint8_t)value);
    put(w, (uint8_t)(value >> 8));
}

static void put32(cobs_writer *w, uint32_t value)
{
    put16(w, (uint16_t)value);
    put16(w, (uint16_t)(value >> 16));
}

static void put_bytes(cobs_writer *w, const uint8_t *p, size_t count)
{
    size_t i;
    for (i = 0; i < count; i++) {
        put(w, p[i]);
    }
}

static void put_payload(cobs_writer *w, const td_link_message *m)
{
    uint8_t i;
    switch (m->type) {
    case TD_LINK_LINE:
        put32(w, m->u.line.frame_id);
        put(w, m->u.line.camera);
        put32(w, float_bits(m->u.line.exposure_ms));
        put_bytes(w, m->u.line.pixels, TD_LINK_LINE_WIDTH);
        break;
    case TD_LINK_PREDICTION:
        put32(w, m->u.prediction.frame_id);
        put32(w, m->u.prediction.model_version);
        put(w, m->u.prediction.state);
        for (i = 0; i < TD_LINK_NUM_STATES; i++) {
            put(w, (uint8_t)m->u.prediction.logits[i]);
        }
        break;
    case TD_LINK_COMMAND:
        put32(w, m->u.command.frame_id);
        put32(w, float_bits(m->u.command.steering_deg));
        put32(w, float_bits(m->u.command.speed_m_s));
        put32(w, float_bits(m->u.command.exposure_ms));
        put32(w, float_bits(m->u.command.aim_px));
        put(w, m->u.command.state);
        put(w, m->u.command.aim_known);
        break;
    case TD_LINK_SAMPLE:
        put32(w, m->u.sample.frame_id);
        put(w, m->u.sample.car);
        put(w, m->u.sample.expert_state);
        put(w, m->u.sample.student_state);
        put(w, m->u.sample.truth);
        put(w, m->u.sample.driver);
        put32(w, float_bits(m->u.sample.exposure_ms));
        put32(w, float_bits(m->u.sample.expert_exposure_ms));
        put32(w, float_bits(m->u.sample.light_dn_per_ms));
        put32(w, float_bits(m->u.sample.confidence));
        put_bytes(w, m->u.sample.pixels, TD_LINK_LINE_WIDTH);
        break;
    case TD_LINK_MODEL_BEGIN:
        put32(w, m->u.model_begin.version);
        put32(w, m->u.model_begin.size);
        put32(w, m->u.model_begin.image_crc);
        put16(w, m->u.model_begin.chunk_bytes);
        break;
    case TD_LINK_MODEL_CHUNK:
        put32(w, m->u.model_chunk.version);
        put32(w, m->u.model_chunk.offset);
        put32(w, m->u.model_chunk.chunk_crc);
        put_bytes(w, m->u.model_chunk.data, m->u.model_chunk.length);
        break;
    case TD_LINK_MODEL_END:
        put32(w, m->u.model_end.version);
        put32(w, m->u.model_end.size);
        put32(w, m->u.model_end.image_crc);
        break;
    case TD_LINK_ACK:
        put(w, m->u.ack.of_type);
        put16(w, m->u.ack.of_seq);
        put32(w, m->u.ack.value);
        break;
    case TD_LINK_NACK:
        put(w, m->u.nack.of_type);
        put16(w, m->u.nack.of_seq);
        put(w, m->u.nack.reason);
        put32(w, m->u.nack.value);
        break;
    case TD_LINK_STATUS:
        put(w, m->u.status.active_slot);
        put(w, m->u.status.update_state);
        put32(w, m->u.status.active_version);
        put32(w, m->u.status.other_version);
        put32(w, m->u.status.lines);
        put32(w, m->u.status.predictions);
        put32(w, m->u.status.frames_ok);
        put32(w, m->u.status.frames_rejected);
        put32(w, m->u.status.updates);
        put32(w, m->u.status.uptime_ms);
        break;
    case TD_LINK_CONTROLLER_STATUS:
        put32(w, m->u.controller_status.lines);
        put32(w, m->u.controller_status.predictions);
        put32(w, m->u.controller_status.frames_lost);
        put32(w, m->u.controller_status.predictions_late);
        put32(w, m->u.controller_status.samples);
        put32(w, m->u.controller_status.relayed);
        put32(w, m->u.controller_status.uptime_ms);
        put32(w, m->u.controller_status.frames_ok);
        for (i = 0; i < TD_LINK_REASON_COUNT; i++) {
            put32(w, m->u.controller_status.rejected[i]);
        }
        break;
    case TD_LINK_HEARTBEAT:
        put32(w, m->u.heartbeat.uptime_ms);
        break;
    case TD_LINK_ERROR:
        put(w, m->u.error.code);
        for (i = 0; i < m->u.error.length; i++) {
            put(w, (uint8_t)m->u.error.text[i]);
        }
        break;
    case TD_LINK_ROLLBACK:
        put32(w, m->u.rollback.version);
        break;
    default: /* GET_STATUS: no payload */
        break;
    }
}

size_t td_link_encode(const td_link_message *message, uint16_t seq, uint8_t *out, size_t capacity)
{
    cobs_writer w;
    uint32_t crc;
    if (!fields_ok(message)) {
        return 0;
    }
    w.out = out;
    w.capacity = capacity;
    w.n = 0;
    w.code_at = 0;
    w.code = 1;
    w.full = 0;
    w.crc = 0xFFFFFFFFu;
    reserve(&w);
    put(&w, TD_LINK_PROTOCOL_VERSION);
    put(&w, message->type);
    put16(&w, seq);
    put16(&w, payload_bytes(message));
    put_payload(&w, message);
    crc = ~w.crc;
    put_raw(&w, (uint8_t)crc);
    put_raw(&w, (uint8_t)(crc >> 8));
    put_raw(&w, (uint8_t)(crc >> 16));
    put_raw(&w, (uint8_t)(crc >> 24));
    close_block(&w);
    if (w.full || w.n >= capacity) {
        return 0;
    }
    out[w.n++] = 0u;
    return w.n;
}

void td_link_encoder_init(td_link_encoder *encoder)
{
    encoder->seq = 0;
    encoder->started = 0;
}

size_t td_link_encoder_encode(td_link_encoder *encoder, const td_link_message *message, uint8_t *out,
                              size_t capacity)
{
    if (encoder->started) {
        encoder->seq = (uint16_t)(encoder->seq < 0xFFFFu ? encoder->seq + 1u : 1u);
    }
    encoder->started = 1;
    return td_link_encode(message, encoder->seq, out, capacity);
}
