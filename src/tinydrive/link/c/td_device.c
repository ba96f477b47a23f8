/* td_device.c: the model store and the update protocol of td_device.h (specification: docs/link.md ("Model updates")).

   The one rule that makes a power cut harmless: a slot's header is erased before anything of its image is,
   and is written after all of its image is written and verified, its magic word last. A header that
   verifies (magic and header CRC) therefore always describes a complete image, and boot takes the newest
   slot whose header and image both verify. The active slot is never erased or written by an update; the
   update writes the other one. C99, no malloc, no recursion. */
#include "td_device.h"
#include "td_device_model.h"

static const uint16_t td_layer_table[TD_MODEL_LAYER_COUNT][10] = TD_MODEL_LAYER_TABLE;

/* ---- little-endian fields ------------------------------------------------------------------------------- */

static uint32_t td_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint16_t td_u16(const uint8_t *p) { return (uint16_t)(p[0] | p[1] << 8); }

static int32_t td_i32(const uint8_t *p)
{
    const uint32_t u = td_u32(p);
    return u <= 0x7FFFFFFFu ? (int32_t)u : -(int32_t)(~u) - 1; /* without implementation-defined conversion */
}

static void td_put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

/* ---- the image check: the firmware's layer table, array spans, requantization ranges -------------------- */

/* an array of exactly want bytes inside the image, 4-aligned, after the header; (0, 0) when want is 0 */
static int td_span(const uint8_t *entry, unsigned field, uint32_t want, uint32_t size)
{
    const uint32_t offset = td_u32(entry + field), length = td_u32(entry + field + 4);
    if (length != want) return 0;
    if (length == 0) return offset == 0;
    return offset % TD_IMG_ALIGN == 0 && offset >= TD_IMG_HEADER_BYTES && offset <= size && length <= size - offset;
}

static uint32_t td_check_tensors(const uint8_t *image, uint32_t size, const uint8_t *e, const uint16_t *t,
                                 int tflite, int32_t in_zero, uint32_t fail)
{
    const uint32_t out_ch = t[8], in_size = (uint32_t)t[5] * t[6];
    const uint32_t per_out = t[0] == 0 ? (uint32_t)t[5] * t[2] : in_size; /* conv: in_ch x kernel */
    const uint32_t mult_length = td_u32(e + TD_IMG_L_MULTIPLIER_LENGTH);
    const uint32_t scale_length = td_u32(e + TD_IMG_L_WEIGHT_SCALE_LENGTH);
    const int32_t spread = in_zero > -1 ? 128 + in_zero : 127 - in_zero; /* max |q - Z_in| for int8 q */
    const int32_t low = tflite ? TD_SHIFT_MIN_TFLITE : TD_SHIFT_MIN_POW2;
    const int32_t high = tflite ? TD_SHIFT_MAX_TFLITE : TD_SHIFT_MAX_POW2;
    const uint8_t *w, *b, *m, *s;
    uint32_t o, i;
    if (!td_span(e, TD_IMG_L_WEIGHT_OFFSET, out_ch * per_out, size) ||
        !td_span(e, TD_IMG_L_BIAS_OFFSET, 4u * out_ch, size) || !td_span(e, TD_IMG_L_SHIFT_OFFSET, 4u * out_ch, size) ||
        !td_span(e, TD_IMG_L_MULTIPLIER_OFFSET, tflite || mult_length ? 4u * out_ch : 0u, size) ||
        !td_span(e, TD_IMG_L_WEIGHT_SCALE_OFFSET, scale_length - scale_length % 8u, size))
        return fail | TD_IMAGE_ARRAY;
    w = image + td_u32(e + TD_IMG_L_WEIGHT_OFFSET);
    b = image + td_u32(e + TD_IMG_L_BIAS_OFFSET);
    m = image + td_u32(e + TD_IMG_L_MULTIPLIER_OFFSET);
    s = image + td_u32(e + TD_IMG_L_SHIFT_OFFSET);
    for (o = 0; o < out_ch; ++o) {
        const int32_t shift = td_i32(s + 4 * o), bias = td_i32(b + 4 * o);
        int64_t bound = bias < 0 ? -(int64_t)bias : (int64_t)bias, weights = 0;
        if (shift < low || shift > high) return fail | TD_IMAGE_SHIFT;
        if (tflite) {
            const int32_t multiplier = td_i32(m + 4 * o);
            if (multiplier != 0 && multiplier < TD_Q31_MIN) return fail | TD_IMAGE_MULTIPLIER;
        }
        for (i = 0; i < per_out; ++i) {
            const int32_t v = (int32_t)(int8_t)w[o * per_out + i];
            weights += v < 0 ? -v : v;
        }
        bound += (int64_t)spread * weights;
        if (tflite && shift > 0) bound *= (int64_t)1 << shift; /* the accumulator is shifted left first */
        if (bound > INT32_MAX) return fail | TD_IMAGE_ACCUMULATOR;
    }
    return TD_IMAGE_OK;
}

uint32_t td_image_check(const uint8_t *image, uint32_t size)
{
    const uint32_t header = 0xFF00u;
    uint32_t count, table_end, i;
    int tflite;
    int32_t zero;
    if (size < TD_IMG_HEADER_BYTES) return header | TD_IMAGE_SIZE;
    if (td_u32(image + TD_IMG_H_MAGIC) != TD_IMG_MAGIC) return header | TD_IMAGE_MAGIC;
    if (td_u16(image + TD_IMG_H_FORMAT) != TD_IMG_FORMAT || td_u16(image + TD_IMG_H_LAYER_BYTES) != TD_IMG_LAYER_BYTES)
        return header | TD_IMAGE_FORMAT;
    if (td_u32(image + TD_IMG_H_SIZE) != size || size % TD_IMG_ALIGN) return header | TD_IMAGE_SIZE;
    if (image[TD_IMG_H_NETWORK] != TD_MODEL_NETWORK) return header | TD_IMAGE_NETWORK;
    if (image[TD_IMG_H_SCHEME] != TD_SCHEME_POW2 && image[TD_IMG_H_SCHEME] != TD_SCHEME_TFLITE)
        return header | TD_IMAGE_SCHEME;
    tflite = image[TD_IMG_H_SCHEME] == TD_SCHEME_TFLITE;
    count = image[TD_IMG_H_LAYER_COUNT];
    if (count != TD_MODEL_LAYER_COUNT) return header | TD_IMAGE_LAYER_COUNT;
    table_end = TD_IMG_HEADER_BYTES + count * TD_IMG_LAYER_BYTES;
    if (table_end > size) return header | TD_IMAGE_SIZE;
    if (td_u32(image + TD_IMG_H_ARRAYS_OFFSET) != table_end) return header | TD_IMAGE_FORMAT;
    zero = (int8_t)image[TD_IMG_H_INPUT_ZERO];
    for (i = 0; i < count; ++i) {
        const uint8_t *e = image + TD_IMG_HEADER_BYTES + i * TD_IMG_LAYER_BYTES;
        const uint16_t *t = td_layer_table[i];
        const uint32_t fail = i << 8;
        const int32_t in_zero = (int8_t)e[TD_IMG_L_IN_ZERO], out_zero = (int8_t)e[TD_IMG_L_OUT_ZERO];
        if (e[TD_IMG_L_KIND] != t[0] || e[TD_IMG_L_RELU] != t[1] || e[TD_IMG_L_KERNEL] != t[2] ||
            e[TD_IMG_L_STRIDE] != t[3] || e[TD_IMG_L_IN_RANK] != t[4] || td_u16(e + TD_IMG_L_IN0) != t[5] ||
            td_u16(e + TD_IMG_L_IN1) != t[6] || e[TD_IMG_L_OUT_RANK] != t[7] || td_u16(e + TD_IMG_L_OUT0) != t[8] ||
            td_u16(e + TD_IMG_L_OUT1) != t[9])
            return fail | TD_IMAGE_LAYER;
        if (in_zero != zero || (int8_t)e[TD_IMG_L_ACT_MIN] > (int8_t)e[TD_IMG_L_ACT_MAX]) return fail | TD_IMAGE_ZERO;
        if (t[0] == 1) { /* a pool keeps its zero point and has no arrays */
            if (out_zero != in_zero) return fail | TD_IMAGE_ZERO;
            if (!td_span(e, TD_IMG_L_WEIGHT_OFFSET, 0, size) || !td_span(e, TD_IMG_L_BIAS_OFFSET, 0, size) ||
                !td_span(e, TD_IMG_L_MULTIPLIER_OFFSET, 0, size) || !td_span(e, TD_IMG_L_SHIFT_OFFSET, 0, size))
                return fail | TD_IMAGE_ARRAY;
        } else {
            const uint32_t bad = td_check_tensors(image, size, e, t, tflite, in_zero, fail);
            if (bad != TD_IMAGE_OK) return bad;
        }
        zero = out_zero;
    }
    return TD_IMAGE_OK;
}

/* ---- slots ---------------------------------------------------------------------------------------------- */

static const uint8_t *td_slot_image(const td_device *device, uint8_t slot)
{
    return device->flash.memory + TD_SLOT_IMAGE_OFFSET(slot);
}

/* read and verify slot's header and image from the flash */
static void td_slot_read(td_device *device, uint8_t slot)
{
    const uint8_t *h = device->flash.memory + TD_SLOT_HEADER_OFFSET(slot);
    td_slot_info *info = &device->slots[slot];
    info->valid = 0;
    info->version = info->size = info->image_crc = info->generation = 0;
    if (td_u32(h + TD_SLOT_MAGIC_WORD) != TD_SLOT_MAGIC) return;
    if (td_link_crc32(0, h, TD_SLOT_CRC_BYTES) != td_u32(h + TD_SLOT_HEADER_CRC)) return;
    info->version = td_u32(h + TD_SLOT_VERSION);
    info->size = td_u32(h + TD_SLOT_SIZE);
    info->image_crc = td_u32(h + TD_SLOT_IMAGE_CRC);
    info->generation = td_u32(h + TD_SLOT_GENERATION);
    if (info->version == 0 || info->size < TD_IMG_HEADER_BYTES || info->size > TD_SLOT_BYTES ||
        info->size % TD_FLASH_WORD_BYTES)
        return;
    if (td_link_crc32(0, td_slot_image(device, slot), info->size) != info->image_crc) return;
    if (td_image_check(td_slot_image(device, slot), info->size) != TD_IMAGE_OK) return;
    info->valid = 1;
}

/* boot selection: the newest generation among the slots that verify */
static void td_select(td_device *device)
{
    td_slot_read(device, 0);
    td_slot_read(device, 1);
    if (device->slots[0].valid && (!device->slots[1].valid || device->slots[0].generation >= device->slots[1].generation))
        device->active = 0;
    else if (device->slots[1].valid)
        device->active = 1;
    else
        device->active = TD_NO_SLOT;
}

static uint32_t td_next_generation(const td_device *device)
{
    uint32_t g = 0;
    if (device->slots[0].valid && device->slots[0].generation > g) g = device->slots[0].generation;
    if (device->slots[1].valid && device->slots[1].generation > g) g = device->slots[1].generation;
    return g + 1u;
}

/* program one word; an erased value needs no program (the word already reads so) */
static int td_program(td_device *device, uint32_t offset, uint32_t word)
{
    if (word == TD_FLASH_ERASED) return 0;
    if (device->flash.program_word(device->flash.context, offset, word) != 0) {
        ++device->flash_errors;
        return -1;
    }
    return 0;
}

static int td_erase(td_device *device, uint32_t offset, uint32_t bytes)
{
    uint32_t at;
    for (at = 0; at < bytes; at += TD_FLASH_SECTOR_BYTES) {
        if (device->flash.erase_sector(device->flash.context, offset + at) != 0) {
            ++device->flash_errors;
            return -1;
        }
    }
    return 0;
}

/* the commit: every field of slot's header, then its magic (the header sector must be erased) */
static int td_write_header(td_device *device, uint8_t slot, uint32_t version, uint32_t size, uint32_t image_crc,
                           uint32_t generation)
{
    const uint32_t h = TD_SLOT_HEADER_OFFSET(slot);
    uint8_t fields[TD_SLOT_CRC_BYTES];
    td_put32(fields + TD_SLOT_VERSION, version);
    td_put32(fields + TD_SLOT_SIZE, size);
    td_put32(fields + TD_SLOT_IMAGE_CRC, image_crc);
    td_put32(fields + TD_SLOT_GENERATION, generation);
    if (td_program(device, h + TD_SLOT_VERSION, version) || td_program(device, h + TD_SLOT_SIZE, size) ||
        td_program(device, h + TD_SLOT_IMAGE_CRC, image_crc) || td_program(device, h + TD_SLOT_GENERATION, generation) ||
        td_program(device, h + TD_SLOT_HEADER_CRC, td_link_crc32(0, fields, TD_SLOT_CRC_BYTES)))
        return -1;
    return td_program(device, h + TD_SLOT_MAGIC_WORD, TD_SLOT_MAGIC);
}

void td_device_init(td_device *device, const td_flash *flash)
{
    uint8_t *p = (uint8_t *)device;
    size_t i;
    for (i = 0; i < sizeof *device; ++i) p[i] = 0;
    device->flash = *flash;
    td_link_decoder_init(&device->decoder);
    td_link_encoder_init(&device->encoder);
    device->update_state = TD_UPDATE_IDLE;
    td_select(device);
}

const uint8_t *td_device_active_image(const td_device *device, uint32_t *size)
{
    if (device->active == TD_NO_SLOT) {
        *size = 0;
        return NULL;
    }
    *size = device->slots[device->active].size;
    return td_slot_image(device, device->active);
}

void td_device_status(const td_device *device, td_link_status *status)
{
    const uint8_t a = device->active;
    uint32_t r, rejected = 0;
    for (r = 0; r < TD_LINK_REASON_COUNT; ++r) rejected += device->decoder.stats.rejected[r];
    status->active_slot = a;
    status->update_state = device->update_state;
    status->active_version = a == TD_NO_SLOT ? 0u : device->slots[a].version;
    status->other_version = a == TD_NO_SLOT || !device->slots[1 - a].valid ? 0u : device->slots[1 - a].version;
    status->lines = device->lines;
    status->predictions = device->predictions;
    status->frames_ok = device->decoder.stats.accepted;
    status->frames_rejected = rejected;
    status->updates = device->updates;
    status->uptime_ms = device->uptime_ms;
}

int td_device_run(td_device *device, const uint8_t line[TD_LINK_LINE_WIDTH], int8_t logits[TD_LINK_NUM_STATES])
{
    uint32_t size;
    const uint8_t *image = td_device_active_image(device, &size);
    if (image == NULL) return -1;
    ++device->predictions;
#ifdef TD_DEVICE_RUN
    /* a firmware with its own kernels for the active slot's model (the car's accelerator: our DSP kernels) */
    return TD_DEVICE_RUN(device, image, line, logits);
#else
    return image[TD_IMG_H_SCHEME] == TD_SCHEME_TFLITE ? td_interp_run_tflite(image, line, logits)
                                                      : td_interp_run_pow2(image, line, logits);
#endif
}

int td_device_program(td_device *device, uint8_t slot, const uint8_t *image, uint32_t size, uint32_t version)
{
    const uint32_t base = TD_SLOT_IMAGE_OFFSET(slot);
    uint32_t at, generation;
    if (slot > 1) return TD_NACK_UNKNOWN;
    if (version == 0) return TD_NACK_OLD_VERSION;
    if (size > TD_SLOT_BYTES) return TD_NACK_TOO_LARGE;
    if (size < TD_IMG_HEADER_BYTES || size % TD_FLASH_WORD_BYTES) return TD_NACK_BAD_SIZE;
    if (td_image_check(image, size) != TD_IMAGE_OK) return TD_NACK_LAYERS;
    device->update_state = TD_UPDATE_IDLE; /* a transfer under way is abandoned */
    generation = td_next_generation(device);
    if (td_erase(device, TD_SLOT_HEADER_OFFSET(slot), TD_FLASH_SECTOR_BYTES) ||
        td_erase(device, base, size))
        return TD_NACK_FLASH;
    for (at = 0; at < size; at += TD_FLASH_WORD_BYTES)
        if (td_program(device, base + at, td_u32(image + at))) return TD_NACK_FLASH;
    if (td_write_header(device, slot, version, size, td_link_crc32(0, td_slot_image(device, slot), size), generation))
        return TD_NACK_FLASH;
    td_select(device);
    return device->slots[slot].valid ? 0 : TD_NACK_IMAGE_CRC;
}

/* ---- requests and replies ------------------------------------------------------------------------------- */

static size_t td_reply(td_device *device, td_link_message *reply, uint8_t *out, size_t capacity)
{
    return td_link_encoder_encode(&device->encoder, reply, out, capacity);
}

static size_t td_ack(td_device *device, const td_link_message *request, uint32_t value, uint8_t *out, size_t capacity)
{
    td_link_message reply;
    reply.type = TD_LINK_ACK;
    reply.seq = 0;
    reply.u.ack.of_type = request->type;
    reply.u.ack.of_seq = request->seq;
    reply.u.ack.value = value;
    return td_reply(device, &reply, out, capacity);
}

static size_t td_nack(td_device *device, const td_link_message *request, uint8_t reason, uint32_t value, uint8_t *out,
                      size_t capacity)
{
    td_link_message reply;
    reply.type = TD_LINK_NACK;
    reply.seq = 0;
    reply.u.nack.of_type = request->type;
    reply.u.nack.of_seq = request->seq;
    reply.u.nack.reason = reason;
    reply.u.nack.value = value;
    return td_reply(device, &reply, out, capacity);
}

static uint32_t td_active_version(const td_device *device)
{
    return device->active == TD_NO_SLOT ? 0u : device->slots[device->active].version;
}

static size_t td_begin(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    const td_link_model_begin *b = &request->u.model_begin;
    const uint8_t target = device->active == TD_NO_SLOT ? (uint8_t)(device->slots[0].valid ? 1 : 0)
                                                        : (uint8_t)(1 - device->active);
    if (device->update_state == TD_UPDATE_RECEIVING && device->t_next == 0 && b->version == device->t_version &&
        b->size == device->t_size && b->image_crc == device->t_crc)
        return td_ack(device, request, 0, out, capacity); /* the same BEGIN again (its ACK was lost): nothing to do */
    device->update_state = TD_UPDATE_IDLE;                /* any transfer under way is abandoned */
    if (b->version <= td_active_version(device))
        return td_nack(device, request, TD_NACK_OLD_VERSION, td_active_version(device), out, capacity);
    if (b->size > TD_SLOT_BYTES) return td_nack(device, request, TD_NACK_TOO_LARGE, TD_SLOT_BYTES, out, capacity);
    if (b->size < TD_IMG_HEADER_BYTES || b->size % TD_FLASH_WORD_BYTES)
        return td_nack(device, request, TD_NACK_BAD_SIZE, b->size, out, capacity);
    /* the header first: from here on the slot is invalid whatever is cut, until its header is written again */
    device->slots[target].valid = 0;
    if (td_erase(device, TD_SLOT_HEADER_OFFSET(target), TD_FLASH_SECTOR_BYTES) ||
        td_erase(device, TD_SLOT_IMAGE_OFFSET(target), b->size)) {
        td_select(device);
        return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
    }
    td_select(device);
    device->update_state = TD_UPDATE_RECEIVING;
    device->t_slot = target;
    device->t_version = b->version;
    device->t_size = b->size;
    device->t_crc = b->image_crc;
    device->t_next = 0;
    return td_ack(device, request, 0, out, capacity);
}

static size_t td_chunk(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    const td_link_model_chunk *c = &request->u.model_chunk;
    const uint32_t base = TD_SLOT_IMAGE_OFFSET(device->t_slot);
    uint32_t i;
    if (device->update_state != TD_UPDATE_RECEIVING)
        return td_nack(device, request, TD_NACK_NO_TRANSFER, td_active_version(device), out, capacity);
    if (c->version != device->t_version)
        return td_nack(device, request, TD_NACK_WRONG_VERSION, device->t_version, out, capacity);
    if (td_link_crc32(0, c->data, c->length) != c->chunk_crc)
        return td_nack(device, request, TD_NACK_CHUNK_CRC, device->t_next, out, capacity);
    if (c->offset > device->t_next) return td_nack(device, request, TD_NACK_OFFSET, device->t_next, out, capacity);
    if (c->length > device->t_size || c->offset > device->t_size - c->length)
        return td_nack(device, request, TD_NACK_BAD_SIZE, device->t_size, out, capacity);
    /* bytes before t_next were received already (a chunk sent again because its ACK was lost): skipped */
    for (i = device->t_next - c->offset; i < c->length; ++i) {
        device->t_word[device->t_next % TD_FLASH_WORD_BYTES] = c->data[i];
        ++device->t_next;
        if (device->t_next % TD_FLASH_WORD_BYTES == 0 &&
            td_program(device, base + device->t_next - TD_FLASH_WORD_BYTES, td_u32(device->t_word))) {
            device->update_state = TD_UPDATE_IDLE;
            return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
        }
    }
    return td_ack(device, request, device->t_next, out, capacity);
}

static size_t td_end(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    const td_link_model_end *e = &request->u.model_end;
    const uint8_t slot = device->t_slot;
    uint32_t crc, check;
    if (device->update_state != TD_UPDATE_RECEIVING) {
        /* the END of the update that made the running model, sent again (its ACK was lost): done already */
        if (device->active != TD_NO_SLOT && device->slots[device->active].version == e->version &&
            device->slots[device->active].size == e->size && device->slots[device->active].image_crc == e->image_crc)
            return td_ack(device, request, e->version, out, capacity);
        return td_nack(device, request, TD_NACK_NO_TRANSFER, td_active_version(device), out, capacity);
    }
    if (e->version != device->t_version)
        return td_nack(device, request, TD_NACK_WRONG_VERSION, device->t_version, out, capacity);
    if (e->size != device->t_size) return td_nack(device, request, TD_NACK_BAD_SIZE, device->t_size, out, capacity);
    if (device->t_next < device->t_size) /* the transfer stays open: the sender may send what is missing */
        return td_nack(device, request, TD_NACK_SHORT_IMAGE, device->t_next, out, capacity);
    device->update_state = TD_UPDATE_IDLE; /* whatever follows, this transfer is over */
    crc = td_link_crc32(0, td_slot_image(device, slot), device->t_size);
    if (crc != device->t_crc || e->image_crc != device->t_crc)
        return td_nack(device, request, TD_NACK_IMAGE_CRC, crc, out, capacity);
    check = td_image_check(td_slot_image(device, slot), device->t_size);
    if (check != TD_IMAGE_OK) return td_nack(device, request, TD_NACK_LAYERS, check, out, capacity);
    if (td_write_header(device, slot, device->t_version, device->t_size, crc, td_next_generation(device))) {
        td_select(device);
        return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
    }
    td_select(device);
    if (device->active != slot) /* cannot happen with a flash that keeps what it was given */
        return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
    ++device->updates;
    return td_ack(device, request, device->t_version, out, capacity);
}

static size_t td_rollback(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    uint8_t other;
    td_slot_info info;
    if (device->update_state == TD_UPDATE_RECEIVING)
        return td_nack(device, request, TD_NACK_BUSY, device->t_next, out, capacity);
    if (device->active == TD_NO_SLOT) return td_nack(device, request, TD_NACK_NO_PREVIOUS, 0, out, capacity);
    other = (uint8_t)(1 - device->active);
    td_slot_read(device, other); /* verify it now, not as it was at boot */
    if (request->u.rollback.version != td_active_version(device)) {
        /* a ROLLBACK sent again after it was done (its ACK lost): it left the version the other slot holds */
        if (device->slots[other].valid && device->slots[other].version == request->u.rollback.version)
            return td_ack(device, request, td_active_version(device), out, capacity);
        return td_nack(device, request, TD_NACK_WRONG_VERSION, td_active_version(device), out, capacity);
    }
    if (!device->slots[other].valid)
        return td_nack(device, request, TD_NACK_NO_PREVIOUS, td_active_version(device), out, capacity);
    info = device->slots[other];
    device->slots[other].valid = 0;
    if (td_erase(device, TD_SLOT_HEADER_OFFSET(other), TD_FLASH_SECTOR_BYTES) ||
        td_write_header(device, other, info.version, info.size, info.image_crc, td_next_generation(device))) {
        td_select(device);
        return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
    }
    td_select(device);
    if (device->active != other) return td_nack(device, request, TD_NACK_FLASH, device->flash_errors, out, capacity);
    return td_ack(device, request, info.version, out, capacity);
}

static size_t td_line(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    td_link_message reply;
    int state;
    ++device->lines;
    state = td_device_run(device, request->u.line.pixels, reply.u.prediction.logits);
    if (state < 0) {
        static const char text[] = "no valid model in either slot";
        unsigned i;
        reply.type = TD_LINK_ERROR;
        reply.u.error.code = 1;
        reply.u.error.length = (uint8_t)(sizeof text - 1);
        for (i = 0; i < sizeof text - 1; ++i) reply.u.error.text[i] = text[i];
    } else {
        reply.type = TD_LINK_PREDICTION;
        reply.u.prediction.frame_id = request->u.line.frame_id;
        reply.u.prediction.model_version = td_active_version(device);
        reply.u.prediction.state = (uint8_t)state;
    }
    reply.seq = 0;
    return td_reply(device, &reply, out, capacity);
}

size_t td_device_handle(td_device *device, const td_link_message *request, uint8_t *out, size_t capacity)
{
    td_link_message reply;
    switch (request->type) {
    case TD_LINK_MODEL_BEGIN: return td_begin(device, request, out, capacity);
    case TD_LINK_MODEL_CHUNK: return td_chunk(device, request, out, capacity);
    case TD_LINK_MODEL_END: return td_end(device, request, out, capacity);
    case TD_LINK_ROLLBACK: return td_rollback(device, request, out, capacity);
    case TD_LINK_LINE: return td_line(device, request, out, capacity);
    case TD_LINK_GET_STATUS:
        reply.type = TD_LINK_STATUS;
        reply.seq = 0;
        td_device_status(device, &reply.u.status);
        return td_reply(device, &reply, out, capacity);
    default: return 0; /* not a request of this device's */
    }
}

size_t td_device_feed(td_device *device, uint8_t byte, uint8_t *out, size_t capacity)
{
    td_link_message message;
    if (td_link_decoder_feed(&device->decoder, byte, &message) != TD_LINK_MESSAGE) return 0;
    return td_device_handle(device, &message, out, capacity);
}
