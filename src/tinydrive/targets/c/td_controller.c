/* td_controller.c: the car's controller as Cortex-M4 firmware for QEMU's mps2-an386 board (the paper's NXP
   K64F, Sec. III-C/D): it drives the car. tinydrive/car/firmware.py generates td_car_config.h beside it (the
   driver, the keep rule, the exposure controller's gains, the vehicle's geometry, the published lookup
   table) and tinydrive_cva_config.h (the expert's thresholds); tinydrive_cva.c is included twice, once for
   the expert on the auto-exposed camera and once for the centre finder on the student's camera.

   Its three UARTs (the board's CMSDK APB UARTs, tinydrive/targets/c/td_uart.h):
     UART0  the world: both cameras' LINEs in, a COMMAND out for every line of the expert's camera
     UART1  the accelerator: its PREDICTIONs in; model updates out (relayed from the PC) and their replies in
     UART2  the PC: SAMPLEs out; model updates in (relayed to the accelerator, byte for byte), replies out

   A session (docs/car.md) starts with a LINE flagged TD_LINK_CAMERA_SESSION_START: the expert, the exposure
   and the speed zone are reset and the exposure settles on the expert camera's lines (each answered by a
   COMMAND with the next exposure; the world steers meanwhile). Lines flagged TD_LINK_CAMERA_WHITE are the
   white calibration target: the flat fields are measured from them (CVA.calibrate) and, when the student
   drives, the student camera's fixed digital gain (tinydrive.car.drive.FleetDrive). From the first line of
   the track after them the controller drives, frame by frame as tinydrive.car.drive does in process: the
   expert (CVA) on Cam-CVA, its PID exposure, the driver's aim and state, a COMMAND; at every TD_CAR_STRIDE-th
   frame the keep rule on the accelerator's PREDICTION and a SAMPLE of the kept frames. If no PREDICTION of
   the frame arrives within TD_CAR_WATCHDOG_MS (SysTick), the controller drives on the expert's state and
   centre and counts the frame lost. Semihosting serves only the final exit. */
#include <stdint.h>

#include "td_car_config.h"
#include "tinydrive_cva_config.h"
#include "td_link.h"

/* the two streams of the expert's code (tinydrive_cva.c): the expert, and the centre finder */
static float td_expert_gain[W], td_follower_gain[W];
#define TD_CVA_RESET
#define TD_CVA(name) td_expert_##name
#define TD_CVA_GAIN td_expert_gain
#include "tinydrive_cva.c"
#undef TD_CVA
#undef TD_CVA_GAIN
#undef TD_CVA_ENTRY
#define TD_CVA(name) td_follower_##name
#define TD_CVA_GAIN td_follower_gain
#include "tinydrive_cva.c"

void td_exit(int status);
void td_fault(void);

/* the controller's three links, by port: the world (cameras in, COMMANDs out), the accelerator, the PC */
#define TD_WORLD 0
#define TD_ACCEL 1
#define TD_PC 2
#define TD_PORTS 3
#define TD_LINK_BAUD 115200u
#define TD_RX_RING 2048u /* per port, a power of two */

/* ---- receive rings, one per port, filled by the receive interrupts (td_hal_*.h) ---------------------- */
typedef struct {
    volatile uint8_t data[TD_RX_RING];
    volatile uint32_t head, tail, lost;
} td_ring;
static td_ring td_rings[TD_PORTS];
static volatile uint32_t td_ms;

static void td_ring_push(int n, uint8_t byte)
{
    td_ring *ring = &td_rings[n];
    if (ring->head - ring->tail < TD_RX_RING) {
        ring->data[ring->head % TD_RX_RING] = byte;
        ++ring->head;
    } else {
        ++ring->lost; /* the decoder refuses the frame it belonged to */
    }
}

static int td_ring_room(int n) { return td_rings[n].head - td_rings[n].tail < TD_RX_RING; }

static int td_pop(int n, uint8_t *byte)
{
    td_ring *ring = &td_rings[n];
    if (ring->head == ring->tail) return 0;
    *byte = ring->data[ring->tail % TD_RX_RING];
    ++ring->tail;
    return 1;
}

static int td_rings_empty(void)
{
    return td_rings[0].head == td_rings[0].tail && td_rings[1].head == td_rings[1].tail &&
           td_rings[2].head == td_rings[2].tail;
}

/* the board: td_hal_init(), td_hal_put(port, byte), td_hal_idle() (sleep until an interrupt; also drains
   the UARTs into the rings), the receive interrupts and the millisecond tick. TD_HAL names the header:
   td_hal_mps2.h (QEMU's mps2-an386), td_hal_frdm_k64f.h, td_hal_nucleo_l476rg.h, td_hal_timing.h. */
#ifndef TD_HAL
#define TD_HAL "td_hal_mps2.h"
#endif
#include TD_HAL

/* ---- sending ----------------------------------------------------------------------------------------- */
static td_link_decoder td_decoders[TD_PORTS];
static td_link_encoder td_world_encoder, td_pc_encoder;
static uint8_t td_tx[TD_LINK_MAX_FRAME];

static void td_send_bytes(int port, const uint8_t *bytes, size_t n)
{
    size_t i;
    for (i = 0; i < n; ++i) td_hal_put(port, bytes[i]);
}

static void td_send(int port, td_link_encoder *encoder, const td_link_message *message)
{
    td_send_bytes(port, td_tx, td_link_encoder_encode(encoder, message, td_tx, sizeof td_tx));
}

/* ---- arithmetic ------------------------------------------------------------------------------------------ */
/* arctan in single precision, to about 1e-7 rad: atan(x) = 2 atan(x / (1 + sqrt(1 + x^2))) twice, then the
   series (no C library here; the angle goes to a real servo only, the simulated world steers by the aim).
   The square root is the FPU's VSQRT.F32 (ARMv7-M Architecture Reference Manual, A7.7.254). */
static float td_sqrtf(float x)
{
    float r;
    __asm__("vsqrt.f32 %0, %1" : "=t"(r) : "t"(x));
    return r;
}
static float td_atanf(float x)
{
    float t = x, sum = 0.0f, power, x2;
    int k;
    t = t / (1.0f + td_sqrtf(1.0f + t * t));
    t = t / (1.0f + td_sqrtf(1.0f + t * t));
    x2 = t * t;
    power = t;
    for (k = 0; k < 8; ++k) {
        sum += (k % 2 ? -power : power) / (float)(2 * k + 1);
        power *= x2;
    }
    return sum * 4.0f;
}

/* the value at index idx of the sorted samples that hist counts */
static float td_sorted_at(const uint32_t hist[256], uint32_t idx)
{
    uint32_t seen = 0;
    int value;
    for (value = 0; value < 255; ++value) {
        seen += hist[value];
        if (seen > idx) break;
    }
    return (float)value;
}

/* np.percentile(values, 90) of n integer-valued float32 samples given as a histogram of their 256 values:
   numpy's "linear" method with a weak (Python scalar) q (numpy 2, _quantile and _lerp): the virtual index in
   double, the interpolation in float32 with the weight rounded to float32 */
static float td_percentile90(const uint32_t hist[256], uint32_t n)
{
    const double virtual_index = (double)n * 0.9 + (1.0 + 0.9 * (1.0 - 1.0 - 1.0)) - 1.0;
    uint32_t previous = (uint32_t)virtual_index;
    double gamma = virtual_index - (double)previous;
    float a, b, diff;
    if (virtual_index >= (double)(n - 1)) { previous = n - 1; gamma = 0.0; } /* numpy: the last element */
    a = td_sorted_at(hist, previous);
    b = previous + 1u < n ? td_sorted_at(hist, previous + 1u) : a;
    diff = b - a;
    return gamma >= 0.5 ? b - diff * (float)(1.0 - gamma) : a + diff * (float)gamma;
}

/* numpy's pairwise float32 sum (numpy/_core/src/umath/loops_utils.h.src, pairwise_sum; blocks of 128) */
static float td_pairwise_sum(const float *a, int n)
{
    if (n < 8) {
        float res = 0.0f;
        int i;
        for (i = 0; i < n; ++i) res += a[i];
        return res;
    }
    if (n <= 128) {
        float r[8], res;
        int i, j;
        for (j = 0; j < 8; ++j) r[j] = a[j];
        for (i = 8; i < n - (n % 8); i += 8)
            for (j = 0; j < 8; ++j) r[j] += a[i + j];
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for (; i < n; ++i) res += a[i];
        return res;
    }
    {
        int n2 = n / 2;
        n2 -= n2 % 8;
        return td_pairwise_sum(a, n2) + td_pairwise_sum(a + n2, n - n2);
    }
}

/* ---- calibration (CVA.calibrate, FleetDrive._calibrate) ----------------------------------------------- */
static uint8_t td_white[2][TD_WHITE_FRAMES][TD_LINE];
static uint32_t td_white_count[2];

/* the flat field of lines[0, frames) (through the student camera's gain when gain > 0): the per-pixel P90
   normalised to its mean, at least 0.05; 0, or -1 when the white is too dark to calibrate on */
static int td_flat_field(uint8_t lines[][TD_LINE], uint32_t frames, float gain, float out[W])
{
    static uint32_t hist[256];
    float p90[W], mean;
    int i, v;
    uint32_t f;
    for (i = 0; i < W; ++i) {
        for (v = 0; v < 256; ++v) hist[v] = 0;
        for (f = 0; f < frames; ++f) {
            uint8_t px = lines[f][FIRST + i];
            if (gain > 0.0f) {
                float g = (float)px * gain;
                px = (uint8_t)(g > 255.0f ? 255.0f : g);
            }
            ++hist[px];
        }
        p90[i] = td_percentile90(hist, frames);
    }
    mean = td_pairwise_sum(p90, W) / (float)W;
    for (i = 0; i < W; ++i) {
        const float g = p90[i] / mean;
        out[i] = g < 0.05f ? 0.05f : g;
    }
    return mean < TD_MIN_WHITE_DN ? -1 : 0;
}

/* the student camera's digital gain: the expert's exposure target over the white's P90 (all its pixels and
   frames), within 1-16 (FleetDrive._calibrate) */
static float td_student_gain(uint8_t lines[][TD_LINE], uint32_t frames)
{
    static uint32_t hist[256];
    float p90, gain;
    int i, v;
    uint32_t f;
    for (v = 0; v < 256; ++v) hist[v] = 0;
    for (f = 0; f < frames; ++f)
        for (i = 0; i < W; ++i) ++hist[lines[f][FIRST + i]];
    p90 = td_percentile90(hist, frames * (uint32_t)W);
    gain = TD_EXPOSURE_TARGET_DN / (p90 > 1.0f ? p90 : 1.0f);
    return gain < 1.0f ? 1.0f : (gain > 16.0f ? 16.0f : gain);
}

/* ---- the PID auto-exposure (tinydrive.expert.exposure.AutoExposure), types as numpy's ----------------- */
static float td_exposure_ms, td_last_error;
static double td_integral;
static int td_exposure_first;

static void td_exposure_reset(void)
{
    td_exposure_ms = TD_EXPOSURE_INITIAL_MS;
    td_integral = 0.0;
    td_last_error = 0.0f;
    td_exposure_first = 1;
}

static float td_exposure_update(const uint8_t line[TD_LINE])
{
    uint32_t hist[256], seen = 0;
    int i, p90 = 0;
    float error, diff;
    double step, kd_term, next;
    for (i = 0; i < 256; ++i) hist[i] = 0;
    for (i = TD_EXPOSURE_FIRST_PX; i <= TD_EXPOSURE_LAST_PX; ++i) ++hist[line[i]];
    for (i = 0; i < 256; ++i) {
        seen += hist[i];
        if (seen > TD_EXPOSURE_K) { p90 = i; break; }
    }
    error = TD_EXPOSURE_TARGET_DN - (float)p90;
    td_integral = td_integral + (double)error;
    if (td_integral < -TD_EXPOSURE_INTEGRAL_LIMIT) td_integral = -TD_EXPOSURE_INTEGRAL_LIMIT;
    if (td_integral > TD_EXPOSURE_INTEGRAL_LIMIT) td_integral = TD_EXPOSURE_INTEGRAL_LIMIT;
    diff = error - td_last_error;
    kd_term = td_exposure_first ? TD_EXPOSURE_KD * (double)diff : (double)(TD_EXPOSURE_KD_F * diff);
    step = ((double)(TD_EXPOSURE_KP_F * error) + TD_EXPOSURE_KI * td_integral) + kd_term;
    td_last_error = error;
    td_exposure_first = 0;
    next = (double)td_exposure_ms + step;
    if (next < TD_EXPOSURE_MIN_MS) next = TD_EXPOSURE_MIN_MS;
    if (next > TD_EXPOSURE_MAX_MS) next = TD_EXPOSURE_MAX_MS;
    td_exposure_ms = (float)next;
    return td_exposure_ms;
}

/* ---- the session ------------------------------------------------------------------------------------------ */
enum { TD_IDLE = 0, TD_SETTLING, TD_CALIBRATING, TD_DRIVING };
static int td_phase = TD_IDLE;
static uint32_t td_drive_frame;   /* frames driven since the session's calibration (the loop's t) */
static int td_limited;            /* inside a speed-limit zone */
static float td_student_camera_gain = 1.0f;
static td_link_line td_student_line; /* the student camera's line of the frame (sent before the expert's) */
static int td_have_student_line;
static uint32_t td_frames_lost, td_predictions_late, td_samples_sent, td_predictions_used, td_lines, td_relayed;
static td_link_prediction td_prediction;
static int td_have_prediction;
static uint32_t td_next_frame; /* predictions of frames before this one are late */

static void td_error(uint8_t code, const char *text)
{
    td_link_message m;
    int n = 0;
    m.type = TD_LINK_ERROR;
    while (text[n] && n < (int)TD_LINK_MAX_ERROR_TEXT) { m.u.error.text[n] = text[n]; ++n; }
    m.u.error.code = code;
    m.u.error.length = (uint8_t)n;
    td_send(TD_PC, &td_pc_encoder, &m);
}

static void td_session_start(void)
{
    td_expert_reset();
    td_follower_reset();
    td_exposure_reset();
    td_limited = 0;
    td_white_count[0] = td_white_count[1] = 0;
    td_have_student_line = 0;
    td_have_prediction = 0;
    td_next_frame = 0; /* the camera's frame counter may have started again */
    td_phase = TD_SETTLING;
}

static void td_calibrate(void)
{
    int i;
    if (td_white_count[0] == 0 || td_flat_field(td_white[0], td_white_count[0], 0.0f, td_expert_gain) != 0)
        td_error(1, "expert camera: no white target, or too dark to calibrate on");
    if (TD_CAR_DRIVER == TD_DRIVER_STUDENT) {
        if (td_white_count[1] == 0) {
            td_error(2, "student camera: no white target");
            for (i = 0; i < W; ++i) td_follower_gain[i] = 1.0f;
        } else {
            td_student_camera_gain = td_student_gain(td_white[1], td_white_count[1]);
            if (td_flat_field(td_white[1], td_white_count[1], td_student_camera_gain, td_follower_gain) != 0)
                td_error(2, "student camera: too dark to calibrate on");
        }
    }
    td_expert_reset(); /* CVA.reset: the expert starts after its calibration */
    td_drive_frame = 0;
    td_phase = TD_DRIVING;
}

static double td_centre(const int8_t out[TD_STATES], int *known)
{
    int twice = (int)(uint8_t)out[1] | ((int)out[2] << 8);
    *known = twice != -32768;
    return *known ? (double)twice / 2.0 : 0.0;
}

/* the top logit and the margin to the second (tinydrive.loop.rules.int8_margin); the first maximum wins */
static int td_argmax(const int8_t logits[TD_STATES], int *margin)
{
    int best = 0, k, second = -1000;
    for (k = 1; k < TD_STATES; ++k) if (logits[k] > logits[best]) best = k;
    for (k = 0; k < TD_STATES; ++k) if (k != best && logits[k] > second) second = logits[k];
    *margin = logits[best] - second;
    return best;
}

/* wait for the accelerator's PREDICTION of frame_id: 1 with it, 0 when the watchdog fires first; every
   other frame arriving meanwhile is handled (relayed replies, lines of the next frame wait in their ring) */
static void td_handle_accelerator(const td_link_message *m);

#if TD_ONE_BOARD
/* the one-board car: the student runs here, beside the controller (TD_STUDENT_RUN, our DSP kernels), on the
   student camera's line through the published lookup table, as the accelerator would */
int TD_STUDENT_RUN(const uint8_t line[TD_LINE], int8_t logits[TD_STATES]);

static int td_wait_prediction(uint32_t frame_id)
{
    uint8_t line[TD_LINE];
    int i, margin;
    for (i = 0; i < TD_LINE; ++i) line[i] = td_published_lut[td_student_line.pixels[i]];
    for (i = 0; i < TD_LUT_CONSTANT_COUNT; ++i) line[td_lut_constant_columns[i]] = 255;
    TD_STUDENT_RUN(line, td_prediction.logits);
    td_prediction.frame_id = frame_id;
    td_prediction.model_version = 0;
    td_prediction.state = (uint8_t)td_argmax(td_prediction.logits, &margin);
    td_have_prediction = 1;
    ++td_predictions_used;
    return 1;
}
#else
static int td_wait_prediction(uint32_t frame_id)
{
    const uint32_t start = td_ms;
    uint8_t byte;
    td_link_message m;
    for (;;) {
        if (td_have_prediction && td_prediction.frame_id == frame_id) { ++td_predictions_used; return 1; }
        if (td_have_prediction && td_prediction.frame_id > frame_id) return 0; /* a later frame's came first */
        while (td_pop(1, &byte)) {
            if (td_link_decoder_feed(&td_decoders[1], byte, &m) == TD_LINK_MESSAGE) {
                td_handle_accelerator(&m);
                if (td_have_prediction && td_prediction.frame_id >= frame_id) break;
            }
        }
        if (td_have_prediction && td_prediction.frame_id >= frame_id) continue;
        if (td_ms - start >= TD_CAR_WATCHDOG_MS) return 0;
        td_hal_idle();
    }
}
#endif

static void td_handle_accelerator(const td_link_message *m)
{
    if (m->type == TD_LINK_PREDICTION) {
        if (m->u.prediction.frame_id >= td_next_frame) {
            if (td_have_prediction) ++td_predictions_late; /* replaced before it was used */
            td_prediction = m->u.prediction;
            td_have_prediction = 1;
        } else {
            ++td_predictions_late; /* of a frame given up on: dropped, counted */
        }
        return;
    }
    /* the accelerator's replies to the PC's requests (ACK, NACK, STATUS, ...): on to the PC */
    td_send(TD_PC, &td_pc_encoder, m);
    ++td_relayed;
}

static void td_command(uint32_t frame_id, double aim, int aim_known, int state, float exposure)
{
    td_link_message m;
    float steering = 0.0f;
    if (aim_known) { /* pure pursuit (tinydrive.sim.vehicle.steer_towards), in degrees, within the servo's range */
        const float lateral = (float)(-(aim - TD_CAM_CENTRE_PX) * TD_PIXEL_M);
        const float curvature = 2.0f * lateral / ((float)(TD_LOOKAHEAD_M * TD_LOOKAHEAD_M) + lateral * lateral);
        steering = td_atanf((float)TD_WHEELBASE_M * curvature) * (180.0f / 3.14159265f);
        if (steering > (float)TD_MAX_STEER_DEG) steering = (float)TD_MAX_STEER_DEG;
        if (steering < -(float)TD_MAX_STEER_DEG) steering = -(float)TD_MAX_STEER_DEG;
    }
    if (state == S_START) td_limited = 1;
    if (state == S_END) td_limited = 0;
    m.type = TD_LINK_COMMAND;
    m.u.command.frame_id = frame_id;
    m.u.command.steering_deg = steering;
    m.u.command.speed_m_s = td_limited ? TD_LIMITED_SPEED_M_S : TD_SPEED_M_S;
    m.u.command.exposure_ms = exposure;
    m.u.command.aim_px = aim_known ? (float)aim : 0.0f;
    m.u.command.state = (uint8_t)state;
    m.u.command.aim_known = (uint8_t)(aim_known ? 1 : 0);
    td_send(TD_WORLD, &td_world_encoder, &m);
#ifdef TD_CAR_TIMING
    td_record_command(&m);
#endif
}

/* the loop's keep rules that need only what the device has (tinydrive.loop.rules) */
static int td_keep(int student, int expert, int margin)
{
    if (TD_CAR_RULE == TD_RULE_DISAGREEMENT) return student != expert;
    if (TD_CAR_RULE == TD_RULE_EVERY) return 1;
    return margin <= TD_CAR_MARGIN_STEPS; /* TD_RULE_LOW_CONFIDENCE */
}

static void td_sample(uint32_t frame_id, int expert, int student, int drove_student, float expert_exposure,
                      int margin)
{
    td_link_message m;
    int i;
    m.type = TD_LINK_SAMPLE;
    m.u.sample.frame_id = frame_id;
    m.u.sample.car = 0;
    m.u.sample.expert_state = (uint8_t)expert;
    m.u.sample.student_state = (uint8_t)student;
    m.u.sample.truth = TD_LINK_UNKNOWN_STATE; /* the car does not know; the world adds it */
    m.u.sample.driver = (uint8_t)drove_student;
    m.u.sample.exposure_ms = td_student_line.exposure_ms;
    m.u.sample.expert_exposure_ms = expert_exposure;
    m.u.sample.light_dn_per_ms = 0.0f; /* unknown on the car; the world adds it */
    m.u.sample.confidence = (float)margin;
    for (i = 0; i < TD_LINE; ++i) m.u.sample.pixels[i] = td_published_lut[td_student_line.pixels[i]];
    for (i = 0; i < TD_LUT_CONSTANT_COUNT; ++i) m.u.sample.pixels[td_lut_constant_columns[i]] = 255;
    td_send(TD_PC, &td_pc_encoder, &m);
    ++td_samples_sent;
}

/* one frame of the track: the expert camera's line (the student camera's, if sent, came just before). The
   SAMPLE of a kept frame goes out before the frame's COMMAND: the world, once it has the COMMAND, has every
   SAMPLE of the frame. */
static void td_drive(const td_link_line *line)
{
    int8_t out[TD_STATES];
    int expert_state, expert_known, state, aim_known, student = -1, margin = 0, have = 0, drove_student = 0;
    int follower_known = 0;
    const int look = td_drive_frame % TD_CAR_STRIDE == 0;
    const int with_student = td_have_student_line && td_student_line.frame_id == line->frame_id;
    double expert_centre, aim, follower_centre = 0.0;
    float next_exposure;
    expert_state = td_expert_run(line->pixels, out);
    expert_centre = td_centre(out, &expert_known);
    next_exposure = td_exposure_update(line->pixels);
    state = expert_state; aim = expert_centre; aim_known = expert_known;
    if (TD_CAR_DRIVER == TD_DRIVER_STUDENT && with_student) {
        /* the centre finder on the student's camera, every frame (FleetDrive: the VNN gives only the state) */
        uint8_t gained[TD_LINE];
        int i;
        for (i = 0; i < TD_LINE; ++i) {
            const float g = (float)td_student_line.pixels[i] * td_student_camera_gain;
            gained[i] = (uint8_t)(g > 255.0f ? 255.0f : g);
        }
        td_follower_run(gained, out);
        follower_centre = td_centre(out, &follower_known);
    }
    if (with_student && (TD_CAR_DRIVER == TD_DRIVER_STUDENT || look)) {
        have = td_wait_prediction(line->frame_id);
        if (have) student = td_argmax(td_prediction.logits, &margin);
        else ++td_frames_lost; /* the watchdog: the expert's state and centre drive */
    }
    if (TD_CAR_DRIVER == TD_DRIVER_STUDENT && have) {
        drove_student = 1;
        if (TD_CAR_SAFETY_PX > 0.0 && expert_known &&
            (expert_centre - TD_CAM_CENTRE_PX > TD_CAR_SAFETY_PX || TD_CAM_CENTRE_PX - expert_centre > TD_CAR_SAFETY_PX))
            drove_student = 0; /* the safety override: the expert sees the centre near the edge of the view */
        if (drove_student) {
            state = student;
            aim = follower_centre; aim_known = follower_known;
            if (!follower_known && student == S_LEFT) { aim = TD_CAM_CENTRE_PX - TD_TURN_AIM_PX; aim_known = 1; }
            if (!follower_known && student == S_RIGHT) { aim = TD_CAM_CENTRE_PX + TD_TURN_AIM_PX; aim_known = 1; }
        }
    }
    if (have && look && td_keep(student, expert_state, margin))
        td_sample(line->frame_id, expert_state, student, drove_student, line->exposure_ms, margin);
    td_command(line->frame_id, aim, aim_known, state, next_exposure);
    td_have_student_line = 0;
    if (td_have_prediction && td_prediction.frame_id <= line->frame_id) td_have_prediction = 0;
    td_next_frame = line->frame_id + 1u;
    ++td_drive_frame;
}

/* a frame from the PC: with an accelerator, on to it as it came (its replies come back through
   td_handle_accelerator); the one-board car takes no updates over the link (its student is built in) */
static void td_handle_pc(const td_link_message *m)
{
#if TD_ONE_BOARD
    (void)m;
#else
    td_send_bytes(TD_ACCEL, td_tx, td_link_encode(m, m->seq, td_tx, sizeof td_tx));
    ++td_relayed;
#endif
}

/* the controller's own counters (CONTROLLER_STATUS), the answer to a GET_STATUS on the world link */
static void td_controller_status(void)
{
    td_link_message m;
    int n, r;
    m.type = TD_LINK_CONTROLLER_STATUS;
    m.u.controller_status.lines = td_lines;
    m.u.controller_status.predictions = td_predictions_used;
    m.u.controller_status.frames_lost = td_frames_lost;
    m.u.controller_status.predictions_late = td_predictions_late;
    m.u.controller_status.samples = td_samples_sent;
    m.u.controller_status.relayed = td_relayed;
    m.u.controller_status.uptime_ms = td_ms;
    m.u.controller_status.frames_ok = 0;
    for (r = 0; r < TD_LINK_REASON_COUNT; ++r) m.u.controller_status.rejected[r] = 0;
    for (n = 0; n < TD_PORTS; ++n) {
        m.u.controller_status.frames_ok += td_decoders[n].stats.accepted;
        for (r = 0; r < TD_LINK_REASON_COUNT; ++r)
            m.u.controller_status.rejected[r] += td_decoders[n].stats.rejected[r];
    }
    td_send(TD_WORLD, &td_world_encoder, &m);
}

static void td_handle_world(const td_link_message *m)
{
    const td_link_line *line = &m->u.line;
    int camera, white, i;
    if (m->type == TD_LINK_GET_STATUS) { td_controller_status(); return; }
    if (m->type != TD_LINK_LINE) return; /* the world sends lines, and may ask for the counters */
    ++td_lines;
    camera = line->camera & 0x3F;
    white = (line->camera & TD_LINK_CAMERA_WHITE) != 0;
    if (line->camera & TD_LINK_CAMERA_SESSION_START) td_session_start();
    if (td_phase == TD_IDLE) return; /* no session yet */
    if (white) {
        if (td_phase == TD_DRIVING) td_session_start(); /* a new calibration without a new session */
        td_phase = TD_CALIBRATING;
        if (td_white_count[camera] < TD_WHITE_FRAMES) {
            for (i = 0; i < TD_LINE; ++i) td_white[camera][td_white_count[camera]][i] = line->pixels[i];
            ++td_white_count[camera];
        }
        return;
    }
    if (td_phase == TD_CALIBRATING) td_calibrate();
    if (camera == TD_LINK_CAMERA_STUDENT) {
        td_student_line = *line;
        td_have_student_line = 1;
        return;
    }
    if (td_phase == TD_SETTLING) { /* the world steers; only the exposure counts */
        td_command(line->frame_id, 0.0, 0, S_STRAIGHT, td_exposure_update(line->pixels));
        return;
    }
    td_drive(line);
}

#ifdef TD_CAR_TIMING
/* one frame as the car's controller gets it (the harness's entry, once per line): the accelerator's
   PREDICTION, the student camera's line and the expert camera's, each decoded from its frame, then the
   expert, the exposure, the driver, the keep rule, the SAMPLE and the COMMAND. The frames are made first
   (stage "world", not the controller's work); out[0] is the state the COMMAND carries. */
static td_link_message td_last_command;
static void td_record_command(const td_link_message *m) { td_last_command = *m; }

int tinydrive_car_line(const uint8_t *line, int8_t *out)
{
    static uint32_t frame;
    static int started;
    static uint8_t frames[3][TD_LINK_MAX_FRAME];
    size_t sizes[3], i;
    int k, f;
    td_link_message m;
    TD_MARK("world");
    if (!started) {
        for (k = 0; k < 3; ++k) td_link_decoder_init(&td_decoders[k]);
        td_link_encoder_init(&td_world_encoder);
        td_link_encoder_init(&td_pc_encoder);
        td_session_start();
        for (k = 0; k < W; ++k) td_expert_gain[k] = td_follower_gain[k] = 1.0f;
        td_expert_reset();
        td_drive_frame = 0;
        td_phase = TD_DRIVING;
        started = 1;
    }
    ++frame;
    m.type = TD_LINK_PREDICTION;
    m.u.prediction.frame_id = frame;
    m.u.prediction.model_version = 1;
    for (k = 0; k < TD_STATES; ++k) m.u.prediction.logits[k] = (int8_t)(line[(frame + (uint32_t)k) % TD_LINE] - 128);
    m.u.prediction.state = (uint8_t)td_argmax(m.u.prediction.logits, &k);
    sizes[0] = td_link_encode(&m, (uint16_t)frame, frames[0], sizeof frames[0]);
    m.type = TD_LINK_LINE;
    m.u.line.frame_id = frame;
    m.u.line.camera = TD_LINK_CAMERA_STUDENT;
    m.u.line.exposure_ms = 1.0f;
    for (i = 0; i < TD_LINE; ++i) m.u.line.pixels[i] = line[i];
    sizes[1] = td_link_encode(&m, (uint16_t)(2u * frame - 1u), frames[1], sizeof frames[1]);
    m.u.line.camera = TD_LINK_CAMERA_EXPERT;
    m.u.line.exposure_ms = td_exposure_ms;
    sizes[2] = td_link_encode(&m, (uint16_t)(2u * frame), frames[2], sizeof frames[2]);
    TD_MARK("controller");
    for (f = 0; f < 3; ++f) {
        for (i = 0; i < sizes[f]; ++i) {
            if (td_link_decoder_feed(&td_decoders[f == 0 ? 1 : 0], frames[f][i], &m) != TD_LINK_MESSAGE) continue;
            if (f == 0) td_handle_accelerator(&m);
            else td_handle_world(&m);
        }
    }
    for (k = 0; k < TD_STATES; ++k) out[k] = 0;
    out[0] = (int8_t)td_last_command.u.command.state;
    return out[0];
}
#else
int main(void)
{
    int n;
    uint8_t byte;
    td_link_message m;
    for (n = 0; n < TD_PORTS; ++n) td_link_decoder_init(&td_decoders[n]);
    td_link_encoder_init(&td_world_encoder);
    td_link_encoder_init(&td_pc_encoder);
    td_hal_init();
    for (;;) {
        int busy = 0;
        if (td_pop(TD_PC, &byte)) {
            busy = 1;
            if (td_link_decoder_feed(&td_decoders[TD_PC], byte, &m) == TD_LINK_MESSAGE) td_handle_pc(&m);
        }
        if (td_pop(TD_ACCEL, &byte)) {
            busy = 1;
            if (td_link_decoder_feed(&td_decoders[TD_ACCEL], byte, &m) == TD_LINK_MESSAGE) td_handle_accelerator(&m);
        }
        if (td_pop(TD_WORLD, &byte)) {
            busy = 1;
            if (td_link_decoder_feed(&td_decoders[TD_WORLD], byte, &m) == TD_LINK_MESSAGE) td_handle_world(&m);
        }
        if (!busy) td_hal_idle();
    }
}
#endif /* TD_CAR_TIMING */

#if TD_ONE_BOARD
/* a real board has no host to exit to: a fault stops the car here (the debugger finds it waiting) */
void td_exit(int status)
{
    (void)status;
    for (;;) __asm__ volatile("wfi" ::: "memory");
}
#elif !defined(TD_CAR_TIMING)
#include "td_semihost_exit.h"
#endif
