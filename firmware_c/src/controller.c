/* The controller node (firmware_py/controller.py: Firmware): the state machine and the
 * dispatch of received frames to the rooms (intake.c, reference.c, pose.c, tick.c, stop.c,
 * output.c; config.c holds the configuration and the calibration). A reader of
 * controller.py finds each method here under its name (Firmware._on_cmd is on_cmd(), ...).
 * Frames go out through fw_hal_send in the order Firmware's lists hold them. */
#include <string.h>

#include "config.h"
#include "fw_node.h"
#include "fw_robot.h"
#include "intake.h"
#include "lut.h"
#include "lut_table.h"
#include "output.h"
#include "pose.h"
#include "cmac.h"
#include "reference.h"
#include "secoc.h"
#include "stop.h"
#include "supervision.h"
#include "tick.h"
#include "wire.h"

/* Firmware._reset_run: the state of one armed run; tick 0 fills it */
static void reset_run(fw_node_t *n)
{
    n->run_tick = 0;
    n->run_period = 0;
    reference_reset_run(&n->ref);
    pose_reset_run(&n->pose);
    n->vc_prev = n->wc_prev = 0;
    n->track_us = 0;
    n->lag_us = 0;
    memset(n->last, 0, sizeof n->last);
}

static void try_arm(fw_node_t *n, uint64_t now_us)
{
    if (!n->has_table || n->ref.q_len == 0 || !n->ref.origin_set)
        return;       /* stays DISARMED: no table, no segment, or an ARM before the origin */
    n->state = FW_STATE_ARMED;
    reset_run(n);
    n->last_enc_us = now_us;
    intake_forget(&n->intake, RX_ENC);    /* the first WHEEL_ENC after arming is tick 0 */
}

static void on_cmd(fw_node_t *n, const uint8_t *data, uint64_t now_us)
{
    struct fw_robot_fw_cmd_t m;
    int32_t before_state = n->state, before_fault = n->fault, before_mode = n->mode;
    uint32_t cmd, mode;
    fw_robot_fw_cmd_unpack(&m, data, 3);
    cmd = m.cmd;
    mode = m.mode;
    if ((cmd == FW_CMD_ARM || cmd == FW_CMD_REARM) && mode != FW_MODE_FUZZY
        && mode != FW_MODE_CLASSICAL) {
        intake_drop(&n->intake, FW_DROP_CONTENT);
        return;
    }
    if (cmd == FW_CMD_DISARM) {
        if (n->state == FW_STATE_ARMED)
            n->state = FW_STATE_DISARMED;
    } else if (cmd == FW_CMD_ARM || cmd == FW_CMD_REARM) {
        if (n->state == FW_STATE_FAULT && cmd == FW_CMD_REARM) {
            if (n->stop.stopping)
                stop_end(&n->stop, FW_STOP_REARMED);
            n->state = FW_STATE_DISARMED;
            n->fault = FW_FAULT_NONE;
        }
        if (n->state == FW_STATE_DISARMED) {
            n->mode = (int32_t)mode;
            try_arm(n, now_us);
        }
    } else if (cmd == FW_CMD_RESET_REF) {
        if (n->state != FW_STATE_ARMED) {
            reference_reset(&n->ref);
            output_ack_frame(n);
        }
    } else {
        intake_drop(&n->intake, FW_DROP_CONTENT);
        return;
    }
    /* a state change, or an ARM not acted on (the sender learns it at once) */
    if (n->state != before_state || n->fault != before_fault || n->mode != before_mode
        || ((cmd == FW_CMD_ARM || cmd == FW_CMD_REARM) && n->state != FW_STATE_ARMED)) {
        output_status_frames(n);
        n->have_status_us = 1;
        n->last_status_us = now_us;
    }
}

static void on_enc(fw_node_t *n, uint8_t cnt, int32_t enc_r, int32_t enc_l, uint64_t now_us,
                   int64_t periods)
{
    int64_t since;
    n->last_echo = cnt;
    if (n->stop.stopping) {
        stop_stop_tick(n, cnt, enc_r, enc_l, now_us, periods);
        return;
    }
    if (n->state != FW_STATE_ARMED) {
        output_torque_frame(n, cnt, 0, 0);
        return;
    }
    since = (int64_t)(now_us - n->last_enc_us);
    n->last_enc_us = now_us;
    if (since > n->stale_us) {                    /* tick 0 included */
        stop_enter_fault(n, FW_FAULT_STALE_ENCODER);
        output_torque_frame(n, cnt, 0, 0);
        output_status_frames(n);
        return;
    }
    if (n->lag_limit_us && n->run_tick > 0) {
        /* the encoder lag: how much later than the periods they stand for the frames have
         * come since tick 0, never below zero (a constant delay is no lag) */
        int64_t lag = n->lag_us + since - periods * n->lag_due_us;
        n->lag_us = lag > 0 ? lag : 0;
        if (lag > n->max_lag_us)
            n->max_lag_us = lag;
        if (lag > n->lag_limit_us) {
            n->run_period += periods;             /* the fault's trace row is this frame's */
            stop_fault_tick(n, cnt, FW_FAULT_ENCODER_LAG);
            return;
        }
    }
    tick_control_tick(n, cnt, enc_r, enc_l, periods);
}

static void on_pose(fw_node_t *n, const uint8_t *data)
{
    struct fw_robot_pose_fix_t m;
    fw_robot_pose_fix_unpack(&m, data, 8);
    n->pose.last_fix[0] = m.x;        /* the start pose of the next run's tick 0 */
    n->pose.last_fix[1] = m.y;
    n->pose.last_fix[2] = m.th;
    n->pose.have_fix = 1;
    if (n->state == FW_STATE_ARMED && n->run_tick > 0
        && pose_on_fix(&n->pose, FW_CONFIG(n), n->pose.last_fix))
        stop_enter_fault(n, FW_FAULT_POSE_LOST);
}

static void on_origin(fw_node_t *n, const uint8_t *data)
{
    if (n->state == FW_STATE_ARMED) {
        intake_drop(&n->intake, FW_DROP_CONTENT);  /* the origin only changes between runs */
        return;
    }
    reference_on_origin(&n->ref, data);
}

static void on_seg_b(fw_node_t *n, const uint8_t *data)
{
    if (!reference_on_seg_b(&n->ref, data, FW_CONFIG(n)->queue_depth))
        intake_drop(&n->intake, FW_DROP_CONTENT);
    output_ack_frame(n);              /* tells the sender what is expected next */
}

/* the handler of a received frame's slot (Firmware._HANDLERS) */
static void dispatch(fw_node_t *n, int slot, const uint8_t *data, uint64_t now_us)
{
    switch (slot) {
    case RX_CMD:
        on_cmd(n, data, now_us);
        break;
    case RX_POSE:
        on_pose(n, data);
        break;
    case RX_ORIGIN:
        on_origin(n, data);
        break;
    case RX_SEG_A:
        reference_on_seg_a(&n->ref, data);
        break;
    default:
        on_seg_b(n, data);
        break;
    }
}

/* SEC_AUTH.PDU of a secured frame's slot, -1 for the others */
static int pdu_of(int slot)
{
    switch (slot) {
    case RX_CMD:
        return 0;
    case RX_SEG_A:
        return 1;
    case RX_SEG_B:
        return 2;
    case RX_ORIGIN:
        return 3;
    default:
        return -1;
    }
}

static const int slot_of_pdu[FW_SECURED] = {RX_CMD, RX_SEG_A, RX_SEG_B, RX_ORIGIN};

/* Firmware._on_auth */
static void on_auth(fw_node_t *n, const uint8_t *data, uint64_t now_us)
{
    struct fw_robot_sec_auth_t m;
    uint8_t held[8], held_len = 0;
    uint32_t refused = n->auth.refused;
    int pdu;
    fw_robot_sec_auth_unpack(&m, data, 6);
    pdu = secoc_verify(&n->auth, m.pdu, m.fv, m.mac, now_us, held, &held_len);
    if (pdu < 0) {
        /* a failure is answered with the floor at once (nothing while locked out) */
        if (n->auth.refused == refused)
            output_sec_status_frame(n);
        return;
    }
    dispatch(n, slot_of_pdu[pdu], held, now_us);
}

/* --- public --------------------------------------------------------------------------- */

void fw_node_on_frame(fw_node_t *n, uint32_t id, const uint8_t *data, uint8_t len,
                      uint64_t now_us)
{
    int slot = intake_slot(id);
    int64_t step;
    n->row_ready = 0;
    if (id == WIRE_WHEEL_ENC) {
        uint8_t cnt;
        int32_t enc_r, enc_l;
        if (len != 8) {
            intake_drop(&n->intake, FW_DROP_LENGTH);
            return;
        }
        if (!intake_wheel_enc(data, &cnt, &enc_r, &enc_l)) {
            intake_drop(&n->intake, FW_DROP_CRC);
            return;
        }
        step = intake_counter_step(&n->intake, FW_CONFIG(n), RX_ENC, cnt, now_us);
        if (step)
            on_enc(n, cnt, enc_r, enc_l, now_us, step);
        return;
    }
    if (slot == RX_NONE || (slot == RX_AUTH && !n->auth.on)) {
        /* no handler (WHEEL_ENC, of any length, is handled above; SEC_AUTH has one only
         * with a key) */
        intake_not_ours(&n->intake, id);
        return;
    }
    if (len != wire_dlc(id)) {
        intake_drop(&n->intake, FW_DROP_LENGTH);
        return;
    }
    if (data[0] != wire_frame_crc(id, data, len)) {
        intake_drop(&n->intake, FW_DROP_CRC);
        return;
    }
    if (!intake_counter_step(&n->intake, FW_CONFIG(n), slot, (uint8_t)(data[1] & 0xFu), now_us))
        return;
    if (slot == RX_AUTH) {
        on_auth(n, data, now_us);
        return;
    }
    if (n->auth.on && pdu_of(slot) >= 0) {
        secoc_hold(&n->auth, pdu_of(slot), data, len);
        if (slot == RX_CMD && (data[1] >> 4) == FW_CMD_DISARM)
            on_cmd(n, data, now_us);          /* a stop from anyone (docs/safety.md) */
        return;
    }
    dispatch(n, slot, data, now_us);
}

void fw_node_on_timer(fw_node_t *n, uint64_t now_us)
{
    int stale = (int64_t)(now_us - n->last_enc_us) > n->stale_us;
    if (n->auth.on)
        secoc_update(&n->auth, now_us);
    if (n->stop.stopping && stale) {
        stop_end(&n->stop, FW_STOP_STALE);        /* no speed to brake on: let go */
        output_torque_frame(n, n->last_echo, 0, 0);
    }
    if (n->state == FW_STATE_ARMED && stale) {
        /* from arming on: a run whose tick 0 never comes is stale too */
        stop_enter_fault(n, FW_FAULT_STALE_ENCODER);
        output_torque_frame(n, n->last_echo, 0, 0);
        output_status_frames(n);
        n->have_status_us = 1;
        n->last_status_us = now_us;
        return;
    }
    /* 10 Hz status while not running: DISARMED, FAULT, and ARMED before tick 0 */
    if ((n->state != FW_STATE_ARMED || n->run_tick == 0)
        && (!n->have_status_us
            || (int64_t)(now_us - n->last_status_us) >= FW_CONFIG(n)->status_period_us)) {
        n->have_status_us = 1;
        n->last_status_us = now_us;
        output_status_frames(n);
    }
}

void fw_node_enter_fault(fw_node_t *n, int32_t code, uint64_t now_us)
{
    if (n->state == FW_STATE_FAULT)
        return;
    stop_enter_fault(n, code);
    n->have_status_us = 1;
    n->last_status_us = now_us;
    output_status_frames(n);
}

int fw_node_trace_row(const fw_node_t *n, int64_t row[FW_TRACE_COLUMNS])
{
    if (!n->row_ready)
        return 0;
    output_trace_row(n, row);
    return 1;
}

void fw_node_counters(const fw_node_t *n, fw_counters_t *o)
{
    uint32_t k, h = n->faults < FW_HISTORY ? n->faults : FW_HISTORY;
    memset(o, 0, sizeof *o);
    o->state = (uint32_t)n->state;
    o->fault = (uint32_t)n->fault;
    o->mode = (uint32_t)n->mode;
    o->ticks = n->ticks;
    o->drops = n->intake.drops;
    for (k = 0; k < FW_DROP_REASONS; k++)
        o->drop_reasons[k] = n->intake.drop_reasons[k];
    o->lost = n->intake.lost;
    o->pose_rejected = n->pose.rejected;
    o->ignored = n->intake.ignored;
    o->foreign = n->intake.foreign;
    o->faults = n->faults;
    o->overflows = n->sat_count;
    o->stopping = (uint32_t)n->stop.stopping;
    o->stop_result = (uint32_t)n->stop.result;
    o->stop_periods = n->stop.periods;
    o->run_tick = n->run_tick;
    o->queued = n->ref.q_len;
    o->next_seq = n->ref.next_seq;
    o->table_error = n->table_error;
    o->fault_history_len = h;
    for (k = 0; k < h; k++)
        o->fault_history[k] = n->fault_history[FW_HISTORY - h + k];
    o->max_lag_us = n->max_lag_us;
    o->lag_us = n->lag_us;
}

const char *fw_table_error_text(const fw_node_t *n)
{
    return lut_table_error_text(n->table_error);
}

int fw_node_init_expect(fw_node_t *n, const fw_config_t *cfg, const uint8_t *artifact,
                        uint32_t len, const uint8_t *expect_spec_sha256, void *hal_ctx)
{
    int err;
    int64_t p;
    memset(n, 0, sizeof *n);
#ifdef FW_FIXED
    /* the fixed build: the config, the parsed table, calibration and supervision are
     * the build's (fw_fixed_*, which fixed_gen computed with this code's reader and
     * checked); any other config is refused, and any table but the one compiled in, whose
     * bytes are checked against their CRC as the reader would (flash that changed) */
    if (cfg != 0 && memcmp(cfg, &fw_fixed_config, sizeof *cfg) != 0)
        return FW_INIT_BAD_CONFIG;
    n->hal_ctx = hal_ctx;
    err = artifact == 0 ? TE_NO_TABLE
        : artifact != fw_fixed_art.data || len != fw_fixed_art.len ? TE_CAPACITY
        : lut_crc32(artifact, len) != fw_fixed_crc ? TE_CRC : TE_NONE;
    if (err == TE_NONE && expect_spec_sha256 != 0
        && memcmp(fw_fixed_art.spec_sha256, expect_spec_sha256, 32) != 0)
        err = TE_SPEC_SHA;
#else
    if (cfg == 0)
        fw_config_default(&n->config);
    else
        n->config = *cfg;
    if (!fw_config_ok(&n->config))
        return FW_INIT_BAD_CONFIG;
    n->hal_ctx = hal_ctx;
    err = artifact == 0 ? TE_NO_TABLE : lut_load_artifact(&n->art, artifact, len);
    if (err == TE_NONE && expect_spec_sha256 != 0
        && memcmp(n->art.spec_sha256, expect_spec_sha256, 32) != 0)
        err = TE_SPEC_SHA;
    if (err == TE_NONE)
        err = calibration_init(&n->cal, &n->art, n->config.speed_window);
    if (err == TE_NONE && supervision_init(&n->sup, &n->cal, &n->config) != 0)
        err = TE_CAL_WIDE;
#endif
    n->has_table = err == TE_NONE;
    n->table_error = (uint8_t)err;
#ifndef FW_FIXED
    if (!n->has_table) {          /* a bad table must never crash the node: report it */
        memset(&n->art, 0, sizeof n->art);
        memset(&n->cal, 0, sizeof n->cal);
        memset(&n->sup, 0, sizeof n->sup);
    }
#endif
    /* the encoder-lag guard in whole microseconds: what one period may take, the lag that
     * is a fault; and the stale guard */
    p = n->has_table ? FW_CAL(n)->period_us : 0;
    n->lag_due_us = p + p * FW_CONFIG(n)->lag_tolerance_pct / 100;
    n->lag_limit_us = (int64_t)FW_CONFIG(n)->lag_ticks * p;
    n->stale_us = (int64_t)FW_CONFIG(n)->stale_ticks * p;
    n->state = FW_STATE_DISARMED;
    n->fault = n->has_table ? FW_FAULT_NONE : FW_FAULT_BAD_TABLE;
    n->mode = FW_CONFIG(n)->mode;
    n->ref.origin_set = 1;        /* the world origin until a RESET_REF asks for a new one */
    n->stop.result = FW_STOP_NONE;
    reset_run(n);
    return n->has_table ? 0 : FW_FAULT_BAD_TABLE;
}

int fw_node_init(fw_node_t *n, const fw_config_t *cfg, const uint8_t *artifact, uint32_t len,
                 void *hal_ctx)
{
    return fw_node_init_expect(n, cfg, artifact, len, 0, hal_ctx);
}

/* --- authenticated commands (Firmware.set_key, secoc.Auth) ------------------------------ */

int fw_node_set_key(fw_node_t *n, const uint8_t key[16], uint32_t floor, uint32_t reserved,
                    uint32_t fail_limit, uint32_t window_us, uint32_t lockout_us)
{
    fw_auth_t *a = &n->auth;
    if (floor > reserved || fail_limit < 1)
        return -1;
    memset(a, 0, sizeof *a);
    cmac_init(&a->cmac, key);
    a->last = floor;
    a->reserved = reserved;
    a->fail_limit = fail_limit;
    a->window_us = window_us;
    a->lockout_us = lockout_us;
    a->on = 1;
    return 0;
}

uint32_t fw_node_auth_next_reserve(const fw_node_t *n)
{
    const fw_auth_t *a = &n->auth;
    uint64_t next;
    if (!a->on || a->reserved >= FW_FV_MAX || a->reserved - a->last > SECOC_RESERVE_STEP / 2)
        return 0;
    next = (uint64_t)a->last + SECOC_RESERVE_STEP;
    return next > FW_FV_MAX ? FW_FV_MAX : (uint32_t)next;
}

void fw_node_auth_reserve(fw_node_t *n, uint32_t reserved)
{
    if (n->auth.on && n->auth.reserved < reserved)
        n->auth.reserved = reserved;
}

void fw_node_auth_counters(const fw_node_t *n, fw_auth_counters_t *o)
{
    const fw_auth_t *a = &n->auth;
    o->on = (uint32_t)a->on;
    o->accepted = a->accepted;
    o->failed = a->failed;
    o->refused = a->refused;
    o->unauthenticated = a->unauthenticated;
    o->lockouts = a->lockouts;
    o->floor = a->last;
    o->reserved = a->reserved;
    o->locked = (uint32_t)a->is_locked;
}

void fw_aes_cmac(const uint8_t key[16], const uint8_t *msg, uint32_t len, uint8_t tag[16])
{
    fw_cmac_t c;
    cmac_init(&c, key);
    cmac_mac(&c, msg, len, tag);
}
