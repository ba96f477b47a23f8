/* tinydrive_cva.c: the computer-vision expert (tinydrive/expert/cva.py), one stream, as C99.
   float where numpy computes in float32, double where it computes in float64.
   tinydrive_cva_config.h, generated beside it (tinydrive/targets/cva_c.py), holds the calibrated flat field,
   every threshold of the expert's CVAConfig as a literal, the state indices and the sizes.

   A firmware with more than one stream (the car's controller: the expert, and the centre finder on the
   student's camera) includes this file once per stream with TD_CVA(name) naming the stream's state and entry
   (for example "#define TD_CVA(name) td_expert_##name"), TD_CVA_GAIN its flat field (an array the firmware
   measures at run time) and TD_CVA_RESET defined to get TD_CVA(reset)() (CVA.reset). By default the state is
   td_*, the entry tinydrive_cva_run and the flat field the header's td_gain. */
#include <stdint.h>
#include "tinydrive_cva_config.h"

#ifndef TD_MARK
#define TD_MARK(name)
#endif
#ifndef TD_CVA
#define TD_CVA(name) td_##name
#define TD_CVA_ENTRY tinydrive_cva_run
#define TD_CVA_GAIN td_gain
#endif
#ifndef TD_CVA_ENTRY
#define TD_CVA_ENTRY TD_CVA(run)
#endif

/* the stream's history (CVA.reset) */
static int TD_CVA(history)[VOTE] = TD_HISTORY_INIT;
static int TD_CVA(output) = S_LOST, TD_CVA(latched) = S_LOST, TD_CVA(latch_missing) = 0,
           TD_CVA(since_straight) = 0, TD_CVA(crossing_frames) = 0;

#ifdef TD_CVA_RESET
/* back to the start of a recording: CVA.reset */
static void TD_CVA(reset)(void)
{
    int k;
    for (k = 0; k < VOTE; ++k) TD_CVA(history)[k] = S_LOST;
    TD_CVA(output) = S_LOST; TD_CVA(latched) = S_LOST; TD_CVA(latch_missing) = 0;
    TD_CVA(since_straight) = 0; TD_CVA(crossing_frames) = 0;
}
#endif

#ifndef TD_CVA_HELPERS
#define TD_CVA_HELPERS
static int td_clip(int v) { return v < 0 ? 0 : (v > W ? W : v); }

/* k-th smallest of a[0..n) (a is reordered): np.partition(s, k)[k] */
static float td_select(float *a, int n, int k)
{
    int lo = 0, hi = n - 1;
    while (lo < hi) {
        const float pivot = a[(lo + hi) / 2];
        int i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot) ++i;
            while (a[j] > pivot) --j;
            if (i <= j) { const float t = a[i]; a[i] = a[j]; a[j] = t; ++i; --j; }
        }
        if (k <= j) hi = j; else if (k >= i) lo = i; else return a[k];
    }
    return a[k];
}

/* mean of level over [lo, hi) from the float32 running sum, in double; 0 with *ok = 0 when empty (NaN) */
static double td_mean(const float *cum, int lo, int hi, int *ok)
{
    lo = td_clip(lo); hi = td_clip(hi);
    *ok = hi > lo;
    return hi > lo ? ((double)cum[hi] - (double)cum[lo]) / (double)(hi - lo) : 0.0;
}

static int td_marking(int s) { return s == S_START || s == S_END || s == S_FINISH; }
static int td_track(int s) { return s == S_STRAIGHT || s == S_LEFT || s == S_RIGHT; }
#endif /* TD_CVA_HELPERS */

int TD_CVA_ENTRY(const uint8_t line[TD_LINE], int8_t out[TD_STATES])
{
    float x[W], s[W], level[W], d[W], sorted[W], level_cum[W + 1];
    int rise[W], fall[W], white[W], track_white[W], dark[W];
    int dark_cum[W + 1], white_cum[W + 1], fall_cum[W + 1], rise_cum[W + 1];
#if TD_STRIPE_DARK_OWN
    int stripe_dark[W], stripe_dark_cum[W + 1];
#else
#define stripe_dark_cum dark_cum /* CVAConfig.stripe_dark_level None: the stripes' darkness is dark_level */
#endif
#if TD_MIN_TRACK_PX > 0
    int rise_ok[W], fall_ok[W];
#endif
    int i, k, narrow = 0, wide = 0, stripe_lo = W, stripe_hi = -1, has_rise = 0, has_fall = 0;
    int left_rise = W, right_fall = -1, decision, prev, crossing_ok, counts[TD_STATES], best, voted, o, stripes;
    int holding, new_marking, upgrade, centre2 = -32768, left_ok, right_ok, both, last = -1, last_rise = 0;
    float white_dn, gate;
    double centre = 0.0;
    int centre_known = 0;
    TD_MARK("in");
    /* 1. flat field and 1-2-1 smoothing (float32) */
    for (i = 0; i < W; ++i) {
        float v = (float)line[FIRST + i];
#if PUBLISHED
        if (!(v < TD_LUT_SPLIT)) v = v - TD_LUT_OFFSET;
#endif
        x[i] = v / TD_CVA_GAIN[i];
    }
    s[0] = x[0]; s[W - 1] = x[W - 1];
    for (i = 1; i < W - 1; ++i) s[i] = (0.25f * x[i - 1] + 0.5f * x[i]) + 0.25f * x[i + 1];
    for (i = 0; i < W; ++i) sorted[i] = s[i];
    white_dn = td_select(sorted, W, TD_K95);
    {
        const float norm = white_dn > 1.0f ? white_dn : 1.0f;
        for (i = 0; i < W; ++i) level[i] = s[i] / norm;
    }
    /* 2. edges: above the DN gate, or (calibrated) a fraction of the line's white if that is more */
    d[0] = 0.0f; d[W - 1] = 0.0f;
    for (i = 1; i < W - 1; ++i) d[i] = s[i + 1] - s[i - 1];
    gate = TD_EDGE_CONTRAST * white_dn;
    if (!(gate > TD_EDGE_THRESHOLD_DN)) gate = TD_EDGE_THRESHOLD_DN;
    for (i = 0; i < W; ++i) {
        int up = d[i] > gate && (i == 0 || d[i] > d[i - 1]);
        int down = d[i] < -gate && (i == 0 || d[i] < d[i - 1]);
        for (k = -2; k <= 2; ++k) {
            if (k == 0 || i + k < 0 || i + k >= W) continue;
            if (up && !(d[i] >= d[i + k])) up = 0;
            if (down && !(d[i] <= d[i + k])) down = 0;
        }
        rise[i] = up; fall[i] = down;
        has_rise |= up; has_fall |= down;
        white[i] = level[i] > TD_WHITE_LEVEL;
        track_white[i] = level[i] > TD_BOUNDARY_WHITE_LEVEL;
        dark[i] = level[i] < TD_DARK_LEVEL;
#if TD_STRIPE_DARK_OWN
        stripe_dark[i] = level[i] < TD_STRIPE_DARK_LEVEL;
#endif
    }
    dark_cum[0] = white_cum[0] = fall_cum[0] = rise_cum[0] = 0;
    level_cum[0] = 0.0f;
#if TD_STRIPE_DARK_OWN
    stripe_dark_cum[0] = 0;
    for (i = 0; i < W; ++i) stripe_dark_cum[i + 1] = stripe_dark_cum[i] + stripe_dark[i];
#endif
    for (i = 0; i < W; ++i) {
        dark_cum[i + 1] = dark_cum[i] + dark[i];
        white_cum[i + 1] = white_cum[i] + track_white[i];
        fall_cum[i + 1] = fall_cum[i] + fall[i];
        rise_cum[i + 1] = rise_cum[i] + rise[i];
        level_cum[i + 1] = level_cum[i] + level[i];
    }
    /* 4. track boundaries */
    for (i = 0; i < W; ++i) {
        int ok_m, ok_n;
#if TD_MIN_TRACK_PX > 0
        rise_ok[i] = fall_ok[i] = 0;
#endif
        if (rise[i]) {
            const int lo = td_clip(i - 2 - TD_BOUNDARY_WINDOW_PX), hi = td_clip(i - 1), lo_d = td_clip(i - 6);
            int ok = white_cum[hi] - white_cum[lo] == 0 && dark_cum[hi + 1] - dark_cum[lo_d] > 0;
            if (!ok && fall_cum[i] - fall_cum[td_clip(i - TD_THIN_LINE_PX)] > 0) {
                const double inner = td_mean(level_cum, i + 2, i + 10, &ok_m);
                const double outer = td_mean(level_cum, i - TD_THIN_LINE_PX - 9, i - TD_THIN_LINE_PX - 1, &ok_n);
                ok = ok_m && ok_n && inner > outer + TD_THIN_LINE_CONTRAST;
#if TD_BRIGHT_FLOOR_LINES
                /* (calibrated) or track white just inside it, whatever lies beyond */
                if (!ok) {
                    const double inner_white = td_mean(level_cum, i + 1, i + 4, &ok_m);
                    ok = ok_m && inner_white > TD_BOUNDARY_WHITE_LEVEL_D;
                }
#endif
            }
#if TD_MIN_TRACK_PX > 0
            rise_ok[i] = ok;
#endif
            if (ok && i < left_rise) left_rise = i;
        }
        if (fall[i]) {
            const int lo = td_clip(i + 2), hi = td_clip(i + 3 + TD_BOUNDARY_WINDOW_PX), hi_d = td_clip(i + 6);
            int ok = white_cum[hi] - white_cum[lo] == 0 && dark_cum[hi_d] - dark_cum[i] > 0;
            if (!ok && rise_cum[td_clip(i + TD_THIN_LINE_PX + 1)] - rise_cum[i + 1] > 0) {
                const double inner = td_mean(level_cum, i - 9, i - 1, &ok_m);
                const double outer = td_mean(level_cum, i + TD_THIN_LINE_PX + 2, i + TD_THIN_LINE_PX + 10, &ok_n);
                ok = ok_m && ok_n && inner > outer + TD_THIN_LINE_CONTRAST;
#if TD_BRIGHT_FLOOR_LINES
                if (!ok) {
                    const double inner_white = td_mean(level_cum, i - 3, i, &ok_m);
                    ok = ok_m && inner_white > TD_BOUNDARY_WHITE_LEVEL_D;
                }
#endif
            }
#if TD_MIN_TRACK_PX > 0
            fall_ok[i] = ok;
#endif
            if (ok && i > right_fall) right_fall = i;
        }
    }
    left_ok = left_rise < W; right_ok = right_fall >= 0;
#if TD_MIN_TRACK_PX > 0
    /* (calibrated) boundaries closer than the track is wide (or crossed): the one with less light inside goes;
       after a speck's rise and fall (rise first) the track begins at the next rise (ends at the last fall) */
    if (left_ok && right_ok && left_rise + TD_MIN_TRACK_PX > right_fall) {
        const double inner_left = (double)level_cum[W] - (double)level_cum[left_rise];
        const double inner_right = (double)level_cum[right_fall + 1];
        const int speck = left_rise < right_fall;
        if (inner_left < inner_right) {
            int before = -1;
            if (speck) for (i = 0; i < left_rise; ++i) if (fall_ok[i]) before = i;
            left_rise = W;
            if (speck && before >= 0) right_fall = before;
        } else {
            int after = W;
            if (speck) for (i = W - 1; i > right_fall; --i) if (rise_ok[i]) after = i;
            right_fall = -1;
            if (speck && after < W) left_rise = after;
        }
        left_ok = left_rise < W; right_ok = right_fall >= 0;
    }
#endif
    both = left_ok && right_ok;
    /* 4b. marking stripes: consecutive fall -> rise with dark inside and white just outside */
    for (i = 0; i < W; ++i) {
        if (!rise[i] && !fall[i]) continue;
        if (last >= 0 && !last_rise && rise[i]) {
            const int a = last, b = i, w = b - a;
            int wl = 0, wr = 0, inside = 1;
            for (k = 1; k <= TD_WHITE_MARGIN_PX; ++k) {
                if (a - k >= 0 && white[a - k]) wl = 1;
                if (b + k < W && white[b + k]) wr = 1;
            }
#if TD_STRIPES_INSIDE
            /* (calibrated) a dark run ending at a track boundary is its edge line and the floor beyond */
            inside = !(left_ok && b == left_rise) && !(right_ok && a == right_fall);
#endif
            if (wl && wr && stripe_dark_cum[b + 1] - stripe_dark_cum[a] > 0 && inside) {
                const int is_narrow = w >= TD_NARROW_MIN_PX && w <= TD_NARROW_MAX_PX;
                const int is_wide = w >= TD_WIDE_MIN_PX && w <= TD_WIDE_MAX_PX;
                narrow += is_narrow; wide += is_wide;
                if (is_narrow || is_wide) {
                    if (a < stripe_lo) stripe_lo = a;
                    if (b > stripe_hi) stripe_hi = b;
                }
            }
        }
        last = i; last_rise = rise[i];
    }
    decision = S_LOST;
    if (both) decision = S_STRAIGHT;
    if (!left_ok && right_ok) decision = S_LEFT;
    if (left_ok && !right_ok) decision = S_RIGHT;
    if (!has_rise && !has_fall && !(white_dn < TD_MIN_WHITE_DN)) decision = S_UNIFORM;
    if (narrow >= 1 && narrow <= 2 && wide == 0) decision = S_UNCLEAR;
    if (wide >= 1 && narrow <= 1) decision = S_FINISH;
    if (narrow == 3) decision = S_END;
    if (narrow == 3 && both) {
        const double offset = (double)(stripe_lo + stripe_hi) / 2.0 - (double)(left_rise + right_fall) / 2.0;
        if ((offset < 0 ? -offset : offset) > TD_END_OFFSET_PX) decision = S_UNCLEAR;
    }
    if (narrow == 3 && both && stripe_hi >= 0) {
        const int lo_l = td_clip(left_rise), hi_l = td_clip(stripe_lo);
        const int lo_r = td_clip(stripe_hi + 1), hi_r = td_clip(right_fall + 1);
        const double clean_l = (double)(white_cum[hi_l] - white_cum[lo_l]) / (double)(hi_l - lo_l > 1 ? hi_l - lo_l : 1);
        const double clean_r = (double)(white_cum[hi_r] - white_cum[lo_r]) / (double)(hi_r - lo_r > 1 ? hi_r - lo_r : 1);
        if ((clean_l > clean_r ? clean_l : clean_r) < TD_END_CLEAN_WHITE) decision = S_START;
    }
    if (narrow >= 4) decision = S_START;
    if (white_dn < TD_MIN_WHITE_DN) decision = S_LOST;
    /* the track centre (output pixels) */
    if (both) { centre = (double)(left_rise + right_fall) / 2.0 + FIRST; centre_known = 1; }
    if (!left_ok && right_ok) { centre = (double)right_fall - TD_TURN_OFFSET_PX + FIRST; centre_known = 1; }
    if (left_ok && !right_ok) { centre = (double)left_rise + TD_TURN_OFFSET_PX + FIRST; centre_known = 1; }
    if (td_marking(decision) && !both && stripe_hi >= 0) {
        centre = (double)(stripe_lo + stripe_hi) / 2.0 + FIRST; centre_known = 1;
    }
    if (centre_known) centre2 = (int)(2.0 * centre + (centre >= 0 ? 0.5 : -0.5));
    /* 5. temporal context (CVA.update) */
    prev = TD_CVA(output);
#if TD_CROSSING_AFTER_TURNS
    TD_CVA(since_straight) = td_track(prev) ? 0 : TD_CVA(since_straight) + 1;
#else
    TD_CVA(since_straight) = prev == S_STRAIGHT ? 0 : TD_CVA(since_straight) + 1;
#endif
    TD_CVA(crossing_frames) = prev == S_CROSSING ? TD_CVA(crossing_frames) + 1 : 0;
    crossing_ok = (TD_CVA(since_straight) <= TD_CROSSING_MEMORY_FRAMES || prev == S_CROSSING || prev == S_LOST)
                  && TD_CVA(crossing_frames) < TD_CROSSING_MAX_FRAMES;
    o = decision;
    if (o == S_UNIFORM) o = crossing_ok ? S_CROSSING : S_LOST;
    if (o == S_UNCLEAR) o = S_LOST;
    for (k = 0; k < VOTE - 1; ++k) TD_CVA(history)[k] = TD_CVA(history)[k + 1];
    TD_CVA(history)[VOTE - 1] = o;
    for (k = 0; k < TD_STATES; ++k) counts[k] = 0;
    for (k = 0; k < VOTE; ++k) if (TD_CVA(history)[k] >= 0) counts[TD_CVA(history)[k]] += VOTE + 1 + k;
    best = 0;
    for (k = 1; k < TD_STATES; ++k) if (counts[k] > counts[best]) best = k;
    voted = counts[best] > 0 ? best : S_LOST;
    if (td_track(o) && td_track(prev)) voted = o;
    o = voted == S_LOST ? prev : voted;
    if (o == S_CROSSING && TD_CVA(crossing_frames) >= TD_CROSSING_MAX_FRAMES) o = S_LOST;
    stripes = TD_CVA(latched) == S_FINISH ? wide >= 1 : (TD_CVA(latched) == S_START ? narrow >= 3 : narrow >= 2);
    TD_CVA(latch_missing) = stripes ? 0 : TD_CVA(latch_missing) + 1;
    holding = td_marking(TD_CVA(latched)) && TD_CVA(latch_missing) < TD_LATCH_RELEASE_FRAMES;
    new_marking = td_marking(o);
    upgrade = holding && TD_CVA(latched) == S_END && decision == S_START;
    if (upgrade) o = S_START;
    new_marking = new_marking || upgrade;
    if (holding && !new_marking) o = TD_CVA(latched);
    TD_CVA(latched) = new_marking ? o : (holding ? TD_CVA(latched) : S_LOST);
    if (new_marking) TD_CVA(latch_missing) = 0;
    TD_CVA(output) = o;
    TD_MARK("out");
    out[0] = (int8_t)(o == S_LOST ? S_STRAIGHT : o);
    out[1] = (int8_t)(centre2 & 0xFF);
    out[2] = (int8_t)((centre2 >> 8) & 0xFF);
    for (k = 3; k < TD_STATES; ++k) out[k] = 0;
    return out[0];
}
#ifdef stripe_dark_cum
#undef stripe_dark_cum
#endif
