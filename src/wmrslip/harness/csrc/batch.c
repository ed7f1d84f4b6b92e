/* Batch engine: many closed-loop runs per call, in C.
 *
 * Each run: the generated controller step (wmr.h, double or float) and the
 * generated plant step (wmr_plant.h: closed-form solution of (4) over one
 * period), on one shared reference, with its own parameters, initial pose,
 * slip schedule and noise seed. Sample k, as documented in harness/sim.py:
 *   gyro = true omega of the previous period + bias_k + noise; slip from the
 *   schedule (by time, by travelled distance, or periodic patches); the step;
 *   wheel speeds held over [t_k, t_k + Ts); the plant step.
 * Metrics are accumulated as the run goes, with the definitions of
 * harness/metrics.py (tests compare the two); the trace is optional.
 *
 * Noise is counter-based: sample k of stream j of a run depends only on
 * (seed, j, k), so run i of a sweep is the same on any worker, in any order.
 * The caller owns all memory. */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "wmr.h"
#include "wmr_ekf.h"
#include "wmr_plant.h"

enum {
    C_X, C_Y, C_THETA, C_DISTANCE, C_X_MEAS, C_Y_MEAS, C_FIX_VALID, C_FIX_AGE, C_FIX_OUTLIER,
    C_OMEGA_GYRO, C_A_L, C_A_R,
    C_OMEGA_L, C_OMEGA_R, C_V_CMD, C_OMEGA_CMD, C_E1, C_E2, C_SIN_E3, C_COS_E3,
    C_COS_THETA_HAT, C_SIN_THETA_HAT, C_A_HAT_L, C_A_HAT_R, C_PRED_ERR,
    C_V_TRUE, C_OMEGA_TRUE, C_STATUS, N_COLUMNS
};

/* Reference columns, row-major (n, 7). */
enum { R_X, R_Y, R_COS, R_SIN, R_V, R_OMEGA, R_THETA, N_REF };
enum { SLIP_TIME = 0, SLIP_DISTANCE = 1, SLIP_PATCHES = 2 };
enum { SEG_TIME, SEG_A_L, SEG_A_R, SEG_PEAK, SEG_REENTRY, SEG_STEADY_N, SEG_STEADY_SLIP,
       SEG_STEADY_WHEEL, SEG_STEADY_POS, N_SEG };
/* A block of the steady-window sums: slip, position, then per wheel its
 * first value and the sums of the deviations from it and of their squares. */
enum { B_SLIP, B_POS, B_W0L, B_S1L, B_S2L, B_W0R, B_S1R, B_S2R, N_BLOCK };
enum { STREAM_XY = 0, STREAM_GYRO = 1, STREAM_OUTLIER = 2 };
/* Fixes produced and not yet delivered (latency x rate, plus one). */
#define MAX_PENDING 64

typedef struct {
    int64_t n;                /* samples per run (the reference's length) */
    double Ts;                /* sample period of the reference grid, s */
    double settle_rel, settle_floor, estimate_band; /* metrics.SettleSpec */
    int64_t seg_capacity;     /* rows of the per-run segment table */
    int64_t heading_metrics;  /* 0: skip the heading-estimate error (an atan2 per
                               * sample, 13 % of a run; no sweep reads it) */
    int64_t block;            /* samples per block of the steady-window sums */
    int64_t steady_len;       /* samples of a steady window (the last ones of a segment) */
    int64_t steady_after;     /* samples after a segment's start before its window may begin */
} wmr_batch_config;

typedef struct {
    double X0, Y0, theta0;            /* true initial pose */
    double heading_guess;             /* observer's initial heading, rad */
    double a_hat_L0, a_hat_R0;        /* initial estimates */
    double divergence_bound;          /* m from the reference: stop beyond it */
    double xy_std, gyro_std;          /* white noise on X, Y (m) and the gyro (rad/s) */
    double gyro_bias;                 /* constant gyro bias at t = 0, rad/s */
    double gyro_bias_walk;            /* bias random walk, rad/s/sqrt(s) */
    uint64_t noise_seed;
    /* Position fixes (scenario [sensors]); all 0: a fix of every sample, on time. */
    double fix_rate;                  /* Hz; 0: every sample */
    double fix_latency;               /* s: a fix describes the pose this long before it arrives */
    double fix_phase;                 /* s: the instant the first fix describes */
    double outage_period, outage_length, outage_start; /* s; period 0: no outage */
    double outlier_share;             /* share of fixes with an outlier */
    double outlier_size;              /* m: its error, in a uniform direction */
    int32_t slip_mode;                /* SLIP_TIME, SLIP_DISTANCE, SLIP_PATCHES */
    int32_t slip_count;               /* points of this run's schedule */
    int64_t slip_first;               /* its first point in the shared arrays */
    double sand_spacing, sand_length, sand_offset, sand_a_L, sand_a_R;
    /* The estimator feeding the control law: ESTIMATOR_OBSERVER, the step's
     * own heading observer (23) and update law; or ESTIMATOR_EKF, the
     * generated EKF (wmr_ekf.h) with these settings (its wmr_ekf_params
     * without b, r, which are the step's; the initial variances of
     * wmr_ekf_init). */
    int32_t estimator;
    double ekf_q_pose, ekf_q_u, ekf_q_b, ekf_r_fix, ekf_r_gyro, ekf_gate_fix;
    double ekf_switch_variance, ekf_switch_refractory, ekf_switch_gate_gyro;
    double ekf_switch_gate_fix, ekf_switch_variance_position, ekf_switch_variance_heading;
    double ekf_switch_variance_bias, ekf_switch_bias_fix_window;
    double ekf_var_position, ekf_var_theta, ekf_var_u, ekf_var_b;
} wmr_batch_run;
enum { ESTIMATOR_OBSERVER = 0, ESTIMATOR_EKF = 1 };

typedef struct {
    int32_t stop_reason;      /* 0 completed, 1 step error, 2 diverged */
    int32_t last_status;
    int64_t samples;          /* samples completed */
    double error_norm_initial, error_norm_final, error_norm_max;
    double rms_over_run, rms_last_10pct;
    double settling_time;     /* NaN: never settled in the window */
    double settling_window_end;
    double e1_final, e2_final, e3_final, a_L_error_final, a_R_error_final;
    double wheel_peak, time_at_limit;
    double heading_initial, heading_max, heading_final, heading_rms;
    int64_t segments;         /* slip segments (may exceed seg_capacity) */
    int64_t segments_not_reentered; /* segments (the first included) whose estimates
                               * are outside their band at the segment's end */
    /* The steady windows of every segment pooled (metrics.py: "steady"). */
    int64_t steady_samples;
    double steady_slip_rms, steady_wheel_std, steady_position_rms;
    double rms_position_after_settling; /* NaN: not settled */
    /* The fix stream (harness/metrics.py: "fixes"). */
    int64_t fixes_delivered, fixes_outliers, outlier_bound_hits;
    double outage_position_max;       /* NaN: no sample in an outage after t_s */
} wmr_batch_metrics;

/* The layout, field by field (name, offsetof, sizeof), of the structs above
 * and the trace column names by their enum values: harness/batch.py and
 * harness/sim.py check their mirrors against these on load, so a field
 * reordered, retyped or renamed on one side is an error, never shifted data. */
typedef struct { const char *name; int32_t offset, size; } wmr_batch_field;
#define FIELD(T, m) { #m, (int32_t)offsetof(T, m), (int32_t)sizeof(((T *)0)->m) }
static const wmr_batch_field config_fields[] = {
    FIELD(wmr_batch_config, n),
    FIELD(wmr_batch_config, Ts),
    FIELD(wmr_batch_config, settle_rel),
    FIELD(wmr_batch_config, settle_floor),
    FIELD(wmr_batch_config, estimate_band),
    FIELD(wmr_batch_config, seg_capacity),
    FIELD(wmr_batch_config, heading_metrics),
    FIELD(wmr_batch_config, block),
    FIELD(wmr_batch_config, steady_len),
    FIELD(wmr_batch_config, steady_after),
    {NULL, 0, 0}
};
static const wmr_batch_field run_fields[] = {
    FIELD(wmr_batch_run, X0),
    FIELD(wmr_batch_run, Y0),
    FIELD(wmr_batch_run, theta0),
    FIELD(wmr_batch_run, heading_guess),
    FIELD(wmr_batch_run, a_hat_L0),
    FIELD(wmr_batch_run, a_hat_R0),
    FIELD(wmr_batch_run, divergence_bound),
    FIELD(wmr_batch_run, xy_std),
    FIELD(wmr_batch_run, gyro_std),
    FIELD(wmr_batch_run, gyro_bias),
    FIELD(wmr_batch_run, gyro_bias_walk),
    FIELD(wmr_batch_run, noise_seed),
    FIELD(wmr_batch_run, fix_rate),
    FIELD(wmr_batch_run, fix_latency),
    FIELD(wmr_batch_run, fix_phase),
    FIELD(wmr_batch_run, outage_period),
    FIELD(wmr_batch_run, outage_length),
    FIELD(wmr_batch_run, outage_start),
    FIELD(wmr_batch_run, outlier_share),
    FIELD(wmr_batch_run, outlier_size),
    FIELD(wmr_batch_run, slip_mode),
    FIELD(wmr_batch_run, slip_count),
    FIELD(wmr_batch_run, slip_first),
    FIELD(wmr_batch_run, sand_spacing),
    FIELD(wmr_batch_run, sand_length),
    FIELD(wmr_batch_run, sand_offset),
    FIELD(wmr_batch_run, sand_a_L),
    FIELD(wmr_batch_run, sand_a_R),
    FIELD(wmr_batch_run, estimator),
    FIELD(wmr_batch_run, ekf_q_pose),
    FIELD(wmr_batch_run, ekf_q_u),
    FIELD(wmr_batch_run, ekf_q_b),
    FIELD(wmr_batch_run, ekf_r_fix),
    FIELD(wmr_batch_run, ekf_r_gyro),
    FIELD(wmr_batch_run, ekf_gate_fix),
    FIELD(wmr_batch_run, ekf_switch_variance),
    FIELD(wmr_batch_run, ekf_switch_refractory),
    FIELD(wmr_batch_run, ekf_switch_gate_gyro),
    FIELD(wmr_batch_run, ekf_switch_gate_fix),
    FIELD(wmr_batch_run, ekf_switch_variance_position),
    FIELD(wmr_batch_run, ekf_switch_variance_heading),
    FIELD(wmr_batch_run, ekf_switch_variance_bias),
    FIELD(wmr_batch_run, ekf_switch_bias_fix_window),
    FIELD(wmr_batch_run, ekf_var_position),
    FIELD(wmr_batch_run, ekf_var_theta),
    FIELD(wmr_batch_run, ekf_var_u),
    FIELD(wmr_batch_run, ekf_var_b),
    {NULL, 0, 0}
};
static const wmr_batch_field metrics_fields[] = {
    FIELD(wmr_batch_metrics, stop_reason),
    FIELD(wmr_batch_metrics, last_status),
    FIELD(wmr_batch_metrics, samples),
    FIELD(wmr_batch_metrics, error_norm_initial),
    FIELD(wmr_batch_metrics, error_norm_final),
    FIELD(wmr_batch_metrics, error_norm_max),
    FIELD(wmr_batch_metrics, rms_over_run),
    FIELD(wmr_batch_metrics, rms_last_10pct),
    FIELD(wmr_batch_metrics, settling_time),
    FIELD(wmr_batch_metrics, settling_window_end),
    FIELD(wmr_batch_metrics, e1_final),
    FIELD(wmr_batch_metrics, e2_final),
    FIELD(wmr_batch_metrics, e3_final),
    FIELD(wmr_batch_metrics, a_L_error_final),
    FIELD(wmr_batch_metrics, a_R_error_final),
    FIELD(wmr_batch_metrics, wheel_peak),
    FIELD(wmr_batch_metrics, time_at_limit),
    FIELD(wmr_batch_metrics, heading_initial),
    FIELD(wmr_batch_metrics, heading_max),
    FIELD(wmr_batch_metrics, heading_final),
    FIELD(wmr_batch_metrics, heading_rms),
    FIELD(wmr_batch_metrics, segments),
    FIELD(wmr_batch_metrics, segments_not_reentered),
    FIELD(wmr_batch_metrics, steady_samples),
    FIELD(wmr_batch_metrics, steady_slip_rms),
    FIELD(wmr_batch_metrics, steady_wheel_std),
    FIELD(wmr_batch_metrics, steady_position_rms),
    FIELD(wmr_batch_metrics, rms_position_after_settling),
    FIELD(wmr_batch_metrics, fixes_delivered),
    FIELD(wmr_batch_metrics, fixes_outliers),
    FIELD(wmr_batch_metrics, outlier_bound_hits),
    FIELD(wmr_batch_metrics, outage_position_max),
    {NULL, 0, 0}
};
#undef FIELD

/* which: 0 wmr_batch_config, 1 wmr_batch_run, 2 wmr_batch_metrics; NULL-terminated. */
const wmr_batch_field *wmr_batch_layout(int32_t which)
{
    const wmr_batch_field *table = NULL;
    if (which == 0) {
        table = config_fields;
    } else if (which == 1) {
        table = run_fields;
    } else if (which == 2) {
        table = metrics_fields;
    }
    return table;
}

static const char *const column_names[N_COLUMNS] = {
    [C_X] = "X",
    [C_Y] = "Y",
    [C_THETA] = "theta",
    [C_DISTANCE] = "distance",
    [C_X_MEAS] = "X_meas",
    [C_Y_MEAS] = "Y_meas",
    [C_FIX_VALID] = "fix_valid",
    [C_FIX_AGE] = "fix_age",
    [C_FIX_OUTLIER] = "fix_outlier",
    [C_OMEGA_GYRO] = "omega_gyro",
    [C_A_L] = "a_L",
    [C_A_R] = "a_R",
    [C_OMEGA_L] = "omega_L",
    [C_OMEGA_R] = "omega_R",
    [C_V_CMD] = "v_cmd",
    [C_OMEGA_CMD] = "omega_cmd",
    [C_E1] = "e1_hat",
    [C_E2] = "e2_hat",
    [C_SIN_E3] = "sin_e3_hat",
    [C_COS_E3] = "cos_e3_hat",
    [C_COS_THETA_HAT] = "cos_theta_hat",
    [C_SIN_THETA_HAT] = "sin_theta_hat",
    [C_A_HAT_L] = "a_hat_L",
    [C_A_HAT_R] = "a_hat_R",
    [C_PRED_ERR] = "prediction_error",
    [C_V_TRUE] = "v_true",
    [C_OMEGA_TRUE] = "omega_true",
    [C_STATUS] = "status"
};

const char *wmr_batch_column(int32_t i) { return i >= 0 && i < N_COLUMNS ? column_names[i] : NULL; }

int32_t wmr_batch_columns(void) { return N_COLUMNS; }
int32_t wmr_batch_real_size(void) { return (int32_t)sizeof(wmr_real); }
int32_t wmr_batch_run_size(void) { return (int32_t)sizeof(wmr_batch_run); }
int32_t wmr_batch_metrics_size(void) { return (int32_t)sizeof(wmr_batch_metrics); }
int32_t wmr_batch_config_size(void) { return (int32_t)sizeof(wmr_batch_config); }

/* ---- counter-based noise --------------------------------------------------
 * splitmix64's output function applied to key + (k + 1) * golden: the k-th
 * output of splitmix64 seeded with key, computed without the k - 1 before it.
 * Each (seed, stream) has its own key. */
static const uint64_t GOLDEN = 0x9e3779b97f4a7c15ULL;

static uint64_t mix64(uint64_t z)
{
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    return z ^ (z >> 31);
}

static uint64_t stream_key(uint64_t seed, uint64_t stream)
{
    return mix64(seed ^ mix64((stream + 1) * GOLDEN));
}

/* Standard normal variates: Doornik's ZIGNOR ziggurat (128 layers; "An
 * Improved Ziggurat Method to Generate Normal Random Samples", 2005). Variate
 * v of a stream draws its uniforms from hash counters 64 v + 1, 64 v + 2, ...
 * so every variate has its own counters whatever happened to the others;
 * one draw suffices 99 % of the time. */
#define ZIG_C 128
#define ZIG_R 3.442619855899
#define ZIG_V 9.91256303526217e-3
static double zig_x[ZIG_C + 1], zig_r[ZIG_C];
static int zig_ready = 0;

static void zig_init(void)
{
    double f = exp(-0.5 * ZIG_R * ZIG_R);
    int i;
    if (zig_ready) return;
    zig_x[0] = ZIG_V / f; /* the bottom layer with the tail: V / f(R) */
    zig_x[1] = ZIG_R;
    zig_x[ZIG_C] = 0.0;
    for (i = 2; i < ZIG_C; ++i) {
        zig_x[i] = sqrt(-2.0 * log(ZIG_V / zig_x[i - 1] + f));
        f = exp(-0.5 * zig_x[i] * zig_x[i]);
    }
    for (i = 0; i < ZIG_C; ++i) zig_r[i] = zig_x[i + 1] / zig_x[i];
    zig_ready = 1;
}

typedef struct { uint64_t key, next; } counter;

static uint64_t draw(counter *c) { return mix64(c->key + (++c->next) * GOLDEN); }

static double uniform01(counter *c) /* in (0, 1] */
{
    return (double)((draw(c) >> 11) + 1) * (1.0 / 9007199254740992.0);
}

static double normal(uint64_t key, uint64_t v)
{
    counter c;
    int j;
    c.key = key;
    c.next = 64 * v;
    for (j = 0; j < 20; ++j) {
        uint64_t h = draw(&c);
        double u = (double)(h >> 11) * (2.0 / 9007199254740992.0) - 1.0; /* [-1, 1) */
        unsigned i = (unsigned)(h & 0x7F);
        double x, f0, f1;
        if (fabs(u) < zig_r[i]) return u * zig_x[i];
        if (i == 0) { /* the tail beyond R (Marsaglia 1964) */
            double t, y;
            do {
                t = log(uniform01(&c)) / ZIG_R;
                y = log(uniform01(&c));
            } while (-2.0 * y < t * t && c.next < 64 * v + 60);
            return u < 0.0 ? t - ZIG_R : ZIG_R - t;
        }
        x = u * zig_x[i]; /* a wedge */
        f0 = exp(-0.5 * (zig_x[i] * zig_x[i] - x * x));
        f1 = exp(-0.5 * (zig_x[i + 1] * zig_x[i + 1] - x * x));
        if (f1 + uniform01(&c) * (f0 - f1) < 1.0) return x;
    }
    return 0.0; /* 20 rejections in a row: probability below 1e-38 */
}

/* The measurement noise of one run: noise[k] = (dX, dY, gyro offset) where
 * (dX, dY) is the noise of the fix describing sample k, the gyro offset is
 * bias_k + gyro_std * n_k and bias follows the random walk bias_{k+1} =
 * bias_k + walk sqrt(Ts) w_k. Zero stds give exact zeros. */
typedef struct {
    uint64_t key_xy, key_gyro, key_outlier;
    double xy_std, gyro_std, walk_step, bias;
} noise_gen;

static void noise_start(noise_gen *g, const wmr_batch_run *r, double Ts)
{
    zig_init();
    g->key_xy = stream_key(r->noise_seed, STREAM_XY);
    g->key_gyro = stream_key(r->noise_seed, STREAM_GYRO);
    g->key_outlier = stream_key(r->noise_seed, STREAM_OUTLIER);
    g->xy_std = r->xy_std;
    g->gyro_std = r->gyro_std;
    g->walk_step = r->gyro_bias_walk * sqrt(Ts);
    g->bias = r->gyro_bias;
}

/* The white noise of the fix describing sample k: variates 2k, 2k + 1 of
 * the xy stream. */
static void fix_noise(const noise_gen *g, uint64_t k, double *dx, double *dy)
{
    *dx = g->xy_std > 0.0 ? g->xy_std * normal(g->key_xy, 2 * k) : 0.0;
    *dy = g->xy_std > 0.0 ? g->xy_std * normal(g->key_xy, 2 * k + 1) : 0.0;
}

/* Sample k of the gyro: variates 2k (white noise), 2k + 1 (bias increment). */
static void gyro_next(noise_gen *g, uint64_t k, double *dg)
{
    *dg = g->gyro_std > 0.0 ? g->bias + g->gyro_std * normal(g->key_gyro, 2 * k) : g->bias;
    if (g->walk_step > 0.0) g->bias += g->walk_step * normal(g->key_gyro, 2 * k + 1);
}

/* The error of the fix describing sample k: its noise, plus for a share of
 * the fixes an outlier of outlier_size in a uniform direction (the outlier
 * stream's hash counters 2k + 1, 2k + 2). Returns 1 for an outlier. */
static int32_t fix_error(const noise_gen *g, const wmr_batch_run *r, uint64_t k, double *dx,
                         double *dy)
{
    int32_t outlier = 0;
    fix_noise(g, k, dx, dy);
    if (r->outlier_share > 0.0) {
        counter c;
        c.key = g->key_outlier;
        c.next = 2 * k;
        if (uniform01(&c) <= r->outlier_share) {
            const double phi = 6.283185307179586 * uniform01(&c);
            *dx += r->outlier_size * cos(phi);
            *dy += r->outlier_size * sin(phi);
            outlier = 1;
        }
    }
    return outlier;
}

/* The noise arrays of one run, (n, 3) row-major: what the run loop adds, for
 * the Python loop (harness/sim.py:run_python) and the tests. */
void wmr_batch_noise(const wmr_batch_run *r, double Ts, int64_t n, double *out)
{
    noise_gen g;
    int64_t k;
    noise_start(&g, r, Ts);
    for (k = 0; k < n; ++k) {
        fix_noise(&g, (uint64_t)k, out + 3 * k, out + 3 * k + 1);
        gyro_next(&g, (uint64_t)k, out + 3 * k + 2);
    }
}

/* The error of the fix describing sample k (noise and outlier), for the
 * Python loop's fix stream (harness/sensors.py); returns the outlier flag. */
int32_t wmr_batch_fix_error(const wmr_batch_run *r, int64_t k, double *dx, double *dy)
{
    noise_gen g;
    noise_start(&g, r, 1.0);
    return fix_error(&g, r, (uint64_t)k, dx, dy);
}

/* ---- position fixes ---------------------------------------------------------
 * Fix j describes the pose at sample d_j, the first sample at or after
 * fix_phase + j / fix_rate (every sample for fix_rate 0), unless that
 * instant falls in an outage (outage_start + i outage_period, for
 * outage_length); it arrives `lag` samples later, lag the smallest whole
 * number of samples at or above fix_latency, so its age is lag Ts. The
 * step is told whether a fix arrived and its age; the position it reads
 * between fixes is the last one delivered. With every field 0 (a fix of
 * every sample, on time, no outage, no outlier) the run loop takes the
 * plain path: the fix of sample k is the pose at k plus its noise. */
typedef struct { double X, Y; int64_t arrive; int32_t outlier; } pending_fix;

typedef struct {
    double Ts, tol;
    int64_t lag, next_desc, j;
    pending_fix q[MAX_PENDING];
    int32_t head, count;
    double X, Y;              /* the last fix delivered */
} fix_stream;

static int64_t first_sample_at(double t, double Ts) { return (int64_t)ceil(t / Ts - 1e-9); }

static int32_t in_outage(const wmr_batch_run *r, double t)
{
    return r->outage_period > 0.0 && t >= r->outage_start
           && fmod(t - r->outage_start, r->outage_period) < r->outage_length;
}

static int64_t fix_desc(const wmr_batch_run *r, const fix_stream *f, int64_t j)
{
    return r->fix_rate > 0.0 ? first_sample_at(r->fix_phase + (double)j / r->fix_rate, f->Ts)
                             : first_sample_at(r->fix_phase, f->Ts) + j;
}

static void fixes_start(fix_stream *f, const wmr_batch_run *r, double Ts)
{
    f->Ts = Ts;
    f->lag = first_sample_at(r->fix_latency, Ts);
    f->j = 0;
    f->next_desc = fix_desc(r, f, 0);
    f->head = f->count = 0;
    f->X = r->X0;             /* read before the first fix only: the start */
    f->Y = r->Y0;
}

/* Sample k: produce the fix describing it (the true pose + its error), then
 * deliver the one arriving now. Returns 1 if one arrived (*outlier: it
 * carries an outlier). */
static int32_t fixes_next(fix_stream *f, const wmr_batch_run *r, const noise_gen *g, int64_t k,
                          double X, double Y, int32_t *outlier)
{
    int32_t arrived = 0;
    *outlier = 0;
    if (k == f->next_desc) {
        if (!in_outage(r, (double)k * f->Ts) && f->count < MAX_PENDING) {
            pending_fix *p = &f->q[(f->head + f->count) % MAX_PENDING];
            double dx, dy;
            p->outlier = fix_error(g, r, (uint64_t)k, &dx, &dy);
            p->X = X + dx;
            p->Y = Y + dy;
            p->arrive = k + f->lag;
            f->count++;
        }
        f->j++;
        f->next_desc = fix_desc(r, f, f->j);
    }
    if (f->count > 0 && f->q[f->head].arrive == k) {
        const pending_fix *p = &f->q[f->head];
        f->X = p->X;
        f->Y = p->Y;
        *outlier = p->outlier;
        f->head = (f->head + 1) % MAX_PENDING;
        f->count--;
        arrived = 1;
    }
    return arrived;
}

/* ---- slip ---------------------------------------------------------------- */
typedef struct {
    const double *at, *aL, *aR; /* this run's schedule points */
    int32_t count, next;        /* next: first point not applied yet */
    double a_L, a_R;
} slip_sched;

/* Apply every point whose time (or distance) is reached. A time switch at
 * t_s applies from the first sample at or after t_s, with the tolerance
 * 1e-9 Ts of scenario.slip_arrays for the floating-point grid. */
static void slip_advance(slip_sched *s, double where)
{
    while (s->next < s->count && s->at[s->next] <= where) {
        s->a_L = s->aL[s->next];
        s->a_R = s->aR[s->next];
        s->next++;
    }
}

static void patches(const wmr_batch_run *r, double distance, double *aL, double *aR)
{
    double d = distance - r->sand_offset;
    int on = d >= 0.0 && fmod(d, r->sand_spacing) < r->sand_length;
    *aL = on ? r->sand_a_L : 1.0;
    *aR = on ? r->sand_a_R : 1.0;
}

/* ---- metrics (harness/metrics.py) ----------------------------------------- */
/* max without libm's call (fmax is not inlined at -O2); NaN-free arguments. */
static double max2(double a, double b) { return a > b ? a : b; }

/* To (-pi, pi], as metrics.wrap = atan2(sin a, cos a), which is a itself
 * there (up to its rounding): the trigonometry only runs outside. */
static double wrap(double a)
{
    const double pi = 3.141592653589793, two_pi = 6.283185307179586;
    if (a <= pi && a > -pi) {
        return a;
    }
    /* Whole turns off first (the true heading grows by a turn every 25 s
     * on the circle): one rounding of a, ~1e-15 rad, instead of a sin,
     * cos and atan2 on every sample; atan2 settles the last half-turn. */
    a -= two_pi * nearbyint(a / two_pi);
    return (a <= pi && a > -pi) ? a : atan2(sin(a), cos(a));
}

typedef struct {
    double *seg;              /* this run's segment table (seg_capacity, N_SEG) */
    int64_t cap, nseg, not_reentered;
    int64_t seg_start, seg_last_out;
    double seg_peak;
    double band;              /* settling band, from ||e||(0) */
    int64_t first_switch;     /* -1 until the first switch */
    int64_t settle_last_out;
    double sum_en2, sum_he2, en_max, he_max;
    int64_t limited, fixes;
    double wheel_peak;
    double prev_aL, prev_aR;
    /* steady-window sums, by blocks of `B` samples (harness/metrics.py) */
    double *blocks;           /* (nblk, N_BLOCK) of the blocks completed */
    int64_t B, nblk, in_block;
    double cur[N_BLOCK];      /* the block in progress */
    double inv_aL, inv_aR;    /* 1/a of the segment: the relative slip errors */
    int64_t steady_len, steady_after;
    double st_n, st_slip, st_pos, st_m2L, st_m2R; /* every steady window pooled */
} metrics_acc;

/* Sums over the samples [from, to) (from a multiple of B, to the current
 * sample at most): whole blocks, then the block in progress. The wheels'
 * variances combine the blocks' (count, mean, M2) (Chan, Golub, LeVeque),
 * the means kept relative to the window's first value: a steady wheel's
 * spread is 1e-5 of its speed, which the means' rounding would swamp. */
typedef struct { double n, slip, pos, meanL, m2L, meanR, m2R; } window_sums;

static void combine(double *n, double *mean, double *m2, double nb, double w0, double s1,
                    double s2)
{
    double mb = w0 + s1 / nb, m2b = s2 - s1 * s1 / nb, tot = *n + nb, d = mb - *mean;
    *m2 += m2b + d * d * *n * nb / tot;
    *mean += d * nb / tot;
    *n = tot;
}

static window_sums window(const metrics_acc *m, int64_t from, int64_t to)
{
    window_sums w;
    double nL = 0.0, nR = 0.0, refL, refR;
    int64_t j, last = to / m->B;
    const double *first = from / m->B < last ? m->blocks + (from / m->B) * N_BLOCK : m->cur;
    memset(&w, 0, sizeof w);
    refL = first[B_W0L];
    refR = first[B_W0R];
    for (j = from / m->B; j < last; ++j) {
        const double *b = m->blocks + j * N_BLOCK;
        w.slip += b[B_SLIP];
        w.pos += b[B_POS];
        combine(&nL, &w.meanL, &w.m2L, (double)m->B, b[B_W0L] - refL, b[B_S1L], b[B_S2L]);
        combine(&nR, &w.meanR, &w.m2R, (double)m->B, b[B_W0R] - refR, b[B_S1R], b[B_S2R]);
    }
    if (to % m->B != 0) { /* the samples of the block in progress, which end at `to` */
        const double nb = (double)(to % m->B);
        w.slip += m->cur[B_SLIP];
        w.pos += m->cur[B_POS];
        combine(&nL, &w.meanL, &w.m2L, nb, m->cur[B_W0L] - refL, m->cur[B_S1L],
                m->cur[B_S2L]);
        combine(&nR, &w.meanR, &w.m2R, nb, m->cur[B_W0R] - refR, m->cur[B_S1R],
                m->cur[B_S2R]);
    }
    w.n = nL;
    return w;
}

/* The steady window of the segment [start, end): its last steady_len
 * samples, none within steady_after of its start, from a block boundary. */
static int64_t steady_from(const metrics_acc *m, int64_t start, int64_t end)
{
    int64_t from = start + m->steady_after;
    if (end - m->steady_len > from) from = end - m->steady_len;
    return (from + m->B - 1) / m->B * m->B;
}

static void seg_close(metrics_acc *m, int64_t end, double Ts)
{
    const int64_t from = steady_from(m, m->seg_start, end);
    window_sums w;
    memset(&w, 0, sizeof w);
    if (from < end) {
        w = window(m, from, end);
        m->st_n += w.n;
        m->st_slip += w.slip;
        m->st_pos += w.pos;
        m->st_m2L += w.m2L;
        m->st_m2R += w.m2R;
    }
    /* outside the band at the segment's last sample: never re-entered */
    if (m->seg_last_out >= 0 && m->seg_last_out + 1 >= end) m->not_reentered++;
    if (m->nseg < m->cap) {
        double *row = m->seg + m->nseg * N_SEG;
        double t0 = (double)m->seg_start * Ts;
        row[SEG_PEAK] = m->seg_peak;
        if (m->seg_last_out < 0) row[SEG_REENTRY] = 0.0;
        else if (m->seg_last_out + 1 < end)
            row[SEG_REENTRY] = (double)(m->seg_last_out + 1) * Ts - t0;
        else row[SEG_REENTRY] = NAN;
        row[SEG_STEADY_N] = w.n;
        if (w.n > 0.0) {
            row[SEG_STEADY_SLIP] = sqrt(w.slip / (2.0 * w.n));
            row[SEG_STEADY_WHEEL] = sqrt(max2(w.m2L, w.m2R) / w.n);
            row[SEG_STEADY_POS] = sqrt(w.pos / w.n);
        } else {
            row[SEG_STEADY_SLIP] = row[SEG_STEADY_WHEEL] = row[SEG_STEADY_POS] = NAN;
        }
    }
    m->nseg++;
}

static void seg_open(metrics_acc *m, int64_t k, double Ts, double aL, double aR)
{
    if (m->nseg < m->cap) {
        double *row = m->seg + m->nseg * N_SEG;
        row[SEG_TIME] = (double)k * Ts;
        row[SEG_A_L] = aL;
        row[SEG_A_R] = aR;
    }
    m->seg_start = k;
    m->seg_last_out = -1;
    m->seg_peak = -INFINITY;
    m->inv_aL = 1.0 / aL;
    m->inv_aR = 1.0 / aR;
}

/* Sample k's contribution to the block in progress (d2: its squared
 * distance to the reference); a full block is stored. */
static void block_add(metrics_acc *m, double eL, double eR, double d2, double wL, double wR)
{
    double dL, dR;
    if (m->in_block == 0) {
        m->cur[B_W0L] = wL;
        m->cur[B_W0R] = wR;
    }
    dL = wL - m->cur[B_W0L];
    dR = wR - m->cur[B_W0R];
    m->cur[B_SLIP] += eL * eL + eR * eR;
    m->cur[B_POS] += d2;
    m->cur[B_S1L] += dL;
    m->cur[B_S2L] += dL * dL;
    m->cur[B_S1R] += dR;
    m->cur[B_S2R] += dR * dR;
    if (++m->in_block == m->B) {
        memcpy(m->blocks + m->nblk * N_BLOCK, m->cur, sizeof m->cur);
        memset(m->cur, 0, sizeof m->cur);
        m->nblk++;
        m->in_block = 0;
    }
}

/* The fix stream's metrics (harness/metrics.py "fixes"). Outlier episodes:
 * the samples within 1 s after an outlier fix's arrival (overlapping ones
 * merged); an episode is a bound hit if a wheel's estimate, strictly inside
 * (a_min, a_max) at the episode's first sample, sits at a_min or a_max, more
 * than the band from its true value, at a later sample before that wheel's
 * true slip changes (an estimate already at a bound, or one a slip switch
 * moved, was not driven there by the outlier). Outages: each outage's
 * largest distance to the reference; the run's is the largest over outages
 * beginning at or after t_s. */
typedef struct {
    int64_t outliers, hits, window, armed_until;
    int32_t armed, hit, free[2];  /* free: the wheel still counts in this episode */
    double a_start[2];            /* the true slip at the episode's first sample */
    double a_min, a_max, band, Ts;
    double *outage;           /* (start sample, largest distance^2) per outage */
    int64_t n_outage, last_in;
} sensor_acc;

static void sensor_start(sensor_acc *a, const wmr_batch_config *c, const wmr_params *p,
                         double *outage)
{
    memset(a, 0, sizeof *a);
    a->window = (int64_t)floor(1.0 / c->Ts + 0.5);
    a->a_min = (double)p->a_min;
    a->a_max = (double)p->a_max;
    a->band = c->estimate_band;
    a->Ts = c->Ts;
    a->outage = outage;
    a->last_in = -2;
}

static int32_t at_wrong_bound(const sensor_acc *a, double ah, double at)
{
    return (ah <= a->a_min && at > a->a_min * (1.0 + a->band))
           || (ah >= a->a_max && at < a->a_max * (1.0 - a->band));
}

/* One wheel at sample k of an armed episode (first: the episode's first sample). */
static void sensor_wheel(sensor_acc *a, int w, int32_t first, double ah, double at)
{
    if (first) {
        a->free[w] = ah > a->a_min && ah < a->a_max;
        a->a_start[w] = at;
    } else if (a->free[w] && at != a->a_start[w]) {
        a->free[w] = 0;
    } else if (a->free[w] && at_wrong_bound(a, ah, at)) {
        a->hit = 1;
    }
}

/* Sample k: the estimates it used (ahL, ahR), the true slip, its squared
 * distance to the reference d2, whether a fix arrived and was an outlier. */
static void sensor_add(sensor_acc *a, const wmr_batch_run *r, int64_t k, int32_t valid,
                       int32_t outlier, double ahL, double ahR, double aL, double aR, double d2)
{
    int32_t first = 0;
    if (a->armed && k > a->armed_until) {
        a->hits += a->hit;
        a->armed = 0;
    }
    if (valid && outlier) {
        a->outliers++;
        if (!a->armed) {
            a->armed = 1;
            a->hit = 0;
            first = 1;
        }
        a->armed_until = k + a->window;
    }
    if (a->armed) {
        sensor_wheel(a, 0, first, ahL, aL);
        sensor_wheel(a, 1, first, ahR, aR);
    }
    if (r->outage_period > 0.0 && in_outage(r, (double)k * a->Ts)) {
        if (a->last_in != k - 1) { /* a new outage */
            a->outage[2 * a->n_outage] = (double)k;
            a->outage[2 * a->n_outage + 1] = d2;
            a->n_outage++;
        } else {
            a->outage[2 * a->n_outage - 1] = max2(a->outage[2 * a->n_outage - 1], d2);
        }
        a->last_in = k;
    }
}

/* settled: the first sample of the settled run (t_s / Ts), -1 if it never settled. */
static void sensor_end(sensor_acc *a, wmr_batch_metrics *res, int64_t settled)
{
    double worst = -1.0;
    int64_t i;
    if (a->armed) a->hits += a->hit;
    for (i = 0; i < a->n_outage && settled >= 0; ++i) {
        if (a->outage[2 * i] >= (double)settled) worst = max2(worst, a->outage[2 * i + 1]);
    }
    res->fixes_outliers = a->outliers;
    res->outlier_bound_hits = a->hits;
    res->outage_position_max = worst >= 0.0 ? sqrt(worst) : (double)NAN;
}

/* ---- one run --------------------------------------------------------------- */
/* The controller: the only lines that call the generated steps' APIs.
 * wmr_configure or wmr_ekf_configure refusing the parameters is reported as
 * status BATCH_ERR_PARAMS (the Python side validates them first).
 *
 * With the EKF (certainty equivalence): each sample the EKF runs first
 * (predict over the period just ended with the wheel speeds applied over
 * it, the gyro update, the fix update when one arrived, late by its age);
 * then wmr_init places the step's state at the EKF's estimates (the
 * observer (23) at the EKF's position returns the EKF's heading; the slip
 * estimates are 1/u_k, projected onto [a_min, a_max] as (20)'s projection
 * would) and wmr_step runs on the EKF's position as an on-time fix. The
 * step's commands, (8), (10), (15) and the wheel limit, then read only
 * the EKF's estimates; the updates the step computes for its own observer
 * and law are overwritten at the next sample. */
#define BATCH_ERR_PARAMS (-1)

typedef struct {
    wmr_config cfg;
    wmr_state s;
    int32_t ekf;              /* 0: the step's own estimator */
    wmr_ekf_config ecfg;
    wmr_ekf_state es;
    double a_min, a_max;
    double omega_L, omega_R;  /* applied over the period just ended */
} controller;

static double clamp(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }

static int32_t controller_init(const wmr_params *p, const wmr_batch_run *r, controller *c)
{
    wmr_ekf_params ep;
    int32_t status;
    if (wmr_configure(p, &c->cfg) != 0) return BATCH_ERR_PARAMS;
    status = wmr_init(&c->cfg, (wmr_real)r->X0, (wmr_real)r->Y0, (wmr_real)r->heading_guess,
                      (wmr_real)r->a_hat_L0, (wmr_real)r->a_hat_R0, &c->s);
    c->ekf = r->estimator == ESTIMATOR_EKF;
    c->omega_L = c->omega_R = 0.0; /* at rest before t = 0 */
    if (!c->ekf || status < 0) return status;
    c->a_min = (double)p->a_min;
    c->a_max = (double)p->a_max;
    ep.b = (wmr_ekf_real)p->b;
    ep.r = (wmr_ekf_real)p->r;
    ep.q_pose = (wmr_ekf_real)r->ekf_q_pose;
    ep.q_u = (wmr_ekf_real)r->ekf_q_u;
    ep.q_b = (wmr_ekf_real)r->ekf_q_b;
    ep.r_fix = (wmr_ekf_real)r->ekf_r_fix;
    ep.r_gyro = (wmr_ekf_real)r->ekf_r_gyro;
    ep.gate_fix = (wmr_ekf_real)r->ekf_gate_fix;
    ep.switch_variance = (wmr_ekf_real)r->ekf_switch_variance;
    ep.switch_refractory = (wmr_ekf_real)r->ekf_switch_refractory;
    ep.switch_gate_gyro = (wmr_ekf_real)r->ekf_switch_gate_gyro;
    ep.switch_gate_fix = (wmr_ekf_real)r->ekf_switch_gate_fix;
    ep.switch_variance_position = (wmr_ekf_real)r->ekf_switch_variance_position;
    ep.switch_variance_heading = (wmr_ekf_real)r->ekf_switch_variance_heading;
    ep.switch_variance_bias = (wmr_ekf_real)r->ekf_switch_variance_bias;
    ep.switch_bias_fix_window = (wmr_ekf_real)r->ekf_switch_bias_fix_window;
    if (wmr_ekf_configure(&ep, &c->ecfg) != 0) return BATCH_ERR_PARAMS;
    status = wmr_ekf_init((wmr_ekf_real)r->X0, (wmr_ekf_real)r->Y0,
                          (wmr_ekf_real)r->heading_guess, (wmr_ekf_real)r->ekf_var_position,
                          (wmr_ekf_real)r->ekf_var_theta, (wmr_ekf_real)r->ekf_var_u,
                          (wmr_ekf_real)r->ekf_var_b, &c->es);
    c->es.u_L = (wmr_ekf_real)(1.0 / r->a_hat_L0);
    c->es.u_R = (wmr_ekf_real)(1.0 / r->a_hat_R0);
    return status;
}

static int32_t controller_step(controller *c, int64_t k, double Ts, wmr_inputs *in,
                               wmr_outputs *out)
{
    wmr_ekf_inputs ein;
    wmr_ekf_outputs eout;
    int32_t status;
    if (c->ekf) {
        ein.omega_L = (wmr_ekf_real)c->omega_L;
        ein.omega_R = (wmr_ekf_real)c->omega_R;
        ein.h = (wmr_ekf_real)(k > 0 ? Ts : 0.0);
        ein.omega_gyro = (wmr_ekf_real)in->omega_gyro;
        ein.X_fix = (wmr_ekf_real)in->X;
        ein.Y_fix = (wmr_ekf_real)in->Y;
        ein.fix_age = (wmr_ekf_real)in->fix_age;
        ein.fix_valid = in->fix_valid != 0;
        status = wmr_ekf_step(&c->ecfg, &ein, &c->es, &eout);
        if (status < 0) return status;
        status = wmr_init(&c->cfg, (wmr_real)c->es.X, (wmr_real)c->es.Y, (wmr_real)c->es.theta,
                          (wmr_real)clamp(1.0 / (double)c->es.u_L, c->a_min, c->a_max),
                          (wmr_real)clamp(1.0 / (double)c->es.u_R, c->a_min, c->a_max), &c->s);
        if (status < 0) return status;
        in->X = (wmr_real)c->es.X;
        in->Y = (wmr_real)c->es.Y;
        in->fix_valid = 1;
        in->fix_age = 0;
    }
    status = wmr_step(&c->cfg, in, &c->s, out);
    c->omega_L = (double)out->omega_L;
    c->omega_R = (double)out->omega_R;
    return status;
}

static void run_one(const wmr_batch_config *c, const wmr_params *p, const wmr_batch_run *r,
                    const double *ref, const double *slip_at, const double *slip_aL,
                    const double *slip_aR, wmr_batch_metrics *res, double *seg,
                    double *trace, double *scratch)
{
    const double Ts = c->Ts, tol = 1e-9 * c->Ts;
    wmr_plant_params pp;
    wmr_plant_state x;
    controller ctl;
    noise_gen g;
    slip_sched sl;
    metrics_acc m;
    double omega_true_prev = 0.0; /* the robot is at rest before t = 0 */
    double e1, e2, e3 = 0.0, en = 0.0, he = 0.0, aL = 1.0, aR = 1.0;
    double ahL = 0.0, ahR = 0.0, last_dX = 0.0, last_dY = 0.0, last_theta = 0.0;
    const double bound_sq = r->divergence_bound * r->divergence_bound;
    /* a fix of every sample, on time, without outage or outlier: the plain path */
    const int32_t sensors = r->fix_rate > 0.0 || r->fix_latency > 0.0 || r->fix_phase > 0.0
                            || r->outage_period > 0.0 || r->outlier_share > 0.0;
    fix_stream fs;
    sensor_acc sa;
    int64_t k, n_done;
    int32_t status, reason = 0;

    pp.b = (double)p->b;
    pp.r = (double)p->r;
    pp.h = (double)p->Ts;
    x.X = r->X0; x.Y = r->Y0; x.theta = r->theta0; x.distance = 0.0;
    noise_start(&g, r, Ts);
    sl.at = slip_at + r->slip_first;
    sl.aL = slip_aL + r->slip_first;
    sl.aR = slip_aR + r->slip_first;
    sl.count = r->slip_count;
    sl.next = 0;
    sl.a_L = 1.0;
    sl.a_R = 1.0;
    memset(&m, 0, sizeof m);
    m.seg = seg;
    m.cap = c->seg_capacity;
    m.first_switch = -1;
    m.settle_last_out = -1;
    m.en_max = -INFINITY;
    m.he_max = -INFINITY;
    m.blocks = scratch + c->n;
    m.B = c->block;
    m.steady_len = c->steady_len;
    m.steady_after = c->steady_after;
    fixes_start(&fs, r, Ts);
    sensor_start(&sa, c, p, scratch + c->n + (c->n / c->block + 1) * N_BLOCK);

    status = controller_init(p, r, &ctl);
    for (k = 0; k < c->n && status >= 0; ++k) {
        const double *rk = ref + k * N_REF;
        double dx, dy, dg, gyro, ch, sh, fx, fy, age = 0.0;
        double dX = rk[R_X] - x.X, dY = rk[R_Y] - x.Y;
        int32_t valid = 1, outlier = 0;
        wmr_inputs in;
        wmr_outputs out;
        wmr_plant_inputs pin;
        wmr_plant_outputs pout;

        /* distance to the reference beyond the bound (or NaN): diverged */
        if (!(dX * dX + dY * dY <= bound_sq)) {
            reason = 2;
            break;
        }
        gyro_next(&g, (uint64_t)k, &dg);
        gyro = omega_true_prev + dg;
        if (!sensors) {
            fix_noise(&g, (uint64_t)k, &dx, &dy);
            fx = x.X + dx;
            fy = x.Y + dy;
        } else {
            valid = fixes_next(&fs, r, &g, k, x.X, x.Y, &outlier);
            fx = fs.X;
            fy = fs.Y;
            age = valid ? (double)fs.lag * Ts : 0.0;
        }
        if (r->slip_mode == SLIP_TIME) {
            slip_advance(&sl, (double)k * Ts + tol);
            aL = sl.a_L; aR = sl.a_R;
        } else if (r->slip_mode == SLIP_DISTANCE) {
            slip_advance(&sl, x.distance);
            aL = sl.a_L; aR = sl.a_R;
        } else {
            patches(r, x.distance, &aL, &aR);
        }

        in.X = (wmr_real)fx;
        in.Y = (wmr_real)fy;
        in.fix_valid = (wmr_real)valid;
        in.fix_age = (wmr_real)age;
        in.x_ref = (wmr_real)rk[R_X];
        in.y_ref = (wmr_real)rk[R_Y];
        in.cos_theta_ref = (wmr_real)rk[R_COS];
        in.sin_theta_ref = (wmr_real)rk[R_SIN];
        in.v_ref = (wmr_real)rk[R_V];
        in.omega_ref = (wmr_real)rk[R_OMEGA];
        in.omega_gyro = (wmr_real)gyro;
        status = controller_step(&ctl, k, Ts, &in, &out);

        if (trace != NULL) {
            double *row = trace + k * N_COLUMNS;
            row[C_X] = x.X; row[C_Y] = x.Y; row[C_THETA] = x.theta;
            row[C_DISTANCE] = x.distance;
            row[C_X_MEAS] = (double)(wmr_real)fx; row[C_Y_MEAS] = (double)(wmr_real)fy;
            row[C_FIX_VALID] = (double)valid; row[C_FIX_AGE] = age;
            row[C_FIX_OUTLIER] = (double)outlier;
            row[C_OMEGA_GYRO] = (double)in.omega_gyro; row[C_A_L] = aL; row[C_A_R] = aR;
            row[C_OMEGA_L] = (double)out.omega_L; row[C_OMEGA_R] = (double)out.omega_R;
            row[C_V_CMD] = (double)out.v; row[C_OMEGA_CMD] = (double)out.omega;
            row[C_E1] = (double)out.e1; row[C_E2] = (double)out.e2;
            row[C_SIN_E3] = (double)out.sin_e3; row[C_COS_E3] = (double)out.cos_e3;
            row[C_COS_THETA_HAT] = (double)out.cos_theta_hat;
            row[C_SIN_THETA_HAT] = (double)out.sin_theta_hat;
            row[C_A_HAT_L] = (double)out.a_hat_L; row[C_A_HAT_R] = (double)out.a_hat_R;
            row[C_PRED_ERR] = (double)out.prediction_error;
            row[C_STATUS] = (double)status;
            row[C_V_TRUE] = 0.0; row[C_OMEGA_TRUE] = 0.0;
        }
        if (status < 0) {
            reason = 1;
            break;
        }

        /* Metrics of sample k: (8) with the TRUE pose, ||e||, the heading-
         * estimate error, the wheels, the slip segments. e1^2 + e2^2 is the
         * squared distance to the reference ((8) rotates it), so ||e|| needs
         * no trigonometry; e1, e2 themselves are computed for the last
         * sample only. */
        e3 = wrap(rk[R_THETA] - x.theta);
        en = sqrt((dX * dX + dY * dY + e3 * e3) / 3.0);
        last_dX = dX;
        last_dY = dY;
        last_theta = x.theta;
        if (c->heading_metrics) {
            ch = (double)out.cos_theta_hat;
            sh = (double)out.sin_theta_hat;
            he = fabs(wrap(atan2(sh, ch) - x.theta));
            m.he_max = max2(m.he_max, he);
            m.sum_he2 += he * he;
        }
        ahL = (double)out.a_hat_L;
        ahR = (double)out.a_hat_R;
        if (k == 0) {
            res->error_norm_initial = en;
            res->heading_initial = c->heading_metrics ? he : (double)NAN;
            m.band = max2(c->settle_rel * en, c->settle_floor);
            seg_open(&m, 0, Ts, aL, aR);
        } else if (aL != m.prev_aL || aR != m.prev_aR) {
            seg_close(&m, k, Ts);
            seg_open(&m, k, Ts, aL, aR);
            if (m.first_switch < 0) m.first_switch = k;
        }
        m.prev_aL = aL;
        m.prev_aR = aR;
        if (m.first_switch < 0 && !(en <= m.band)) m.settle_last_out = k;
        if (!(fabs(ahL - aL) <= c->estimate_band * fabs(aL)
              && fabs(ahR - aR) <= c->estimate_band * fabs(aR))) m.seg_last_out = k;
        m.seg_peak = max2(m.seg_peak, en);
        m.en_max = max2(m.en_max, en);
        scratch[k] = en * en;
        m.sum_en2 += en * en;
        m.wheel_peak = max2(m.wheel_peak, max2(fabs((double)out.omega_L),
                                               fabs((double)out.omega_R)));
        block_add(&m, (ahL - aL) * m.inv_aL, (ahR - aR) * m.inv_aR, dX * dX + dY * dY,
                  (double)out.omega_L, (double)out.omega_R);
        if (status & WMR_FLAG_LIMITED) m.limited++;
        m.fixes += valid;
        if (sensors) sensor_add(&sa, r, k, valid, outlier, ahL, ahR, aL, aR, dX * dX + dY * dY);

        /* Zero-order hold: the wheel speeds act over [t_k, t_k + Ts). */
        pin.omega_L = (double)out.omega_L;
        pin.omega_R = (double)out.omega_R;
        pin.a_L = aL;
        pin.a_R = aR;
        wmr_plant_step(&pp, &pin, &x, &pout);
        omega_true_prev = pout.omega;
        if (trace != NULL) {
            trace[k * N_COLUMNS + C_V_TRUE] = pout.v;
            trace[k * N_COLUMNS + C_OMEGA_TRUE] = pout.omega;
        }
    }
    if (status < 0 && reason == 0) { reason = 1; k = 0; } /* controller_init failed */
    n_done = k;
    res->stop_reason = reason;
    res->last_status = status;
    res->samples = n_done;
    if (n_done == 0) {
        res->segments = 0;
        res->steady_slip_rms = res->steady_wheel_std = res->steady_position_rms = (double)NAN;
        res->rms_position_after_settling = res->outage_position_max = (double)NAN;
        return;
    }
    seg_close(&m, n_done, Ts);
    {
        /* tail: t >= t[-1] - 0.1 (t[-1] - t[0]), the last 10 % of the run */
        double t_last = (double)(n_done - 1) * Ts, from = t_last - 0.1 * (t_last - 0.0);
        double tail = 0.0;
        int64_t j, count = 0;
        for (j = n_done - 1; j >= 0 && (double)j * Ts >= from; --j) {
            tail += scratch[j];
            count++;
        }
        res->rms_last_10pct = sqrt(tail / (double)count);
    }
    res->error_norm_final = en;
    res->error_norm_max = m.en_max;
    res->rms_over_run = sqrt(m.sum_en2 / (double)n_done);
    {
        int64_t wlen = m.first_switch >= 0 ? m.first_switch : n_done;
        if (m.settle_last_out < 0) res->settling_time = 0.0;
        else if (m.settle_last_out + 1 < wlen)
            res->settling_time = (double)(m.settle_last_out + 1) * Ts;
        else res->settling_time = NAN;
        res->settling_window_end = (double)(m.first_switch >= 0 ? m.first_switch
                                                                : n_done - 1) * Ts;
        /* the position error from the first block boundary at or after t_s */
        if (isnan(res->settling_time)) {
            res->rms_position_after_settling = (double)NAN;
        } else {
            int64_t from = (m.settle_last_out + 1 + m.B - 1) / m.B * m.B;
            window_sums w = window(&m, from, n_done);
            res->rms_position_after_settling = w.n > 0.0 ? sqrt(w.pos / w.n) : (double)NAN;
        }
    }
    e1 = cos(last_theta) * last_dX + sin(last_theta) * last_dY;
    e2 = -sin(last_theta) * last_dX + cos(last_theta) * last_dY;
    res->e1_final = e1;
    res->e2_final = e2;
    res->e3_final = e3;
    res->a_L_error_final = ahL - aL;
    res->a_R_error_final = ahR - aR;
    res->wheel_peak = m.wheel_peak;
    res->time_at_limit = (double)m.limited * Ts;
    if (c->heading_metrics) {
        res->heading_max = m.he_max;
        res->heading_final = he;
        res->heading_rms = sqrt(m.sum_he2 / (double)n_done);
    } else {
        res->heading_max = res->heading_final = res->heading_rms = (double)NAN;
    }
    res->segments = m.nseg;
    res->segments_not_reentered = m.not_reentered;
    res->fixes_delivered = m.fixes;
    sensor_end(&sa, res, isnan(res->settling_time) ? -1 : m.settle_last_out + 1);
    res->steady_samples = (int64_t)m.st_n;
    if (m.st_n > 0.0) {
        res->steady_slip_rms = sqrt(m.st_slip / (2.0 * m.st_n));
        res->steady_wheel_std = sqrt(max2(m.st_m2L, m.st_m2R) / m.st_n);
        res->steady_position_rms = sqrt(m.st_pos / m.st_n);
    } else {
        res->steady_slip_rms = res->steady_wheel_std = res->steady_position_rms = (double)NAN;
    }
}

/* Runs [0, count) of a batch. params[i], runs[i] describe run i; its metrics
 * go to metrics[i], its segments to seg + i * seg_capacity * N_SEG; trace,
 * if not NULL, holds (count, n, N_COLUMNS); scratch holds
 * wmr_batch_scratch(c) doubles. */
int64_t wmr_batch_scratch(const wmr_batch_config *c)
{
    return c->n + (c->n / c->block + 1) * N_BLOCK + c->n + 2;
}

void wmr_batch(const wmr_batch_config *c, int64_t count, const wmr_params *params,
               const wmr_batch_run *runs, const double *ref, const double *slip_at,
               const double *slip_aL, const double *slip_aR, wmr_batch_metrics *metrics,
               double *seg, double *trace, double *scratch)
{
    int64_t i;
    for (i = 0; i < count; ++i) {
        memset(&metrics[i], 0, sizeof metrics[i]);
        run_one(c, &params[i], &runs[i], ref, slip_at, slip_aL, slip_aR, &metrics[i],
                seg + i * c->seg_capacity * N_SEG,
                trace != NULL ? trace + i * c->n * N_COLUMNS : NULL, scratch);
    }
}
