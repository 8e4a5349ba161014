/* firmware_c: the controller node of firmware_py (native profile) in C99, bit for bit.
 *
 * Names follow firmware_py: fw_config_t is config.FirmwareConfig (the same fields, the
 * same defaults from fw_config_default(), ref_end as an integer FW_REF_END_*), fw_node_t is
 * controller.Firmware, fw_node_on_frame/fw_node_on_timer are Firmware.on_frame/on_timer
 * (the frames they return go out through fw_hal_send, in the same order),
 * fw_node_trace_row is Firmware.trace_row, fw_node_counters the counters Firmware keeps.
 *
 * No heap: the caller allocates fw_node_t (statically on an MCU). The .flut artifact is
 * read in place: the bytes given to fw_node_init must stay valid and unchanged for the
 * node's life (flash on an MCU, `lut-gen export-c`; a file's bytes on the host).
 *
 * By design different from firmware_py (each says why where it is done):
 * - time is a uint64_t of microseconds (Python: an unbounded int); differences are taken
 *   as int64_t, as Python's subtraction would give them;
 * - counters are uint32_t (Python: unbounded), wrapping after 2**32 frames;
 * - the reference queue and the speed window have compile-time capacities FW_QUEUE_MAX
 *   and FW_WINDOW_MAX (the largest FirmwareConfig allows by default; an MCU build may
 *   lower them, and fw_node_init refuses a config beyond them);
 * - a rule-level table (kinds rules, exact) may hold at most FW_MAX_SETS sets per input or
 *   output and FW_MAX_SHAPES shapes; a table beyond is refused (BAD_TABLE);
 * - calibration values whose derived constants would not fit 64 bits are refused
 *   (BAD_TABLE); firmware_py's unbounded integers accept them.
 */
#ifndef FW_NODE_H
#define FW_NODE_H

#include <stdint.h>

#include "fw_hal.h"

#ifndef FW_QUEUE_MAX
#define FW_QUEUE_MAX 255        /* reference segments held (config queue_depth <= this) */
#endif
#ifndef FW_WINDOW_MAX
#define FW_WINDOW_MAX 256       /* speed window (config speed_window <= this) */
#endif
#ifndef FW_MAX_SETS
#define FW_MAX_SETS 16          /* fuzzy sets per input and per output (rules, exact) */
#endif
#ifndef FW_MAX_SHAPES
#define FW_MAX_SHAPES 8         /* output shapes of a rule-level table */
#endif

/* the twin of firmware_py/codes.py: STATE_*, MODE_*, FAULT_*, CMD_* */
enum { FW_STATE_DISARMED = 0, FW_STATE_ARMED = 1, FW_STATE_FAULT = 2 };
enum { FW_MODE_FUZZY = 0, FW_MODE_CLASSICAL = 1 };
enum {
    FW_FAULT_NONE = 0, FW_FAULT_STALE_ENCODER, FW_FAULT_BAD_TABLE, FW_FAULT_REF_UNDERRUN,
    FW_FAULT_OVERFLOW, FW_FAULT_STOPPED, FW_FAULT_POSE_LOST, FW_FAULT_DRIVE,
    FW_FAULT_ENCODER_JUMP, FW_FAULT_TRACKING_LOST, FW_FAULT_OVERSPEED, FW_FAULT_ENCODER_LAG
};
enum { FW_CMD_DISARM = 0, FW_CMD_ARM = 1, FW_CMD_REARM = 2, FW_CMD_RESET_REF = 3 };
/* config.REF_END_POLICIES, by index */
enum { FW_REF_END_FAULT = 0, FW_REF_END_HOLD = 1, FW_REF_END_STOP = 2 };
/* intake.DROP_REASONS, by index */
enum { FW_DROP_LENGTH = 0, FW_DROP_CRC, FW_DROP_DUPLICATE, FW_DROP_COUNTER, FW_DROP_CONTENT,
       FW_DROP_REASONS };
/* Firmware.stop_result (None = FW_STOP_NONE) */
enum { FW_STOP_NONE = 0, FW_STOP_STALE, FW_STOP_JUMP, FW_STOP_STANDSTILL, FW_STOP_TIMEOUT,
       FW_STOP_REARMED };
/* table kinds (lut.Artifact.kind) */
enum { FW_KIND_NONE = 0, FW_KIND_SURFACE = 1, FW_KIND_RULES = 2, FW_KIND_EXACT = 3 };
/* the kinds this build reads, a bit each (e.g. -DFW_KINDS=FW_KINDS_RULES): on an MCU the
 * table is const data of one known kind, so only its reader need be linked; a table of
 * another kind is refused at init as beyond the build's capacity. Default: all of them. */
#define FW_KINDS_SURFACE (1u << FW_KIND_SURFACE)
#define FW_KINDS_RULES (1u << FW_KIND_RULES)
#define FW_KINDS_EXACT (1u << FW_KIND_EXACT)
#ifndef FW_KINDS
#define FW_KINDS (FW_KINDS_SURFACE | FW_KINDS_RULES | FW_KINDS_EXACT)
#endif

/* fw_node_init's results besides 0 (and besides FW_FAULT_BAD_TABLE = 2: the table was
 * refused, the node is in its safe state as firmware_py's with a bad table) */
#define FW_INIT_BAD_CONFIG (-1)   /* FirmwareConfig.problems() is not empty: no node */

#define FW_TRACE_COLUMNS 26       /* output.TRACE_COLUMNS */
#define FW_ROW_COLUMNS 23         /* ... without the three bus counters */
#define FW_HISTORY 8              /* the last fault codes kept (Firmware.fault_history) */

typedef struct {
    int32_t mode;
    int32_t stale_ticks;
    int32_t lag_ticks;
    int32_t lag_tolerance_pct;
    int32_t telemetry_every;
    int32_t pose_gain_q16;
    int32_t pose_gain_theta_q16;
    int32_t pose_spread_ticks;
    int32_t pose_gate_mm;
    int32_t pose_gate_limit;
    int32_t speed_window;
    int32_t queue_depth;
    int32_t ref_end;              /* FW_REF_END_* */
    int32_t status_period_us;
    int32_t counter_timeout_us;
    int32_t max_counter_jump;
    int32_t max_counts_per_tick;
    int32_t tracking_window_mm;
    int32_t tracking_time_ms;
    int32_t speed_band_pct;
    int32_t overspeed_margin_pct;
    int32_t stop_full_torque_mrad_s;
    int32_t stop_timeout_ms;
} fw_config_t;

/* ---- the artifact, read in place (lut.py, lut_table.py, fuzzy_rules.py) -------------- */

typedef struct {                  /* lut_table.Table: one interpolated table */
    uint8_t n_axes;
    uint8_t axes[3];              /* input index (surface) or set index (rules shapes) */
    uint16_t count[3];
    uint32_t bp_off[3];           /* breakpoints: int32 (surface) or uint16 << 1 (rules) */
    uint32_t val_off;             /* values: int16 << shift (surface) or uint16 (rules) */
    uint32_t stride[3];
    uint8_t shift;
    uint8_t u16;                  /* 1: a rules-kind shape (uint16 breakpoints, values) */
} fw_table_t;

typedef struct {
    uint16_t n_knots;
    uint8_t n_sets;
    uint32_t knot_off;            /* uint32 Q20 */
    uint32_t mu_off;              /* uint16 Q15, n_sets rows of n_knots */
} fw_exact_shape_t;

typedef struct {
    const uint8_t *data;
    uint32_t len;
    uint8_t kind;                 /* FW_KIND_* */
    uint8_t spec_sha256[32];
    uint8_t mag[3];               /* |input| (IN_MAGNITUDE) */
    /* rules / exact (format version 2) */
    int32_t in_lo[3], in_hi[3];
    uint8_t in_sh[3], n_sets[3];
    uint32_t piece_off;
    uint16_t n_pieces;
    uint32_t rule_off;
    uint16_t n_rules;
    uint8_t rules_grid;           /* every antecedent once, rule k at sum s_i rule_stride[i] */
    uint8_t rule_stride[3];
    int32_t out_lo[4], out_span[4];
    uint8_t out_sets[4], out_shape[4];
    uint8_t n_shapes;
    /* a table is of one kind: its tables share the room (168 B of an MCU's RAM) */
    union {
        fw_table_t gain[4];                   /* surface (format version 1): kx, ky, kth, kd */
        fw_table_t rshape[FW_MAX_SHAPES];     /* rules */
        fw_exact_shape_t xshape[FW_MAX_SHAPES];  /* exact */
    } u;
    /* calibration records */
    uint32_t cal_off;
    uint16_t n_cal;
} fw_artifact_t;

typedef struct {                  /* config.Calibration (tick_consts and the rest) */
    int64_t enc_mask, enc_half, period_us, kv, kw, th48_per_count, m_per_count_q48;
    int64_t rate_q16, m_q16, i_q16, md_q16, r_q24, r_over_half_track_q24, tau_limit_q16;
    int64_t classical[4];
    int64_t max_wheel_q16;
    int64_t cpr, dt, w;           /* Calibration._units */
} fw_calibration_t;

typedef struct {                  /* supervision.Supervisor */
    int64_t lim, window2, window_us, top, start, shape_k, over, brake_k, stop_us;
} fw_supervisor_t;

typedef struct {                  /* a queued reference segment, raw from REF_SEG_A/B */
    uint16_t dur_ms;
    int16_t v, w, a, alpha;
} fw_segment_raw_t;

/* the node's rooms, as firmware_py's: intake.Intake, reference.Reference, pose.Pose,
 * stop.Stop, output.tx_counters */
typedef struct {
    uint32_t drops, drop_reasons[FW_DROP_REASONS], lost, ignored, foreign;
    /* per received id (FW_CMD, WHEEL_ENC, POSE_FIX, REF_ORIGIN, REF_SEG_A, REF_SEG_B,
     * SEC_AUTH): the last accepted counter and when (Intake._last), a rejected one
     * (Intake._cand) */
    uint8_t have[7], cnt[7], cand_have[7], cand[7];
    uint64_t when[7];
} fw_intake_t;

typedef struct {
    fw_segment_raw_t queue[FW_QUEUE_MAX];
    uint16_t q_head, q_len;
    uint8_t next_seq;
    int have_pending_a;
    int32_t pending_a[4];         /* SEQ, DUR, V_R, W_R */
    int32_t origin[3];            /* REF_ORIGIN raw X, Y, TH */
    int origin_set;
    int have_seg;
    int64_t seg[5];               /* dur_us, v0, w0, a, alpha (Q32) */
    int64_t seg_t;
    int64_t xr, yr, thr;          /* Q32 m, 48-bit angle */
} fw_reference_t;

typedef struct {
    int64_t x, y, th;             /* Q32 m, 48-bit angle */
    int32_t enc[2];
    int32_t win_s[FW_WINDOW_MAX], win_d[FW_WINDOW_MAX];
    int32_t win_i;
    int64_t sum_s, sum_d;
    int have_pend;
    int64_t pend[4];              /* x, y, th, ticks */
    uint32_t outliers, rejected;
    int have_fix;
    int32_t last_fix[3];
} fw_pose_t;

typedef struct {
    int stopping;
    int32_t result;               /* FW_STOP_* */
    uint32_t periods;
    int64_t us;
    uint32_t still;
    int32_t still_at[2];
} fw_stop_t;

typedef struct {
    uint8_t cnt[6];   /* TORQUE_CMD, REF_ACK, FW_STATUS, FW_TELEM_E, FW_TELEM_K, SEC_STATUS */
} fw_tx_t;

/* secoc.Auth: the authenticated commands, when a key was set (fw_node_set_key) */
#define FW_SECURED 4              /* FW_CMD, REF_SEG_A, REF_SEG_B, REF_ORIGIN (SEC_AUTH.PDU) */
typedef struct {
    uint8_t rk[176];              /* AES-128 round keys */
    uint8_t k1[16], k2[16];       /* CMAC subkeys */
} fw_cmac_t;

typedef struct {
    int on;                       /* Firmware.auth is not None */
    fw_cmac_t cmac;
    uint32_t last, reserved;      /* the last accepted freshness value, the durable ceiling */
    uint32_t fail_limit, window_us, lockout_us;
    uint8_t have_pending[FW_SECURED], pending_len[FW_SECURED], pending[FW_SECURED][8];
    uint32_t accepted, failed, refused, unauthenticated, lockouts;
    int is_locked;
    int have_window, have_lock;
    uint64_t window_start, locked_until;
    uint32_t window_fails;
} fw_auth_t;

/* The fixed build (-DFW_FIXED, cortexm.mk FIXED=1): what fw_node_init computes from the
 * config and the table, computed at build time by port/host/fixed_gen.c (fw_fixed.h, which
 * the port compiles once: port/cortexm/fw_table.c), and read from flash instead of the
 * node's own copies. fw_node_init refuses any other config (FW_INIT_BAD_CONFIG) and any
 * table but fw_fixed_image (its bytes checked against fw_fixed_crc). */
#ifdef FW_FIXED
extern const uint8_t fw_fixed_image[];   /* the table's bytes the tick reads, CRC excluded */
extern const uint32_t fw_fixed_crc;      /* zlib.crc32 of them */
extern const fw_config_t fw_fixed_config;
extern const fw_artifact_t fw_fixed_art; /* .data fw_fixed_image, .len its length */
extern const fw_calibration_t fw_fixed_cal;
extern const fw_supervisor_t fw_fixed_sup;
#define FW_CONFIG(n) (&fw_fixed_config)
#define FW_ART(n) (&fw_fixed_art)
#define FW_CAL(n) (&fw_fixed_cal)
#define FW_SUP(n) (&fw_fixed_sup)
#else
#define FW_CONFIG(n) (&(n)->config)
#define FW_ART(n) (&(n)->art)
#define FW_CAL(n) (&(n)->cal)
#define FW_SUP(n) (&(n)->sup)
#endif

typedef struct {
#ifndef FW_FIXED                  /* the fixed build's are fw_fixed's, in flash */
    fw_config_t config;
    fw_artifact_t art;
    fw_calibration_t cal;
    fw_supervisor_t sup;
#endif
    void *hal_ctx;
    int has_table;                /* Firmware.cal is not None */
    uint8_t table_error;          /* why the table was refused (fw_table_error_text) */
    int64_t lag_due_us, lag_limit_us, stale_us;
    int32_t state, fault, mode;
    uint32_t sat_count;           /* fx.Saturator.count (FW_STATUS.OVERFLOWS) */
    fw_intake_t intake;
    fw_reference_t ref;
    fw_pose_t pose;
    fw_stop_t stop;
    fw_tx_t tx;
    uint32_t ticks, faults;
    int64_t max_lag_us;
    uint8_t fault_history[FW_HISTORY];
    int have_status_us;
    uint64_t last_status_us, last_enc_us;
    uint8_t last_echo;
    int row_ready;
    /* one armed run (Firmware._reset_run) */
    uint32_t run_tick;
    int64_t run_period;
    int64_t vc_prev, wc_prev;
    int64_t track_us;
    int64_t lag_us;
    int64_t last[FW_ROW_COLUMNS];  /* the last tick's row, pose in Q32 / 48-bit */
    fw_auth_t auth;
} fw_node_t;

typedef struct {
    uint32_t state, fault, mode, ticks, drops, drop_reasons[FW_DROP_REASONS], lost;
    uint32_t pose_rejected, ignored, foreign, faults, overflows, stopping, stop_result;
    uint32_t stop_periods, run_tick, queued, next_seq, table_error, fault_history_len;
    int64_t max_lag_us, lag_us;
    uint8_t fault_history[FW_HISTORY];   /* the last min(faults, FW_HISTORY) codes, oldest first */
} fw_counters_t;

/* FirmwareConfig() */
void fw_config_default(fw_config_t *cfg);
/* FirmwareConfig.problems() is empty (and the config fits FW_QUEUE_MAX, FW_WINDOW_MAX) */
int fw_config_ok(const fw_config_t *cfg);

/* Firmware(artifact_bytes, config): 0, FW_FAULT_BAD_TABLE (no usable table: the node runs,
 * DISARMED with fault BAD_TABLE, as firmware_py's) or FW_INIT_BAD_CONFIG (no node). */
int fw_node_init(fw_node_t *n, const fw_config_t *cfg, const uint8_t *artifact, uint32_t len,
                 void *hal_ctx);
/* The same with Firmware's expect_spec_sha256 (NULL: any spec). */
int fw_node_init_expect(fw_node_t *n, const fw_config_t *cfg, const uint8_t *artifact,
                        uint32_t len, const uint8_t *expect_spec_sha256, void *hal_ctx);
/* Why the table was refused (a fixed text per check; "" when it was not). */
const char *fw_table_error_text(const fw_node_t *n);

void fw_node_on_frame(fw_node_t *n, uint32_t id, const uint8_t *data, uint8_t len,
                      uint64_t now_us);
void fw_node_on_timer(fw_node_t *n, uint64_t now_us);
/* Firmware.enter_fault (the CiA 402 profile's entry): sends the status frames, if any */
void fw_node_enter_fault(fw_node_t *n, int32_t code, uint64_t now_us);

/* Firmware.trace_row(): 1 and the row (output.TRACE_COLUMNS) if the last
 * fw_node_on_frame ran a control tick, else 0. */
int fw_node_trace_row(const fw_node_t *n, int64_t row[FW_TRACE_COLUMNS]);
void fw_node_counters(const fw_node_t *n, fw_counters_t *out);

/* ---- authenticated commands (firmware_py/secoc.py, docs/protocol.md) ---------------- */

#define FW_FV_MAX 0xFFFFFFFFu
typedef struct {                  /* secoc.Auth.counters() */
    uint32_t on, accepted, failed, refused, unauthenticated, lockouts, floor, reserved;
    uint32_t locked;
} fw_auth_counters_t;

/* Firmware.set_key: from now on the secured frames must be authenticated. floor: accept
 * freshness values above it; reserved: the highest the caller made durable. 0, or -1 for
 * arguments Auth refuses (floor > reserved, fail_limit 0). */
int fw_node_set_key(fw_node_t *n, const uint8_t key[16], uint32_t floor, uint32_t reserved,
                    uint32_t fail_limit, uint32_t window_us, uint32_t lockout_us);
/* Auth.next_reserve (0: none due) and Auth.reserve */
uint32_t fw_node_auth_next_reserve(const fw_node_t *n);
void fw_node_auth_reserve(fw_node_t *n, uint32_t reserved);
void fw_node_auth_counters(const fw_node_t *n, fw_auth_counters_t *out);
/* AES-128-CMAC (RFC 4493) of msg: the node's MAC, for tests and tools */
void fw_aes_cmac(const uint8_t key[16], const uint8_t *msg, uint32_t len, uint8_t tag[16]);

#endif
