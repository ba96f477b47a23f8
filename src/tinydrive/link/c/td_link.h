/* td_link.h: the tinydrive vehicle link in C99 for the MCU and the host (specification: docs/link.md).

   The same API shape as the Python side (tinydrive/link/codec.py):
     td_link_encode(message, seq, out, capacity)   <->  encode(message, seq)
     td_link_decoder_feed(decoder, byte, message)  <->  Decoder().feed(data), one byte at a time
     decoder->stats                                <->  Decoder.stats
   Fixed buffers sized at compile time, no malloc, no recursion, no C library beyond <stdint.h> and
   <stddef.h>. A frame is COBS(header + payload + CRC-32) followed by 0x00; the decoder checks a
   delimited frame in the order of enum td_link_reason and counts the first failure. */
#ifndef TD_LINK_H
#define TD_LINK_H

#include <stddef.h>
#include <stdint.h>

#define TD_LINK_PROTOCOL_VERSION 1u
#define TD_LINK_HEADER_BYTES 6u
#define TD_LINK_CRC_BYTES 4u
#define TD_LINK_MAX_PAYLOAD 256u
#define TD_LINK_MAX_RAW (TD_LINK_HEADER_BYTES + TD_LINK_MAX_PAYLOAD + TD_LINK_CRC_BYTES)
/* one COBS code byte per 254 data bytes started */
#define TD_LINK_MAX_ENCODED (TD_LINK_MAX_RAW + (TD_LINK_MAX_RAW + 253u) / 254u)
/* the longest frame on the wire, delimiter included: size a transmit buffer with it */
#define TD_LINK_MAX_FRAME (TD_LINK_MAX_ENCODED + 1u)
#define TD_LINK_CRC_CHECK 0xCBF43926u /* CRC-32/ISO-HDLC of "123456789" */

#define TD_LINK_LINE_WIDTH 143u
#define TD_LINK_NUM_STATES 7u
#define TD_LINK_UNKNOWN_STATE 255u
#define TD_LINK_NO_SLOT 255u
#define TD_LINK_MAX_CHUNK 244u
#define TD_LINK_MAX_ERROR_TEXT 64u

/* LINE.camera: the camera in the low six bits (0 or 1), and two flags (messages.py's CAMERA_*) */
#define TD_LINK_CAMERA_EXPERT 0u
#define TD_LINK_CAMERA_STUDENT 1u
#define TD_LINK_CAMERA_SESSION_START 0x40u /* a session's first line: the car was just placed at the start */
#define TD_LINK_CAMERA_WHITE 0x80u         /* a line of the white calibration target, not of the track */

enum td_link_type {
    TD_LINK_LINE = 0x01,
    TD_LINK_PREDICTION = 0x02,
    TD_LINK_COMMAND = 0x03,
    TD_LINK_SAMPLE = 0x04,
    TD_LINK_MODEL_BEGIN = 0x10,
    TD_LINK_MODEL_CHUNK = 0x11,
    TD_LINK_MODEL_END = 0x12,
    TD_LINK_ROLLBACK = 0x13,
    TD_LINK_GET_STATUS = 0x14,
    TD_LINK_ACK = 0x20,
    TD_LINK_NACK = 0x21,
    TD_LINK_STATUS = 0x30,
    TD_LINK_CONTROLLER_STATUS = 0x31,
    TD_LINK_HEARTBEAT = 0x40,
    TD_LINK_ERROR = 0x41
};
#define TD_LINK_TYPE_COUNT 15u /* the types above; td_link_type_index() numbers them 0-14 in this order */

/* why a frame was refused, in the order the decoder checks (tinydrive.link.codec.REASONS) */
enum td_link_reason {
    TD_LINK_TOO_LONG = 0,
    TD_LINK_COBS,
    TD_LINK_SHORT,
    TD_LINK_CRC,
    TD_LINK_VERSION,
    TD_LINK_LENGTH,
    TD_LINK_TYPE,
    TD_LINK_PAYLOAD,
    TD_LINK_DUPLICATE,
    TD_LINK_STALE,
    TD_LINK_REASON_COUNT
};

/* what td_link_decoder_feed says about the byte it was given */
enum td_link_verdict {
    TD_LINK_MORE = 0,     /* no frame ended */
    TD_LINK_MESSAGE = 1,  /* a frame ended and was accepted: *message holds it */
    TD_LINK_IDLE = 2,     /* an empty frame (two delimiters in a row): counted, not an error */
    TD_LINK_REJECTED = 3  /* a frame ended and was refused: decoder->reason says why */
};

/* the NACK reasons (tinydrive.link.messages.NACK_REASONS) */
enum td_link_nack_reason {
    TD_NACK_UNKNOWN = 0,
    TD_NACK_BUSY,
    TD_NACK_OLD_VERSION,
    TD_NACK_TOO_LARGE,
    TD_NACK_BAD_SIZE,
    TD_NACK_WRONG_VERSION,
    TD_NACK_OFFSET,
    TD_NACK_CHUNK_CRC,
    TD_NACK_SHORT_IMAGE,
    TD_NACK_IMAGE_CRC,
    TD_NACK_LAYERS,
    TD_NACK_NO_TRANSFER,
    TD_NACK_NO_PREVIOUS,
    TD_NACK_FLASH
};

typedef struct { uint32_t frame_id; uint8_t camera; float exposure_ms; uint8_t pixels[TD_LINK_LINE_WIDTH]; }
    td_link_line;
typedef struct { uint32_t frame_id; uint32_t model_version; uint8_t state; int8_t logits[TD_LINK_NUM_STATES]; }
    td_link_prediction;
typedef struct {
    uint32_t frame_id;
    float steering_deg, speed_m_s, exposure_ms;
    float aim_px;      /* where the controller aims on the scan line, output pixels (0.0 when aim_known is 0) */
    uint8_t state;     /* the state it acts on this frame, 0-6 */
    uint8_t aim_known; /* 1 it sees where to aim, 0 it sees no centre and goes straight on */
} td_link_command;
typedef struct {
    uint32_t frame_id;
    uint8_t car, expert_state, student_state, truth, driver;
    float exposure_ms, expert_exposure_ms, light_dn_per_ms, confidence;
    uint8_t pixels[TD_LINK_LINE_WIDTH];
} td_link_sample;
typedef struct { uint32_t version, size, image_crc; uint16_t chunk_bytes; } td_link_model_begin;
typedef struct { uint32_t version, offset, chunk_crc; uint16_t length; uint8_t data[TD_LINK_MAX_CHUNK]; }
    td_link_model_chunk;
typedef struct { uint32_t version, size, image_crc; } td_link_model_end;
typedef struct { uint32_t version; } td_link_rollback; /* the version running, to leave */
typedef struct { uint8_t of_type; uint16_t of_seq; uint32_t value; } td_link_ack;
typedef struct { uint8_t of_type; uint16_t of_seq; uint8_t reason; uint32_t value; } td_link_nack;
typedef struct {
    uint8_t active_slot, update_state;
    uint32_t active_version, other_version, lines, predictions, frames_ok, frames_rejected, updates, uptime_ms;
} td_link_status;
/* the controller's own counters (its answer to a GET_STATUS on its world link) */
typedef struct {
    uint32_t lines;            /* LINEs received from the world */
    uint32_t predictions;      /* the accelerator's PREDICTIONs used */
    uint32_t frames_lost;      /* frames driven without the student's PREDICTION (the watchdog fired) */
    uint32_t predictions_late; /* PREDICTIONs that came too late or were replaced, dropped */
    uint32_t samples;          /* SAMPLEs sent */
    uint32_t relayed;          /* frames relayed between the PC and the accelerator */
    uint32_t uptime_ms;
    uint32_t frames_ok;        /* frames its decoders accepted, all three links */
    uint32_t rejected[TD_LINK_REASON_COUNT]; /* frames its decoders refused, per enum td_link_reason, summed */
} td_link_controller_status;
typedef struct { uint32_t uptime_ms; } td_link_heartbeat;
typedef struct { uint8_t code; uint8_t length; char text[TD_LINK_MAX_ERROR_TEXT]; } td_link_error;

/* one message: its type (enum td_link_type), the sequence number it came with, and its fields */
typedef struct {
    uint8_t type;
    uint16_t seq;
    union {
        td_link_line line;
        td_link_prediction prediction;
        td_link_command command;
        td_link_sample sample;
        td_link_model_begin model_begin;
        td_link_model_chunk model_chunk;
        td_link_model_end model_end;
        td_link_rollback rollback;
        td_link_ack ack;
        td_link_nack nack;
        td_link_status status;
        td_link_controller_status controller_status;
        td_link_heartbeat heartbeat;
        td_link_error error;
    } u;
} td_link_message;

typedef struct {
    uint32_t accepted;
    uint32_t by_type[TD_LINK_TYPE_COUNT]; /* accepted frames per type, by td_link_type_index() */
    uint32_t rejected[TD_LINK_REASON_COUNT];
    uint32_t empty, lost, restarts, bytes;
} td_link_stats;

/* the decoder's states (docs/link.md draws the machine): COBS is undone byte by byte as the frame arrives */
enum td_link_state {
    TD_LINK_AT_CODE = 0, /* the next byte is a COBS code byte (a frame's first, or the one after a block) */
    TD_LINK_IN_BLOCK,    /* inside a COBS block: decoder->block data bytes still to come */
    TD_LINK_DISCARD      /* more than TD_LINK_MAX_ENCODED bytes since the last delimiter: dropped until the next */
};

typedef struct {
    uint8_t buffer[TD_LINK_MAX_ENCODED]; /* the frame so far with COBS undone: header, payload, CRC */
    uint16_t length;   /* bytes in buffer (always fewer than encoded, so never more than the buffer) */
    uint16_t encoded;  /* bytes received since the last delimiter (at most TD_LINK_MAX_ENCODED) */
    uint8_t state;     /* enum td_link_state */
    uint8_t block;     /* data bytes left in the current COBS block */
    uint8_t zero;      /* the last block was shorter than 254 bytes: a 0x00 goes before the next block */
    uint8_t have_last; /* a frame was accepted since the start: last_seq holds its number */
    uint16_t last_seq;
    uint8_t reason;    /* the reason of the last TD_LINK_REJECTED */
    uint32_t crc;      /* the CRC-32 register over buffer[0, length), not yet inverted */
    td_link_stats stats;
} td_link_decoder;

typedef struct { uint16_t seq; uint8_t started; } td_link_encoder;

/* CRC-32/ISO-HDLC, continued from crc (0 to start), as zlib.crc32(data, crc) */
uint32_t td_link_crc32(uint32_t crc, const uint8_t *data, size_t length);

/* 0-14 for a known type (the order of enum td_link_type), -1 otherwise */
int td_link_type_index(uint8_t type);

void td_link_decoder_init(td_link_decoder *decoder);
/* feed one byte of the stream; returns an enum td_link_verdict. *message (never NULL) is meaningful only after
   TD_LINK_MESSAGE; the decoder keeps nothing that points into it. */
int td_link_decoder_feed(td_link_decoder *decoder, uint8_t byte, td_link_message *message);

/* one whole frame for message (its type and fields; message->seq is ignored) with sequence number seq,
   delimiter included, into out; returns the bytes written, or 0 if a field is out of its range or
   capacity is too small (TD_LINK_MAX_FRAME always suffices) */
size_t td_link_encode(const td_link_message *message, uint16_t seq, uint8_t *out, size_t capacity);

void td_link_encoder_init(td_link_encoder *encoder);
/* the next frame of this sender: sequence numbers 0, 1, ..., 65535, 1, 2, ... */
size_t td_link_encoder_encode(td_link_encoder *encoder, const td_link_message *message, uint8_t *out,
                              size_t capacity);

#endif /* TD_LINK_H */
